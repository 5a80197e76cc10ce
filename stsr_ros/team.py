"""Start a whole team in one command: one agent process per robot, optionally the simulator and the recorder.

``python -m stsr_ros.team --export DIR [--scenario S] [--with-sim] [--with-recorder BAG_DIR] ...`` (also
``ros2 run stsr_ros team``). The robots are the agents of the scenario (by default the one the export was trained
on); each runs ``stsr_ros.agent_node`` in its own namespace with its type's policy. The launcher supervises them: an
agent that exits is restarted (up to ``--max-restarts`` times) and rejoins at the next observation; so is the
recorder, into a new bag ``BAG_DIR.1``, ``BAG_DIR.2``, ... (``recorder_bag``), leaving the first bag as it was. With
``--with-sim`` the team ends when the simulator has run its episodes, and the launcher exits with the simulator's
code; with ``--with-recorder`` too, the simulator starts once the recorder has subscribed to every team topic.
Ctrl-C or SIGTERM stops every child with SIGINT (a clean rclpy shutdown), then SIGKILL after ``--grace-s``; children
also get SIGTERM from the kernel if the launcher itself is killed, so no process is left behind.

``stsr_ros/launch/team.launch.py`` builds the same processes from ``team_processes`` for ``ros2 launch``.
"""

from __future__ import annotations

import argparse
import ctypes
import functools
import json
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType

from stsr_ros.contract import TeamSpec
from stsr_ros.domain_lock import hold_domain_lock
from stsr_ros.errors import StsrRosError, TeamLaunchError
from stsr_ros.export_manifest import ExportManifest
from stsr_ros.sim_parameters import LAUNCHER_PASSES, sim_parameter

__all__ = ["Member", "ProcessSpec", "Supervisor", "main", "recorder_bag", "team_members", "team_processes"]

_PR_SET_PDEATHSIG = 1


@dataclass(frozen=True)
class Member:
    """One robot of the team: its agent name (= namespace) and type."""

    agent_id: str
    agent_type: str


@dataclass
class ProcessSpec:
    """One child process of the team and how the supervisor treats its exit."""

    name: str
    argv: list[str]
    restart: bool
    """Restart it when it exits (agents)."""
    ends_team: bool
    """Its exit ends the team (the simulator)."""
    restart_argv: Callable[[int], list[str]] | None = None
    """The command line of restart n (1, 2, ...) when it differs from ``argv`` (the recorder's new bag)."""
    restarts: int = 0
    finished: bool = False
    """It exited and will not be started again."""
    process: subprocess.Popen[bytes] | None = field(default=None, repr=False)


def team_members(export_dir: Path, scenario: str | None) -> list[Member]:
    """The robots of ``scenario`` (the export's own scenario when None), each with a type the export holds.

    A different scenario with the same types (a larger team, the transfer setting) takes its robots from the
    simulator (``python -m sim_node spec SCENARIO``, run as a program: the robot side never imports the simulator), so
    that launch needs ``sim_node`` installed.
    """
    manifest = ExportManifest.read(export_dir)
    if scenario is None or scenario == manifest.scenario:
        return [Member(agent, t.type_name) for t in manifest.types for agent in t.agent_names]
    spec = _scenario_spec(scenario)
    unknown = sorted(set(spec.type_names) - set(manifest.type_names))
    if unknown:
        raise TeamLaunchError(
            f"scenario {scenario!r} has agent types {unknown!r} that export {str(export_dir)!r} has no policy for "
            f"(it holds {manifest.type_names!r}); export a run trained with these types"
        )
    return [Member(agent, t.name) for t in spec.types for agent in t.agent_names]


def _scenario_spec(scenario: str) -> TeamSpec:
    """The team of a simulator scenario, asked of the simulator's own command line."""
    command = [sys.executable, "-m", "sim_node", "spec", scenario]
    try:
        done = subprocess.run(command, capture_output=True, text=True, timeout=120, check=False)
    except (OSError, subprocess.TimeoutExpired) as error:
        raise TeamLaunchError(
            f"cannot ask the simulator for scenario {scenario!r} ({error}); is sim_node installed?"
        ) from error
    if done.returncode != 0:
        reason = (done.stderr.strip().splitlines() or ["no output"])[-1]
        raise TeamLaunchError(f"the simulator does not know scenario {scenario!r}: {reason}")
    return TeamSpec.from_dict(json.loads(done.stdout))


