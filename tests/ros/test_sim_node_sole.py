"""A running simulator stops when a second simulator appears on its domain (issue 30, N5 across hosts).

The domain lock (stsr_ros.domain_lock) is per host, and the start check sees only writers discovered before step 0,
so two teams started at the same instant on two hosts of one domain could both run and answer each other's robots.
While it runs, the simulator checks (at most every SOLE_SIMULATOR_CHECK_S) that no other simulator (a node named
``sim``) writes /episode, and stops with SimNodeConflictError otherwise. Other writers (a respawned agent's lingering
old writer on an action topic, a rogue node under another name) are no reason to stop: else any node could stop a
team by creating a writer.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

from stsr_ros._rclpy import rclpy

import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from stsr_msgs.msg import AgentAction, AgentObservation, EpisodeStatus

from sim_node.ros.sim_node import SimNode, SimNodeConflictError
from stsr_ros import topics
from stsr_ros.qos import ACTION_QOS, EPISODE_QOS, OBSERVATION_QOS

if TYPE_CHECKING:
    pass

pytestmark = pytest.mark.ros


def _spin_until(executor: SingleThreadedExecutor, done: object, timeout_s: float = 20.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while not done() and time.monotonic() < deadline:  # type: ignore[operator]
        executor.spin_once(timeout_sec=0.05)
    return bool(done())  # type: ignore[operator]


@pytest.mark.timeout(120)
def test_a_second_simulator_stops_the_run_but_other_writers_do_not(ros_context: rclpy.Context) -> None:
    sim = SimNode(context=ros_context, parameter_overrides=[Parameter("scenario", value="1s1z_vs_1z")])
    rogue = rclpy.node.Node("rogue", context=ros_context)
    other_host = rclpy.node.Node("sim", namespace="/", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    for node in (sim, rogue, other_host):
        executor.add_node(node)
    robot = sim.spec.agent_names[0]
    try:
        assert sim.other_simulators() == 0
        sim.check_sole_simulator(0, 0)  # alone: no error
        # A lingering agent writer, a rogue observation writer and a rogue /episode writer under another name.
        rogue.create_publisher(AgentAction, topics.robot_topic(robot, topics.ACTION), ACTION_QOS)
        rogue.create_publisher(AgentObservation, topics.robot_topic(robot, topics.OBSERVATION), OBSERVATION_QOS)
        rogue.create_publisher(EpisodeStatus, topics.EPISODE, EPISODE_QOS)
        assert _spin_until(executor, lambda: sim.count_publishers(topics.EPISODE) == 2)
        assert sim.other_simulators() == 0
        sim._next_sole_check = 0.0  # the check's throttle: the next step checks
        sim.check_sole_simulator(1, 0)
        # Another host's simulator of the same team.
        other_host.create_publisher(EpisodeStatus, topics.EPISODE, EPISODE_QOS)
        assert _spin_until(executor, lambda: sim.other_simulators() == 1)
        sim._next_sole_check = 0.0
        with pytest.raises(SimNodeConflictError, match=r"1 other simulator\(s\) write /episode .*episode 3 step 17"):
            sim.check_sole_simulator(3, 17)
    finally:
        executor.shutdown()
        for node in (rogue, other_host, sim):
            node.destroy_node()
