"""The simulator in ``interface:=standard`` waits for every agent's standard endpoints before step 0.

An agent is connected when it writes its ``cmd_vel`` and ``target_pose`` and reads every unit's odometry, battery and
joint states (the reference provider reads all of them). Until then the start check names it, so an agent whose
subscriptions match late no longer misses step 0 (the race that made test_robot_io_standard_loop flaky).
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

from stsr_ros._rclpy import rclpy

import pytest
from geometry_msgs.msg import PoseStamped, Twist
from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from sensor_msgs.msg import BatteryState, JointState

from sim_node.ros.sim_node import SimNode
from stsr_ros import topics
from stsr_ros.qos import COMMAND_QOS, ROBOT_STATE_QOS

if TYPE_CHECKING:
    pass

SCENARIO = "1s1z_vs_1z"
STATE_ROLES = ((topics.ODOMETRY, Odometry), (topics.BATTERY, BatteryState), (topics.JOINT_STATES, JointState))


def _settle(executor: SingleThreadedExecutor, sim: SimNode, expected: list[str], timeout_s: float = 20.0) -> list[str]:
    """Spin until the start check names ``expected`` (discovery takes a moment), then return what it names."""
    deadline = time.monotonic() + timeout_s
    agents, _ = sim._not_connected(0)
    while agents != expected and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
        agents, _ = sim._not_connected(0)
    return agents


@pytest.mark.timeout(120)
def test_an_agent_counts_as_connected_only_once_it_reads_every_unit_state(ros_context: rclpy.Context) -> None:
    sim = SimNode(
        context=ros_context,
        parameter_overrides=[Parameter("scenario", value=SCENARIO), Parameter("interface", value="standard")],
    )
    world = sim._world
    assert world is not None
    agents, units = list(world.agents), list(world.unit_names)
    assert len(agents) == 2
    assert len(units) > len(agents)
    robots = {agent: rclpy.node.Node("robot", namespace=f"/{agent}", context=ros_context) for agent in agents}
    executor = SingleThreadedExecutor(context=ros_context)
    for node in (sim, *robots.values()):
        executor.add_node(node)
    try:
        assert _settle(executor, sim, agents, timeout_s=1.0) == agents, "no agent runs yet"
        # Both robots write their commands and read their own odometry: what the old check counted.
        for node in robots.values():
            node.create_publisher(Twist, topics.CMD_VEL, COMMAND_QOS)
            node.create_publisher(PoseStamped, topics.TARGET_POSE, COMMAND_QOS)
            node.create_subscription(Odometry, topics.ODOMETRY, lambda _msg: None, ROBOT_STATE_QOS)
        # The first robot then reads every unit's state; the second still reads only its own odometry.
        first, second = agents
        for unit in units:
            for role, message_type in STATE_ROLES:
                if (unit, role) != (first, topics.ODOMETRY):
                    robots[first].create_subscription(
                        message_type, topics.robot_topic(unit, role), lambda _msg: None, ROBOT_STATE_QOS
                    )
        assert _settle(executor, sim, [second]) == [second], "the robot reading one unit's state was not named"
        for unit in units:
            for role, message_type in STATE_ROLES:
                if (unit, role) != (second, topics.ODOMETRY):
                    robots[second].create_subscription(
                        message_type, topics.robot_topic(unit, role), lambda _msg: None, ROBOT_STATE_QOS
                    )
        assert _settle(executor, sim, []) == [], "every robot reads every state, yet one is named"
    finally:
        executor.shutdown()
        for node in (sim, *robots.values()):
            node.destroy_node()