def _ros_args(params: dict[str, object]) -> list[str]:
    args: list[str] = []
    for key, value in params.items():
        text = str(value).lower() if isinstance(value, bool) else str(value)
        args += ["-p", f"{key}:={text}"]
    return args


def team_processes(args: argparse.Namespace) -> list[ProcessSpec]:
    """Every child of the team, from the parsed command line (shared with the launch file's logic)."""
    export_dir = Path(args.export).resolve()
    manifest = ExportManifest.read(export_dir)
    scenario = args.scenario or manifest.scenario
    if args.with_sim and not scenario:
        raise TeamLaunchError(f"export {str(export_dir)!r} records no scenario; pass --scenario to run the simulator")
    python = sys.executable
    specs = []
    for member in team_members(export_dir, scenario):
        params: dict[str, object] = {
            "policy": str(export_dir),
            "agent_type": member.agent_type,
            "agent_id": member.agent_id,
        }
        params.update(dict(item.split(":=", 1) for item in args.agent_param))
        argv = [python, "-m", "stsr_ros.agent_node", "--ros-args", "-r", f"__ns:=/{member.agent_id}"]
        specs.append(ProcessSpec(f"agent {member.agent_id}", argv + _ros_args(params), restart=True, ends_team=False))
    if args.with_recorder:
        if Path(args.with_recorder).exists():
            raise TeamLaunchError(
                f"--with-recorder {args.with_recorder!r} already exists; a bag is never overwritten: give a new "
                "directory"
            )
        specs.append(
            ProcessSpec(
                "recorder",
                _recorder_argv(args.with_recorder, 0),
                restart=True,
                ends_team=False,
                restart_argv=functools.partial(_recorder_argv, args.with_recorder),
            )
        )
    if args.with_sim:
        params = {
            "scenario": scenario,
            # The simulator holds episode 0 until the recorder has subscribed, so the bag starts at step 0.
            "recorders": 1 if args.with_recorder else 0,
        }
        for name in LAUNCHER_PASSES:
            value = getattr(args, name)
            if value != "":  # an empty file name is the simulator's own "none"
                params[name] = value
        argv = [python, "-m", "sim_node.ros.sim_node", "--ros-args", *_ros_args(params)]
        specs.append(ProcessSpec("sim", argv, restart=False, ends_team=True))
    return specs


def recorder_bag(bag_dir: str, restart: int) -> str:
    """The bag of the recorder's start ``restart``: BAG_DIR first, then BAG_DIR.1, BAG_DIR.2, ... after restarts.

    A restarted recorder never reopens the bag of the one that died (rosbag2 bags are not appendable, and that bag
    holds everything flushed before the death: ``python -m stsr_ros.bags repair BAG_DIR`` makes it readable).
    """
    return bag_dir if restart == 0 else f"{bag_dir}.{restart}"


def _recorder_argv(bag_dir: str, restart: int) -> list[str]:
    output = recorder_bag(bag_dir, restart)
    return [sys.executable, "-m", "stsr_ros.recorder_node", "--ros-args", *_ros_args({"output": output})]


def _die_with_parent() -> None:
    """Runs in the child before exec: the kernel sends it SIGTERM if the launcher dies, even by SIGKILL."""
    libc = ctypes.CDLL(None, use_errno=True)
    libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)


