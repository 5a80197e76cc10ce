"""A TeamEnv whose B worlds are split across worker processes that step at the same time (``workers`` in env_kwargs).

A user's env written as a Python loop steps one world after another however many worlds the adapter holds; on a
machine with free cores, ``--env-kwargs '{"workers": N}'`` builds N processes, each holding its own slice of the
worlds as the env it would be without workers (`make_env` of the same factory and keys), and steps them
concurrently: the parent sends every worker its actions, then collects the answers. Each answer carries the step's
outputs together with the next observations, masks and state, so a training step costs one round trip per worker;
`observations`, `action_masks` and `state` then return what the last answer brought.

World k of the batch is world k - start of the worker holding it; seeds and actions are sliced and outputs joined
along the world axis, so the result is the one the env gives without workers (tests/unit/test_envs_workers.py).
Workers are fresh interpreters (not multiprocessing's spawn, which would re-run a user's script that has no
``__main__`` guard; not fork, which would inherit torch's threads) with the parent's ``sys.path``, talking over a
socket pair. They ignore Ctrl-C (the parent decides when to stop) and exit when the parent exits or calls `close`.
An exception in a worker comes back as an EnvAdapterError naming the worker, its worlds and the original error; a
worker that dies is reported the same way, never waited for forever.
"""

from __future__ import annotations

import contextlib
import signal
import socket
import subprocess
import sys
import traceback
import weakref
from collections.abc import Mapping, Sequence
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from stsr_ros.contract import StepOutput, TeamSpec
from stsr_train.envs.errors import EnvAdapterError
from stsr_train.envs.in_process import make_in_process_env

__all__ = ["WORKER_START_TIMEOUT_S", "WorkerTeamEnv", "check_workers", "serve_fd", "split_worlds"]

WORKER_START_TIMEOUT_S = 300.0
"""How long a worker may take to import and build its worlds (a JIT-compiled env can take minutes)."""
WORKER_STEP_TIMEOUT_S = 600.0
"""How long a worker may take to answer one reset or step before it is reported as hung (no env step takes minutes)."""
WORKER_STOPPED_GRACE_S = 5.0
"""How long a worker may sit stopped (SIGSTOP, a debugger: process state T) before it is reported."""
_POLL_S = 1.0
_WORKER_MAIN = "import sys; from stsr_train.envs.workers import serve_fd; serve_fd(int(sys.argv[1]))"

_Snapshot = tuple[dict[str, npt.NDArray[np.float32]], dict[str, npt.NDArray[np.bool_]], npt.NDArray[np.float32]]


def check_workers(workers: object) -> int:
    """``workers`` of env_kwargs as a count of processes, or an EnvAdapterError naming the value and the rule."""
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise EnvAdapterError(
            f"env_kwargs workers={workers!r} must be an integer >= 1 (the number of env processes; 1: none)"
        )
    return workers


def split_worlds(num_worlds: int, workers: int) -> list[tuple[int, int]]:
    """Contiguous [start, stop) slices of ``num_worlds`` worlds, one per worker, sizes differing by at most one.

    A pool larger than the batch is cut to one worker per world (an evaluation batch may be smaller than training's).
    """
    workers = min(check_workers(workers), num_worlds)
    base, extra = divmod(num_worlds, workers)
    bounds, start = [], 0
    for k in range(workers):
        stop = start + base + (1 if k < extra else 0)
        bounds.append((start, stop))
        start = stop
    return bounds


def _snapshot(env: Any) -> _Snapshot:
    return env.observations(), env.action_masks(), env.state()


