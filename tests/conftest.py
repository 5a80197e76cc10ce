"""Shared test machinery: an isolated DDS domain per ROS test, and processes that are always cleaned up.

Every test marked ``ros`` gets, without asking, its own ``ROS_DOMAIN_ID`` (locked for the test's duration, so
parallel pytest runs on one machine never share one) and ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, both in
``os.environ`` and in the environment of the processes it starts with the ``processes`` fixture.
"""

from __future__ import annotations

import fcntl
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import pytest

from tests.helpers.built_once import built_once

# Domain ids 1..100: inside the range every RMW accepts (0..101), 0 left to whatever else runs on the machine.
_DOMAIN_IDS = range(1, 101)
_LOCK_DIR = Path(tempfile.gettempdir()) / "stsr-test-ros-domains"


@dataclass(frozen=True)
class RosDomain:
    """The DDS domain a ROS test runs in."""

    domain_id: int

    def env(self) -> dict[str, str]:
        """The current environment plus this domain and loopback-only discovery."""
        return {
            **os.environ,
            "ROS_DOMAIN_ID": str(self.domain_id),
            "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
        }


@pytest.fixture
def ros_domain(monkeypatch: pytest.MonkeyPatch) -> Iterator[RosDomain]:
    """A DDS domain id no other test on this machine holds, applied to os.environ for the test."""
    _LOCK_DIR.mkdir(exist_ok=True)
    ids = list(_DOMAIN_IDS)
    start = random.randrange(len(ids))
    for domain_id in ids[start:] + ids[:start]:
        lock = (_LOCK_DIR / f"{domain_id}.lock").open("w")
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            lock.close()
            continue
        try:
            monkeypatch.setenv("ROS_DOMAIN_ID", str(domain_id))
            monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
            yield RosDomain(domain_id)
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)
            lock.close()
        return
    pytest.fail(f"all ROS domain ids {_DOMAIN_IDS!r} are held by other tests; lock files in {str(_LOCK_DIR)!r}")


@pytest.fixture
def ros_context(ros_domain: RosDomain) -> Iterator[Any]:
    """An rclpy context of the test's own (in-process nodes) on its domain, shut down after the test."""
    from stsr_ros._rclpy import rclpy

    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        yield context
    finally:
        rclpy.shutdown(context=context)


UNTRAINED_EXPORT_SCENARIO = "1s1z_vs_1z"


@pytest.fixture(scope="session")
def export_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An untrained network of 1s1z_vs_1z's types (seed 0, hidden size 16), exported as the trainer exports.

    Built once per session and shared by every xdist worker (``built_once``): read-only, copy it to change it.
    """
    return built_once(tmp_path_factory, "untrained-export", _untrained_export) / "export"


def _untrained_export(folder: Path) -> None:
    import torch

    from sim_node.core import SkirmishCore
    from stsr_train.config import NetworkConfig
    from stsr_train.method.networks import AgentNetwork
    from stsr_train.robots.export import export_type_policies

    spec = SkirmishCore(UNTRAINED_EXPORT_SCENARIO, num_worlds=1).spec
    torch.manual_seed(0)
    network = AgentNetwork(spec, "type", True, NetworkConfig(hidden_size=16)).eval()
    policies = {t.name: network.type_policy(t.name) for t in spec.types}
    (folder / "export").mkdir()
    export_type_policies(
        policies, spec, 16, folder / "export", source_run="r", source_step=0, scenario=UNTRAINED_EXPORT_SCENARIO
    )


@pytest.fixture(autouse=True)
def _ros_isolation(request: pytest.FixtureRequest) -> None:
    if request.node.get_closest_marker("ros") is not None:
        request.getfixturevalue("ros_domain")


@dataclass
class StartedProcess:
    """A process started by :class:`Processes`; its stdout and stderr go to files."""

    name: str
    popen: subprocess.Popen[bytes]
    stdout_path: Path
    stderr_path: Path

    def stdout(self) -> str:
        return self.stdout_path.read_text(errors="replace")

    def stderr(self) -> str:
        return self.stderr_path.read_text(errors="replace")

    def output(self) -> str:
        """Both streams, labelled, for failure messages."""
        return f"stdout:\n{self.stdout()}\nstderr:\n{self.stderr()}"

    def wait(self, timeout: float) -> int:
        """Wait for the process to exit by itself; fail the test (with its output) if it does not in time."""
        try:
            return self.popen.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            pytest.fail(f"{self.name} did not exit within {timeout} s\n{self.output()}")

    def wait_for_output(self, text: str, timeout: float) -> None:
        """Wait until ``text`` appears in stdout; fail early if the process exits without printing it."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if text in self.stdout():
                return
            if self.popen.poll() is not None:
                break
            time.sleep(0.05)
        if text in self.stdout():
            return
        pytest.fail(f"{self.name} did not print {text!r} in {timeout} s\n{self.output()}")


class Processes:
    """Starts processes in their own process group and ends every one at teardown (SIGINT, then SIGKILL)."""

    def __init__(self, log_dir: Path, env: dict[str, str]) -> None:
        self._log_dir = log_dir
        self._env = env
        self._started: list[StartedProcess] = []

    def start(self, name: str, args: Sequence[str], *, env: dict[str, str] | None = None) -> StartedProcess:
        stdout_path = self._log_dir / f"{name}.stdout"
        stderr_path = self._log_dir / f"{name}.stderr"
        files: list[IO[bytes]] = [stdout_path.open("wb"), stderr_path.open("wb")]
        try:
            popen = subprocess.Popen(
                list(args),
                stdin=subprocess.DEVNULL,
                stdout=files[0],
                stderr=files[1],
                env=env if env is not None else self._env,
                start_new_session=True,
            )
        finally:
            for file in files:
                file.close()
        process = StartedProcess(name, popen, stdout_path, stderr_path)
        self._started.append(process)
        return process

    def start_python(self, name: str, code: str, *args: str) -> StartedProcess:
        """Run ``code`` with this interpreter, as ``python -c code args...``."""
        return self.start(name, [sys.executable, "-c", code, *args])

    def stop_all(self, grace: float = 5.0) -> None:
        for process in self._started:
            _end_process_group(process.popen, grace)


def _end_process_group(popen: subprocess.Popen[bytes], grace: float) -> None:
    if popen.poll() is None:
        # SIGINT first: rclpy shuts its node down cleanly on it.
        _signal_group(popen.pid, signal.SIGINT)
        try:
            popen.wait(timeout=grace)
        except subprocess.TimeoutExpired:
            _signal_group(popen.pid, signal.SIGKILL)
            popen.wait(timeout=grace)
    # The group may still hold children (a launcher's nodes) that outlive the leader.
    _signal_group(popen.pid, signal.SIGKILL)


def _signal_group(pgid: int, signum: signal.Signals) -> None:
    try:
        os.killpg(pgid, signum)
    except ProcessLookupError:
        return


@pytest.fixture
def processes(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Processes]:
    """Start helper processes (ROS nodes, CLIs); all are ended when the test ends, whatever its outcome.

    In a ``ros`` test they run in the test's DDS domain with loopback-only discovery.
    """
    env = dict(os.environ)
    if request.node.get_closest_marker("ros") is not None:
        env = request.getfixturevalue("ros_domain").env()
    log_dir = tmp_path / "process-logs"
    log_dir.mkdir()
    started = Processes(log_dir, env)
    try:
        yield started
    finally:
        started.stop_all()
