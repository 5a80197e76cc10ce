"""Who may speak to the simulator node, and what it refuses to start with: an action only from the topic of the robot
it names, no second simulator on the domain, no out-of-range parameters, no traceback for an unknown scenario."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

from stsr_ros._rclpy import rclpy

import pytest
from rclpy.executors import SingleThreadedExecutor
from stsr_msgs.msg import AgentAction, AgentObservation

from stsr_ros.qos import ACTION_QOS, OBSERVATION_QOS

if TYPE_CHECKING:
    from conftest import Processes, RosDomain

pytestmark = pytest.mark.ros

SIM = [sys.executable, "-m", "sim_node.ros.sim_node", "--ros-args", "-p", "scenario:=1s1z_vs_1z"]


@pytest.mark.parametrize(
    ("params", "message"),
    [
        (["-p", "episodes:=-1"], "parameter episodes=-1 must be >= 0"),
        (["-p", "step_timeout_s:=0.0"], "parameter step_timeout_s=0.0 must be > 0"),
        (["-p", "step_timeout_s:=-2.5"], "parameter step_timeout_s=-2.5 must be > 0"),
        (["-p", "scenario:=no_such_scenario"], "unknown scenario 'no_such_scenario'"),
    ],
)
def test_bad_parameters_are_refused_with_one_line_and_exit_code_2(
    ros_domain: RosDomain, params: list[str], message: str
) -> None:
    done = subprocess.run(
        [*SIM, "-p", "start_timeout_s:=0.5", *params],
        capture_output=True,
        text=True,
        timeout=60,
        env=ros_domain.env(),
        check=False,
    )
    assert done.returncode == 2, done.stdout + done.stderr
    assert f"sim: {message}" in done.stderr
    assert "Traceback" not in done.stderr


def test_a_second_simulator_on_the_domain_is_refused(
    processes: Processes, ros_domain: RosDomain, tmp_path: Path
) -> None:
    first = processes.start("first", [*SIM, "-p", "start_timeout_s:=30.0"])
    time.sleep(2.0)  # the first one's writers are up and discovered
    # Another lock directory: as if on another host, where only the DDS check can tell (tests/ros/test_rossec_teams.py
    # has the same-host lock).
    other_host = {**ros_domain.env(), "STSR_LOCK_DIR": str(tmp_path / "other-host-locks")}
    second = processes.start("second", [*SIM, "-p", "start_timeout_s:=3.0"], env=other_host)
    assert second.wait(30.0) == 2, second.output()
    assert "sim: other writers on this team's topics {'/episode': 2," in second.stderr()
    assert "another simulator or another team runs in ROS_DOMAIN_ID=" in second.stderr()
    assert first.popen.poll() is None  # the first one was there first and goes on


def test_an_action_naming_another_robot_is_refused(processes: Processes, tmp_path: Path) -> None:
    """A rogue node answers zealot_0's observations on /stalker_0/action: the old simulator applied those actions."""
    trace, summary = tmp_path / "trace.jsonl", tmp_path / "summary.json"
    sim = processes.start(
        "sim",
        [
            *SIM,
            "-p",
            "start_timeout_s:=2.0",
            "-p",
            "step_timeout_s:=0.1",
            "-p",
            f"trace_file:={trace}",
            "-p",
            f"summary_file:={summary}",
        ],
    )
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.node.Node("rogue", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    publisher = node.create_publisher(AgentAction, "/stalker_0/action", ACTION_QOS)

    def answer(observation: AgentObservation) -> None:
        if observation.terminated or observation.truncated:
            return
        action = AgentAction()
        action.agent_id, action.episode_id, action.step, action.action = (
            "zealot_0",
            observation.episode_id,
            observation.step,
            1,
        )
        publisher.publish(action)

    node.create_subscription(AgentObservation, "/zealot_0/observation", answer, OBSERVATION_QOS)
    try:
        deadline = time.monotonic() + 60.0
        while sim.popen.poll() is None and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.01)
    finally:
        node.destroy_node()
        rclpy.shutdown(context=context)
    assert sim.wait(10.0) == 0, sim.output()
    steps = [json.loads(line) for line in trace.read_text().splitlines()]
    steps = [s for s in steps if "actions" in s]
    assert steps
    assert all("zealot_0" in s["missing"] for s in steps), "an action from /stalker_0/action was applied to zealot_0"
    report = json.loads(summary.read_text())
    assert report["foreign_actions"] >= len(steps) // 2
    assert "refused an action for agent 'zealot_0' on /stalker_0/action" in sim.stderr() + sim.stdout()