def _serve(conn: Connection) -> None:
    """A worker's loop: build the env of its worlds from the first message, then answer commands until closed."""
    try:
        paths, factory_path, num_worlds, kwargs = conn.recv()
        sys.path[:0] = [path for path in paths if path not in sys.path]
        env = make_in_process_env(factory_path, num_worlds, kwargs)
        conn.send(("ok", env.spec.to_dict()))
    except BaseException as error:
        conn.send(("error", f"{type(error).__name__}: {error}", traceback.format_exc()))
        return
    while True:
        try:
            command, argument = conn.recv()
        except (EOFError, OSError, KeyboardInterrupt):
            return  # the parent is gone
        if command == "close":
            return
        try:
            if command == "reset":
                env.reset(argument)
                answer: Any = _snapshot(env)
            elif command == "step":
                answer = (env.step(argument), *_snapshot(env))
            else:
                raise EnvAdapterError(f"unknown worker command {command!r}")
            conn.send(("ok", answer))
        except BaseException as error:
            conn.send(("error", f"{type(error).__name__}: {error}", traceback.format_exc()))


def _stop(processes: Sequence[subprocess.Popen[bytes]], connections: Sequence[Connection]) -> None:
    for conn in connections:
        with contextlib.suppress(OSError, ValueError):  # a worker that is gone already
            conn.send(("close", None))
    for process in processes:
        try:
            process.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(timeout=5.0)
    for conn in connections:
        conn.close()


