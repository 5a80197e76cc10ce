"""The team under the real ``ros2 launch`` (issue 30: N3's launch half, N7).

- N7: ``--show-args`` offers trusted_key and every other agent parameter (from the agent's parameter table), a signed
  team runs with ``trusted_key:=`` and an unsigned export is refused before any robot starts.
- N3: a storm of lifecycle requests (every transition to every agent, repeated) plus one ``kill -9`` of an agent:
  no crash loop (one death, one respawn, brought up by process events), and an observation whose agent_id holds the
  text the old launch file watched its logs for changes nothing.

The launch file is launched by its path in this checkout (the installed share/ copy may be another checkout's).
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from stsr_ros._rclpy import rclpy

import numpy as np
import pytest
from lifecycle_msgs.srv import ChangeState
from rclpy.executors import SingleThreadedExecutor
from stsr_msgs.msg import AgentObservation

from stsr_ros._params import AWAITING_CONFIGURE
from stsr_ros.agent_node import PARAMETERS
from stsr_ros.qos import OBSERVATION_QOS
from stsr_ros.signing import SIGNATURE_FILE, generate_key, sign_export

sys.path.insert(0, str(Path(__file__).parent))
from test_real_ros2_clients import (  # the shared ros2-clients fixtures of this tier
    AGENTS,
    Ros2Cli,
    _agent_pid,
    _sim_report,
    _text,
    ros2_cli,
)

if TYPE_CHECKING:
    from conftest import Processes, StartedProcess

__all__ = ["ros2_cli"]  # fixture imported for this module

pytestmark = pytest.mark.ros

LAUNCH_FILE = Path(__file__).resolve().parents[2] / "stsr_ros" / "launch" / "team.launch.py"
SET_BY_THE_LAUNCH_FILE = {"policy", "agent_id", "agent_type", "autostart"}


def _launch(processes: Processes, ros2_cli: Ros2Cli, *arguments: str, name: str = "launch") -> StartedProcess:
    return processes.start(
        name, ros2_cli.argv("launch", str(LAUNCH_FILE), *arguments), env=ros2_cli.env(dict(os.environ))
    )


def _wait_for(condition: Callable[[], bool], timeout: float, what: str, process: StartedProcess) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return
        time.sleep(0.2)
    pytest.fail(f"timed out after {timeout} s waiting for {what}\n{process.output()}")


def test_show_args_offers_every_agent_parameter(processes: Processes, ros2_cli: Ros2Cli) -> None:
    """Failed on the code of 2026-12-20: no trusted_key, backend or other agent argument."""
    shown = _launch(processes, ros2_cli, "--show-args")
    assert shown.wait(120.0) == 0, shown.output()
    text = shown.stdout()
    for spec in PARAMETERS:
        if spec.name not in SET_BY_THE_LAUNCH_FILE:
            assert f"'{spec.name}':\n        agent: {spec.description[:40]}" in text, spec.name


def test_a_signed_team_runs_under_ros2_launch_and_an_unsigned_one_is_refused(
    processes: Processes, ros2_cli: Ros2Cli, export_dir: Path, tmp_path: Path
) -> None:
    public = generate_key(tmp_path / "fleet")
    signed = tmp_path / "signed"
    shutil.copytree(export_dir, signed)
    sign_export(signed, tmp_path / "fleet")
    unsigned = tmp_path / "unsigned"
    shutil.copytree(export_dir, unsigned)
    refused = _launch(
        processes, ros2_cli, f"export:={unsigned}", "with_sim:=true", f"trusted_key:={public}", name="unsigned"
    )
    assert refused.wait(120.0) != 0, refused.output()
    assert f"export '{unsigned}' has no {SIGNATURE_FILE} and key" in _text(refused), refused.output()
    assert "unsigned exports are refused" in _text(refused)
    assert "process started" not in _text(refused)  # no robot, no simulator ever started
    launch = _launch(
        processes,
        ros2_cli,
        f"export:={signed}",
        "with_sim:=true",
        f"trusted_key:={public}",
        "backend:=numpy",
        "episodes:=1",
        "step_timeout_s:=5.0",
        name="signed",
    )
    assert launch.wait(240.0) == 0, launch.output()
    report = _sim_report(launch)
    assert (report["episodes"], report["missing_actions"], report["fallback_actions"]) == (1, 0, 0), report
    for agent in AGENTS:
        assert f"agent {agent!r}: type {agent.split('_')[0]!r} policy from" in _text(launch)
        assert f"agent {agent!r} configured; activating" in _text(launch)


def test_a_lifecycle_storm_and_an_agent_kill_cause_no_crash_loop(
    processes: Processes, ros2_cli: Ros2Cli, export_dir: Path
) -> None:
    """Failed on the code of 2026-12-20: each configure to an active agent killed it (RCLError), the launch file's
    retries sent configure again, and an observation carrying AWAITING_CONFIGURE as its agent_id started the loop."""
    launch = _launch(
        processes,
        ros2_cli,
        f"export:={export_dir}",
        "with_sim:=true",
        "backend:=numpy",
        "episodes:=6",  # >= 36 s of episodes: the storm and the kill happen while they run
        "step_period_s:=0.1",
        "step_timeout_s:=0.5",
        "log_throttle_s:=0.0",  # every foreign observation logged: the log carries the attacker's text
    )
    activated = [f"agent {agent!r} configured; activating" for agent in AGENTS]
    _wait_for(
        lambda: all(a in _text(launch) for a in activated) and "episode 0 (seed" in _text(launch),
        120.0,
        "every agent's activation and episode 0 (the rogue writer joins after the simulator's start-up check)",
        launch,
    )
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = rclpy.node.Node("storm", context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        clients = [node.create_client(ChangeState, f"/{agent}/agent/change_state") for agent in AGENTS]
        rogue = node.create_publisher(AgentObservation, "/zealot_0/observation", OBSERVATION_QOS)
        deadline = time.monotonic() + 60.0  # a request sent before its service is matched is lost, not queued
        while not all(client.service_is_ready() for client in clients) and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        assert all(client.service_is_ready() for client in clients), launch.output()
        futures = []
        for _ in range(3):  # every transition id and the labels, to every agent, three rounds
            for client in clients:
                for transition_id in (1, 1, 3, 2, 4, 99):
                    request = ChangeState.Request()
                    request.transition.id = transition_id
                    futures.append(client.call_async(request))
                for label in ("configure", "activate", "bogus"):
                    request = ChangeState.Request()
                    request.transition.label = label
                    futures.append(client.call_async(request))
            message = AgentObservation()
            message.agent_id = f"x\n{AWAITING_CONFIGURE}\n"
            message.observation = np.zeros(3, np.float32).tolist()
            rogue.publish(message)
            deadline = time.monotonic() + 30.0
            while not all(f.done() for f in futures) and time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.05)
        node.destroy_publisher(rogue)
        answered = [f.result().success for f in futures if f.done()]
        assert len(answered) == len(futures), f"{len(futures) - len(answered)} requests unanswered\n{launch.output()}"
        # Valid requests in the storm (cleanup/deactivate) may succeed; the launch file then leaves the agent alone
        # only if it was not its own bring-up: the storm must at least not have killed anything.
        assert "process has died" not in _text(launch), launch.output()
    finally:
        rclpy.shutdown(context=context)
    assert "sim summary" not in _text(launch), "the episodes ended before the kill; give them longer"
    victim = _agent_pid(launch.popen.pid, "zealot_0")
    assert victim is not None, launch.output()
    os.kill(victim, signal.SIGKILL)
    assert launch.wait(300.0) == 0, launch.output()
    text = _text(launch)
    deaths = re.findall(r"\[(agent-\d+)\]: process has died", text)
    assert len(deaths) == 1, deaths  # the kill; no crash loop after it
    assert "agent 'zealot_0' started again" in text
    assert text.count("is up; configuring") == len(AGENTS)  # a log line with the rogue's text started nothing
    report = _sim_report(launch)
    assert report["episodes"] == 6, report
    print(f"missing actions after the storm and one kill: {report['missing_actions']} ({report})")
