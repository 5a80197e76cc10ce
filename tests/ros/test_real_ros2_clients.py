"""The stock ROS 2 Jazzy command-line clients against this project: ``ros2 pkg``, ``ros2 run``, ``ros2 launch``,
``ros2 topic echo``, ``ros2 lifecycle get``, exactly as a user of a Jazzy install runs them.

The clients (ros2cli, launch, launch_ros, ...) have no wheels; ``../shared/ros2-clients/`` (beside the checkout, or
where ``STSR_ROS2_CLIENTS`` points) holds their Jazzy sources and an ``install.sh`` that installs them into a plain
folder once per session. Without that folder these tests skip, and tests/unit/test_packaging_ros_run.py still checks
the ``ros2 run`` resolution by imitation. ``ros2 node``/``topic``/``lifecycle`` calls get ``--no-daemon`` so that no
ros2 daemon outlives a test.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest

from stsr_ros._params import ParameterSpec
from tests.helpers.built_once import built_once

if TYPE_CHECKING:
    from conftest import Processes, StartedProcess

pytestmark = pytest.mark.ros

SCENARIO = "1s1z_vs_1z"
AGENTS = ("stalker_0", "zealot_0")
REPO_ROOT = Path(__file__).resolve().parents[2]


def ros2_clients_dir() -> Path:
    """The shared folder with the clients' sources: ``$STSR_ROS2_CLIENTS``, else ``../shared/ros2-clients``."""
    given = os.environ.get("STSR_ROS2_CLIENTS")
    return Path(given) if given else REPO_ROOT.parent / "shared" / "ros2-clients"


@dataclass(frozen=True)
class Ros2Cli:
    """The installed ``ros2`` command and the environment it needs to find this project's packages."""

    executable: Path

    def argv(self, *args: str) -> list[str]:
        return [str(self.executable), *args]

    def env(self, base: dict[str, str]) -> dict[str, str]:
        # ament_index finds stsr_ros and sim_node (their markers, package.xml, lib/<pkg>/<exe>) under the venv prefix.
        return {**base, "AMENT_PREFIX_PATH": sys.prefix}


@pytest.fixture(scope="session")
def ros2_cli(tmp_path_factory: pytest.TempPathFactory) -> Ros2Cli:
    folder = ros2_clients_dir()
    if not (folder / "install.sh").is_file():
        pytest.skip(
            f"no ROS 2 client sources: {str(folder)!r} (from $STSR_ROS2_CLIENTS, else ../shared/ros2-clients beside "
            "the checkout) holds no install.sh; tests/unit/test_packaging_ros_run.py checks `ros2 run` resolution "
            "without them"
        )
    # Installed once per session and shared by every xdist worker (several modules use it).
    target = built_once(tmp_path_factory, "ros2-clients", lambda into: _install_ros2_clients(folder, into))
    return Ros2Cli(target / "bin" / "ros2")