class WorkerTeamEnv:
    """``make_env(factory_path, B, kwargs)``, its worlds split across ``workers`` processes (see the module doc)."""

    def __init__(self, factory_path: str, num_worlds: int, kwargs: Mapping[str, Any], workers: int) -> None:
        self.num_worlds = num_worlds
        self._source = factory_path
        self._bounds = split_worlds(num_worlds, workers)
        self._connections: list[Connection] = []
        self._processes: list[subprocess.Popen[bytes]] = []
        for start, stop in self._bounds:
            ours, theirs = socket.socketpair()
            process = subprocess.Popen(
                [sys.executable, "-c", _WORKER_MAIN, str(theirs.fileno())], pass_fds=(theirs.fileno(),)
            )
            theirs.close()
            conn = Connection(ours.detach())
            conn.send((list(sys.path), factory_path, stop - start, dict(kwargs)))
            self._connections.append(conn)
            self._processes.append(process)
        self._finalizer = weakref.finalize(self, _stop, self._processes, self._connections)
        try:
            specs = [self._receive(k, WORKER_START_TIMEOUT_S) for k in range(len(self._bounds))]
        except BaseException:
            self.close()
            raise
        self.spec = TeamSpec.from_dict(specs[0])
        if any(spec != specs[0] for spec in specs[1:]):
            self.close()
            raise EnvAdapterError(
                f"the workers of {factory_path!r} built envs with different TeamSpecs; an env whose types or sizes "
                "depend on the number of worlds cannot be split across workers: remove 'workers'"
            )
        self._last: _Snapshot | None = None

    # --- the TeamEnv contract --------------------------------------------------------------------------------------
    def reset(self, seeds: list[int]) -> None:
        if len(seeds) != self.num_worlds:
            raise EnvAdapterError(f"reset got {len(seeds)} seeds for {self.num_worlds} worlds; give one per world")
        answers = self._call_all("reset", [list(seeds[start:stop]) for start, stop in self._bounds])
        self._last = self._join_snapshots(answers)

    def step(self, actions: dict[str, npt.NDArray[np.int64]]) -> StepOutput:
        parts = [{name: a[start:stop] for name, a in actions.items()} for start, stop in self._bounds]
        answers = self._call_all("step", parts)
        self._last = self._join_snapshots([answer[1:] for answer in answers])
        outputs: list[StepOutput] = [answer[0] for answer in answers]
        first = outputs[0]
        return StepOutput(
            reward=np.concatenate([o.reward for o in outputs]),
            terminated=np.concatenate([o.terminated for o in outputs]),
            truncated=np.concatenate([o.truncated for o in outputs]),
            won=np.concatenate([o.won for o in outputs]),
            invalid_actions=np.concatenate([o.invalid_actions for o in outputs]),
            extras={key: np.concatenate([o.extras[key] for o in outputs]) for key in first.extras},
        )

    def observations(self) -> dict[str, npt.NDArray[np.float32]]:
        return self._snapshot()[0]

    def action_masks(self) -> dict[str, npt.NDArray[np.bool_]]:
        return self._snapshot()[1]

    def state(self) -> npt.NDArray[np.float32]:
        return self._snapshot()[2]

    def close(self) -> None:
        """Stop the workers (also done when this object is collected or the process exits)."""
        self._finalizer()

    # --- plumbing --------------------------------------------------------------------------------------------------
    def _snapshot(self) -> _Snapshot:
        if self._last is None:
            raise EnvAdapterError(f"{self._source!r} with workers: call reset before reading observations")
        return self._last

    @staticmethod
    def _join_snapshots(parts: Sequence[Sequence[Any]]) -> _Snapshot:
        observations = {name: np.concatenate([p[0][name] for p in parts]) for name in parts[0][0]}
        masks = {name: np.concatenate([p[1][name] for p in parts]) for name in parts[0][1]}
        return observations, masks, np.concatenate([p[2] for p in parts])

    def _call_all(self, command: str, arguments: Sequence[Any]) -> list[Any]:
        if not self._finalizer.alive:
            raise EnvAdapterError(f"{self._source!r} with workers: the env was closed")
        for k, argument in enumerate(arguments):  # all workers first, so that they step at the same time
            try:
                self._connections[k].send((command, argument))
            except (OSError, ValueError) as error:
                raise self._dead(k, f"cannot be reached ({error})") from error
        return [self._receive(k, None) for k in range(len(arguments))]

    def _receive(self, k: int, timeout_s: float | None) -> Any:
        """Worker k's answer; ``timeout_s`` None: one step's or reset's answer, within WORKER_STEP_TIMEOUT_S."""
        conn, process = self._connections[k], self._processes[k]
        waited = stopped = 0.0
        while not conn.poll(_POLL_S):
            waited += _POLL_S
            if process.poll() is not None:
                raise self._dead(k, f"exited with code {process.returncode}")
            stopped = stopped + _POLL_S if _is_stopped(process.pid) else 0.0
            if stopped >= WORKER_STOPPED_GRACE_S:
                raise self._dead(
                    k,
                    f"(pid {process.pid}) has been stopped for {stopped:g} s (process state T: SIGSTOP or a debugger); "
                    f"resume it with `kill -CONT {process.pid}` or stop the run",
                )
            if timeout_s is not None and waited >= timeout_s:
                raise self._dead(k, f"did not build its env within {timeout_s:g} s")
            if timeout_s is None and waited >= WORKER_STEP_TIMEOUT_S:
                raise self._dead(k, f"(pid {process.pid}) sent no answer within {WORKER_STEP_TIMEOUT_S:g} s; it hangs")
        try:
            message = conn.recv()
        except (EOFError, OSError) as error:
            raise self._dead(k, f"closed its pipe ({type(error).__name__})") from error
        if message[0] == "error":
            start, stop = self._bounds[k]
            raise EnvAdapterError(
                f"env worker {k} (worlds {start}..{stop - 1} of {self._source!r}) failed: {message[1]}\n"
                f"worker traceback:\n{message[2]}"
            )
        return message[1]

    def _dead(self, k: int, what: str) -> EnvAdapterError:
        start, stop = self._bounds[k]
        return EnvAdapterError(
            f"env worker {k} (worlds {start}..{stop - 1} of {self._source!r}) {what}; its env may have crashed the "
            "process (see its output above): run without 'workers' to see the error in this process"
        )


def _is_stopped(pid: int) -> bool:
    """Whether process ``pid`` is stopped (state T or t in /proc; False where /proc cannot tell)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state in {"T", "t"}


def serve_fd(fd: int) -> None:
    """A worker process's entry point: serve the parent on socket ``fd`` (Ctrl-C is the parent's to handle)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _serve(Connection(fd))