class Supervisor:
    """Starts the team's processes, restarts agents that exit, and stops everything on request."""

    def __init__(self, specs: list[ProcessSpec], *, max_restarts: int, grace_s: float, poll_s: float = 0.1) -> None:
        self.specs = specs
        self.max_restarts = max_restarts
        self.grace_s = grace_s
        self.poll_s = poll_s
        self._stop_requested = False

    def _log(self, text: str) -> None:
        print(f"[team] {text}", file=sys.stderr, flush=True)

    def _start(self, spec: ProcessSpec) -> None:
        # A new session: a terminal's Ctrl-C reaches only the launcher, which stops the children in order.
        # preexec_fn is safe here: the launcher is single-threaded.
        spec.process = subprocess.Popen(
            spec.argv,
            start_new_session=True,
            preexec_fn=_die_with_parent,  # noqa: PLW1509
        )
        self._log(f"started {spec.name} (pid {spec.process.pid})")

    def request_stop(self, signum: int, frame: FrameType | None) -> None:
        self._stop_requested = True

    def run(self) -> int:
        """Supervise until the simulator ends or a stop is requested; the exit code of the team."""
        for spec in self.specs:
            self._start(spec)
        exit_code = 0
        try:
            while not self._stop_requested:
                for spec in self.specs:
                    code = None if spec.process is None or spec.finished else spec.process.poll()
                    if code is None:
                        continue
                    if spec.ends_team:
                        self._log(f"{spec.name} finished with exit code {code}; stopping the team")
                        return code
                    if spec.restart and spec.restarts < self.max_restarts:
                        spec.restarts += 1
                        self._log(f"{spec.name} exited with code {code}; restart {spec.restarts}/{self.max_restarts}")
                        if spec.restart_argv is not None:
                            spec.argv = spec.restart_argv(spec.restarts)
                        self._start(spec)
                    else:
                        self._log(f"{spec.name} exited with code {code}; not restarting it")
                        spec.finished = True
                time.sleep(self.poll_s)
            self._log("stop requested")
            exit_code = 130
        finally:
            self.stop_all()
        return exit_code

    def stop_all(self) -> None:
        """SIGINT to every live child (rclpy shuts down cleanly), SIGKILL to those still alive after the grace time."""
        live = [s.process for s in self.specs if s.process is not None and s.process.poll() is None]
        for process in live:
            process.send_signal(signal.SIGINT)
        deadline = time.monotonic() + self.grace_s
        for process in live:
            try:
                process.wait(timeout=max(deadline - time.monotonic(), 0.0))
            except subprocess.TimeoutExpired:
                self._log(f"pid {process.pid} ignored SIGINT for {self.grace_s} s; killing it")
                process.kill()
                process.wait()


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m stsr_ros.team",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,  # --help shows every default
    )
    parser.add_argument("--export", required=True, help="export directory (python -m stsr_train export)")
    parser.add_argument("--scenario", default=None, help="scenario whose robots to start (default: the export's)")
    parser.add_argument("--with-sim", action="store_true", help="also run the simulator node")
    parser.add_argument("--with-recorder", default="", metavar="BAG_DIR", help="also record the team into a bag")
    for name in LAUNCHER_PASSES:  # the simulator's own parameters, defaults and meaning (stsr_ros/sim_parameters.py)
        spec = sim_parameter(name)
        parser.add_argument(
            f"--{name.replace('_', '-')}",
            type=type(spec.default),
            default=spec.default,
            help=f"simulator: {spec.description}",
        )
    parser.add_argument(
        "--agent-param", action="append", default=[], metavar="NAME:=VALUE", help="extra parameter for every agent"
    )
    parser.add_argument("--max-restarts", type=int, default=5, help="restarts per agent before giving up")
    parser.add_argument("--grace-s", type=float, default=5.0, help="seconds between SIGINT and SIGKILL at shutdown")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m stsr_ros.team`` and ``ros2 run stsr_ros team``."""
    args = build_parser().parse_args(argv)
    try:
        bad = [item for item in args.agent_param if ":=" not in item]
        if bad:
            raise TeamLaunchError(
                f"--agent-param {bad[0]!r} is not NAME:=VALUE; write e.g. --agent-param log_throttle_s:=1"
            )
        specs = team_processes(args)
        trusted_key = dict(item.split(":=", 1) for item in args.agent_param).get("trusted_key", "")
        if trusted_key:  # refuse an export the robots would refuse, before any process starts
            from stsr_ros.signing import verify_export  # noqa: PLC0415 - cryptography, only with a key

            verify_export(Path(args.export), trusted_key)
        # One team per domain on this host, taken before any child starts (stsr_ros.domain_lock): of two launchers
        # started at once, one runs and the other stops here.
        team_lock = hold_domain_lock("team")
    except (StsrRosError, ValueError, KeyError) as error:  # ours, and the simulator's scenario errors
        print(f"error: {error}", file=sys.stderr)
        return 2
    supervisor = Supervisor(specs, max_restarts=args.max_restarts, grace_s=args.grace_s)
    signal.signal(signal.SIGINT, supervisor.request_stop)
    signal.signal(signal.SIGTERM, supervisor.request_stop)
    try:
        return supervisor.run()
    finally:
        team_lock.release()


if __name__ == "__main__":
    sys.exit(main())
