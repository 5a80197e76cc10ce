"""One robot on standard messages, driven from this test over DDS: cmd_vel, target_pose and /diagnostics.

The agent (a separate process, reference provider ``skirmish``) gets every unit's odometry, battery and joint states
from this test, as a robot's drivers would publish them. It must answer each step with a twist and a target pose
stamped like the step, stop the base (zero twist) when observations stop for ``observation_timeout_s`` and when it
is deactivated, send only zero twists in fallback mode (no policy), and report on ``/diagnostics``: OK with its
counters while it runs, ERROR with the reason when no policy is loaded, read with the real ``ros2 topic echo``.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

from stsr_ros._rclpy import rclpy

import pytest
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped, Twist
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState
from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor
from rclpy.utilities import try_shutdown
from sensor_msgs.msg import BatteryState, JointState

from sim_node.core import SkirmishCore, describe_world
from stsr_ros.qos import COMMAND_QOS, ROBOT_STATE_QOS
from stsr_ros.robot_io.provider import JOINT_SHIELD, JOINT_WEAPON
from stsr_ros.topics import BATTERY, CMD_VEL, JOINT_STATES, ODOMETRY, TARGET_POSE, robot_topic
from tests.ros.test_real_ros2_clients import Ros2Cli, ros2_cli  # noqa: F401 (the fixture)

if TYPE_CHECKING:
    from conftest import Processes

pytestmark = pytest.mark.ros

SCENARIO = "1s1z_vs_1z"
ROBOT = "stalker_0"


class World:
    """Plays the robots' drivers for every unit and listens to ROBOT's commands."""

    def __init__(self) -> None:
        rclpy.init()
        self.node = rclpy.node.Node("robot_drivers")
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        core = SkirmishCore(SCENARIO, 1)
        core.reset([1])
        self.core = core
        self.world = describe_world(core.scenario)
        self.publishers = {
            unit.name: (
                self.node.create_publisher(Odometry, robot_topic(unit.name, ODOMETRY), ROBOT_STATE_QOS),
                self.node.create_publisher(BatteryState, robot_topic(unit.name, BATTERY), ROBOT_STATE_QOS),
                self.node.create_publisher(JointState, robot_topic(unit.name, JOINT_STATES), ROBOT_STATE_QOS),
            )
            for unit in self.world.units
        }
        self.twists: list[tuple[float, Twist]] = []
        self.poses: list[PoseStamped] = []
        self.node.create_subscription(Twist, robot_topic(ROBOT, CMD_VEL), self._twist, COMMAND_QOS)
        self.node.create_subscription(PoseStamped, robot_topic(ROBOT, TARGET_POSE), self.poses.append, COMMAND_QOS)
        self.change_state = self.node.create_client(ChangeState, f"/{ROBOT}/agent/change_state")

    def _twist(self, msg: Twist) -> None:
        self.twists.append((time.monotonic(), msg))

    def spin_until(self, done: object, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if done():  # type: ignore[operator]
                return True
            self.executor.spin_once(timeout_sec=0.05)
        return bool(done())  # type: ignore[operator]

    def connected(self) -> bool:
        return all(p.get_subscription_count() > 0 for ps in self.publishers.values() for p in ps)

    def publish_step(self, step: int) -> None:
        stamp = Time(sec=0, nanosec=step)
        core = self.core
        for u, unit in enumerate(self.world.units):
            odometry, battery, joints = Odometry(), BatteryState(), JointState()
            odometry.header.stamp = battery.header.stamp = joints.header.stamp = stamp
            odometry.pose.pose.position.x = float(core.positions[0, u, 0])
            odometry.pose.pose.position.y = float(core.positions[0, u, 1])
            battery.charge, battery.present = float(core.health[0, u]), bool(core.alive[0, u])
            joints.name = [JOINT_SHIELD, JOINT_WEAPON]
            joints.position = [float(core.shield[0, u]), float(core.cooldown[0, u])]
            for publisher, message in zip(self.publishers[unit.name], (odometry, battery, joints), strict=True):
                publisher.publish(message)

    def deactivate(self) -> bool:
        if not self.change_state.wait_for_service(timeout_sec=30.0):
            return False
        future = self.change_state.call_async(
            ChangeState.Request(transition=Transition(id=Transition.TRANSITION_DEACTIVATE))
        )
        self.spin_until(future.done, 30.0)
        return bool(future.done() and future.result().success)

    def close(self) -> None:
        self.node.destroy_node()
        try_shutdown()


@pytest.fixture
def world(ros_domain: object) -> World:
    drivers = World()
    yield drivers
    drivers.close()


def _agent(processes: Processes, tmp_path: Path, policy: Path) -> None:
    world_file = tmp_path / "world.json"
    describe_world(SkirmishCore(SCENARIO, 1).scenario).write(world_file)
    argv = [sys.executable, "-m", "stsr_ros.agent_node", "--ros-args", "-r", f"__ns:=/{ROBOT}"]
    argv += ["-p", f"policy:={policy}", "-p", "observation_provider:=skirmish", "-p", f"world_file:={world_file}"]
    argv += ["-p", "observation_timeout_s:=0.5", "-p", "diagnostics_period_s:=0.2", "-p", "backend:=numpy"]
    processes.start("agent", argv)


def test_commands_follow_each_step_and_the_base_stops_on_timeout_and_deactivate(
    processes: Processes, trained_run: tuple[Path, Path], tmp_path: Path, world: World
) -> None:
    _agent(processes, tmp_path, trained_run[1])
    assert world.spin_until(world.connected, 120.0), processes
    for step in range(5):
        world.publish_step(step)
        assert world.spin_until(lambda s=step: len(world.poses) == s + 1 and len(world.twists) == s + 1, 60.0)
        assert (world.poses[-1].header.stamp.sec, world.poses[-1].header.stamp.nanosec) == (0, step)
    # No more observations: one zero twist after observation_timeout_s (0.5 s), no target pose. Both times are when
    # this process received the twists; the agent measures from when it sent the last answer, so only a delivery
    # jitter (under 0.1 s) separates the two clocks: a base stopped early would show well under 0.4 s.
    answered_at = world.twists[-1][0]
    assert world.spin_until(lambda: len(world.twists) == 6, 30.0)
    stopped_at, zero = world.twists[-1]
    assert stopped_at - answered_at >= 0.4
    assert (zero.linear.x, zero.linear.y, zero.angular.z) == (0.0, 0.0, 0.0)
    assert len(world.poses) == 5
    # Deactivated mid-run: the base gets a zero twist at once, and later observations are not answered.
    world.publish_step(5)
    assert world.spin_until(lambda: len(world.twists) == 7, 60.0)
    assert world.deactivate()
    assert world.spin_until(lambda: len(world.twists) == 8, 30.0)
    assert (world.twists[-1][1].linear.x, world.twists[-1][1].linear.y) == (0.0, 0.0)
    world.publish_step(6)
    world.spin_until(lambda: False, 1.0)
    assert len(world.twists) == 8


def test_fallback_mode_sends_zero_twists_and_diagnostics_says_error(
    processes: Processes,
    tmp_path: Path,
    world: World,
    ros2_cli: Ros2Cli,  # noqa: F811
) -> None:
    echo = processes.start(
        "echo",
        ros2_cli.argv("topic", "echo", "--once", "--no-daemon", "/diagnostics", "diagnostic_msgs/msg/DiagnosticArray"),
        env=ros2_cli.env(dict(os.environ)),
    )
    _agent(processes, tmp_path, tmp_path / "no-such-export")
    assert world.spin_until(world.connected, 120.0)
    for step in range(3):
        world.publish_step(step)
        assert world.spin_until(lambda s=step: len(world.twists) == s + 1, 60.0)
    assert all((t.linear.x, t.linear.y) == (0.0, 0.0) for _, t in world.twists)
    assert all(pose.header.frame_id == "" for pose in world.poses), "a fallback must not aim at a target"
    assert echo.wait(120.0) == 0, echo.output()
    echoed = echo.stdout()
    assert "- level: \"\\x02\"\n  name: 'stsr_agent: stalker_0'\n" in echoed, echoed  # ERROR
    assert "  message: 'no policy loaded, answering stop: no manifest.json in" in echoed, echoed
    assert "  hardware_id: stalker_0\n" in echoed, echoed
    assert "  - key: fallbacks\n" in echoed, echoed
    assert "  - key: observation_timeouts\n" in echoed, echoed