def _install_ros2_clients(folder: Path, target: Path) -> None:
    done = subprocess.run(
        ["bash", str(folder / "install.sh"), sys.executable, str(target)],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    if not (target / "ros2service").exists():
        _write_ros2service_api(target)


# ros2lifecycle imports one function of ros2service (`ros2 lifecycle get` lists the nodes that offer get_state), and
# the shared folder has no ros2service: until it does, the fixture writes that function, as ros2service has it.
_ROS2SERVICE_API = """\"\"\"ros2service.api.get_service_names_and_types as ros2service (Jazzy) has it.\"\"\"
from rclpy.topic_or_service_is_hidden import topic_or_service_is_hidden


def get_service_names_and_types(*, node, include_hidden_services=False):
    service_names_and_types = node.get_service_names_and_types()
    if not include_hidden_services:
        service_names_and_types = [
            (name, types) for (name, types) in service_names_and_types if not topic_or_service_is_hidden(name)
        ]
    return service_names_and_types
"""


def _write_ros2service_api(target: Path) -> None:
    api = target / "ros2service" / "api"
    api.mkdir(parents=True)
    (target / "ros2service" / "__init__.py").write_text("")
    (api / "__init__.py").write_text(_ROS2SERVICE_API)


def _run(ros2_cli: Ros2Cli, *args: str, timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        ros2_cli.argv(*args),
        capture_output=True,
        text=True,
        timeout=timeout,
        env=ros2_cli.env(dict(os.environ)),
        check=False,
    )


def _run_until(
    ros2_cli: Ros2Cli, accept: Callable[[subprocess.CompletedProcess[str]], bool], *args: str, timeout: float = 60.0
) -> subprocess.CompletedProcess[str]:
    """Run a ros2 command again until ``accept`` takes its result or ``timeout`` passes; the last result."""
    deadline = time.monotonic() + timeout
    while True:
        done = _run(ros2_cli, *args, timeout=timeout)
        if accept(done) or time.monotonic() > deadline:
            return done
        time.sleep(0.5)


def _node_parameters(module: str) -> tuple[ParameterSpec, ...]:
    imported = __import__(module, fromlist=["PARAMETERS"])
    return tuple(imported.PARAMETERS)


def test_ros2_pkg_executables_lists_every_executable(ros2_cli: Ros2Cli) -> None:
    listed = [
        line
        for package in ("stsr_ros", "sim_node")
        for line in _run(ros2_cli, "pkg", "executables", package).stdout.splitlines()
    ]
    assert sorted(listed) == ["sim_node sim", "stsr_ros agent", "stsr_ros recorder", "stsr_ros team"], listed


@pytest.mark.parametrize(
    ("package", "executable", "module"),
    [
        ("stsr_ros", "agent", "stsr_ros.agent_node"),
        ("stsr_ros", "recorder", "stsr_ros.recorder_node"),
        ("sim_node", "sim", "sim_node.ros.sim_node"),
    ],
)
@pytest.mark.parametrize("flag", ["--help", "-h"])
def test_ros2_run_help_lists_the_declared_parameters(
    ros2_cli: Ros2Cli, package: str, executable: str, module: str, flag: str
) -> None:
    started = time.monotonic()
    done = _run(ros2_cli, "run", package, executable, flag)
    assert done.returncode == 0, done.stdout + done.stderr
    assert f"usage: ros2 run {package} {executable}" in done.stdout
    for parameter in _node_parameters(module):
        assert re.search(rf"^  {parameter.name} \(\w+(\[\])?, default ", done.stdout, re.M), (parameter, done.stdout)
        assert parameter.description.split()[0] in done.stdout
    # Help never starts the node: a simulator would wait start_timeout_s (30 s) for agents, the agent would log.
    assert time.monotonic() - started < 25.0
    assert "[INFO]" not in done.stdout + done.stderr


def test_ros2_run_team_help_shows_defaults(ros2_cli: Ros2Cli) -> None:
    done = _run(ros2_cli, "run", "stsr_ros", "team", "--help")
    assert done.returncode == 0, done.stdout + done.stderr
    flat = " ".join(done.stdout.split())
    for flag, default in [("--episodes", "1"), ("--step-timeout-s", "1.0"), ("--max-restarts", "5")]:
        assert re.search(rf"{flag} \S+ .*?\(default: {re.escape(default)}\)", flat), (flag, done.stdout)


def _wait_for(condition: object, timeout: float, what: str, process: StartedProcess) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():  # type: ignore[operator]
            return
        time.sleep(0.1)
    pytest.fail(f"timed out waiting for {what}\n{process.output()}")


def test_ros2_run_agents_and_sim_for_real(
    processes: Processes, ros2_cli: Ros2Cli, export_dir: Path, tmp_path: Path
) -> None:
    """`ros2 run` of the agents and the simulator; `ros2 lifecycle get`, `ros2 node list`, `ros2 topic echo --once`."""
    env = ros2_cli.env(dict(os.environ))
    summary = tmp_path / "summary.json"
    agents = [
        processes.start(
            f"agent-{agent}",
            ros2_cli.argv(
                "run", "stsr_ros", "agent", "--ros-args", "-r", f"__ns:=/{agent}", "-p", f"policy:={export_dir}"
            ),
            env=env,
        )
        for agent in AGENTS
    ]
    # Subscribed before the simulator starts, so the first observation reaches it however loaded the machine is.
    echo = processes.start(
        "echo",
        ros2_cli.argv(
            "topic", "echo", "--once", "--no-daemon", "/stalker_0/observation", "stsr_msgs/msg/AgentObservation"
        ),
        env=env,
    )

    # The agents take a moment to start, and without a daemon each CLI call discovers the graph itself during
    # --spin-time: retry until the answer comes (bounded), then check it.
    state = _run_until(
        ros2_cli,
        lambda done: done.returncode == 0,
        "lifecycle",
        "get",
        "/zealot_0/agent",
        "--no-daemon",
        "--spin-time",
        "2",
    )
    assert state.returncode == 0, state.stdout + state.stderr + agents[1].output()
    assert state.stdout.strip() == "active [3]", state.stdout

    expected_nodes = {"/stalker_0/agent", "/zealot_0/agent"}
    nodes = _run_until(
        ros2_cli,
        lambda done: expected_nodes <= set(done.stdout.split()),
        "node",
        "list",
        "--no-daemon",
        "--spin-time",
        "2",
    )
    assert expected_nodes <= set(nodes.stdout.split()), nodes.stdout + nodes.stderr

    # The simulator starts after those checks: five short episodes can be over before a CLI call discovers it (seen
    # on a quiet machine). It holds episode 0 until both agents are connected; its summary proves it ran.
    sim = processes.start(
        "sim",
        ros2_cli.argv(
            "run",
            "sim_node",
            "sim",
            "--ros-args",
            "-p",
            f"scenario:={SCENARIO}",
            "-p",
            "episodes:=5",
            "-p",
            "step_period_s:=0.05",
            "-p",
            "step_timeout_s:=5.0",
            "-p",
            "start_timeout_s:=60.0",
            "-p",
            f"summary_file:={summary}",
        ),
        env=env,
    )

    assert echo.wait(120.0) == 0, echo.output() + sim.output()
    echoed = echo.stdout()
    assert "agent_id: stalker_0" in echoed, echoed
    assert "agent_type: stalker" in echoed, echoed
    assert re.search(r"^step: \d+$", echoed, re.M), echoed

    assert sim.wait(180.0) == 0, sim.output()
    report = json.loads(summary.read_text())
    assert report["episodes"] == 5, report
    # Every step answered by the two `ros2 run` agents (the 5 s step timeout absorbs a loaded machine's stalls).
    assert report["missing_actions"] == 0, report
    assert report["fallback_actions"] == 0, report
    for agent in agents:
        assert agent.popen.poll() is None, agent.output()  # still serving after the simulator left


def _launch(processes: Processes, ros2_cli: Ros2Cli, export_dir: Path, *arguments: str) -> StartedProcess:
    return processes.start(
        "launch",
        ros2_cli.argv("launch", "stsr_ros", "team.launch.py", f"export:={export_dir}", "with_sim:=true", *arguments),
        env=ros2_cli.env(dict(os.environ)),
    )


def _text(process: StartedProcess) -> str:
    return process.stdout() + process.stderr()


def _sim_report(process: StartedProcess) -> dict[str, Any]:
    summary = re.search(r"sim summary: (\{.*\})", _text(process))
    assert summary is not None, process.output()
    report: dict[str, Any] = json.loads(summary.group(1))
    return report


def test_ros2_launch_team_with_sim_runs_to_the_end(processes: Processes, ros2_cli: Ros2Cli, export_dir: Path) -> None:
    """`ros2 launch stsr_ros team.launch.py ... with_sim:=true`: lifecycle events bring every agent up, the
    simulator runs its episode against them and its exit ends the launch."""
    launch = _launch(processes, ros2_cli, export_dir, "episodes:=1", "step_period_s:=0.02", "step_timeout_s:=5.0")
    assert launch.wait(240.0) == 0, launch.output()
    report = _sim_report(launch)
    assert report["episodes"] == 1, report
    assert report["missing_actions"] == 0, report
    text = _text(launch)
    for agent in AGENTS:
        # Configured by the ChangeState event, activated by the OnStateTransition handler: not by autostart.
        assert text.count(f"agent {agent!r} configured; activating") == 1, text
        assert f"agent {agent!r}: type {agent.split('_')[0]!r} policy from" in text, text


def _agent_pid(session: int, agent: str) -> int | None:
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            argv = (proc / "cmdline").read_bytes().split(b"\0")
            in_session = os.getsid(int(proc.name)) == session
        except (FileNotFoundError, ProcessLookupError, PermissionError):
            continue
        if in_session and f"__ns:=/{agent}".encode() in argv and b"--ros-args" in argv:
            return int(proc.name)
    return None


def test_ros2_launch_configures_a_respawned_agent_again(
    processes: Processes, ros2_cli: Ros2Cli, export_dir: Path
) -> None:
    launch = _launch(processes, ros2_cli, export_dir, "episodes:=5", "step_period_s:=0.05", "step_timeout_s:=0.5")
    activated = "agent 'zealot_0' configured; activating"
    _wait_for(lambda: activated in _text(launch) and "episode 0 (seed" in _text(launch), 120.0, "episode 0", launch)
    victim = _agent_pid(launch.popen.pid, "zealot_0")
    assert victim is not None, launch.output()
    os.kill(victim, signal.SIGKILL)
    _wait_for(lambda: _text(launch).count(activated) == 2, 60.0, "the respawned agent's activation", launch)
    assert launch.wait(240.0) == 0, launch.output()
    report = _sim_report(launch)
    assert report["episodes"] == 5, report
    assert report["missing_actions"] > 0, report  # the agent was really gone for a while
