"""The command adapter: an agent's chosen action as the commands a robot base and its effector take.

For each answered observation the adapter publishes, relative to the robot's namespace:

- ``cmd_vel`` (geometry_msgs/Twist): a move action at the type's speed (``linear.x`` east, ``linear.y`` north: a
  holonomic base whose body frame is aligned with the map), capped at ``max_linear_speed`` when that is > 0; zero for
  stop, no-op and target actions, and zero whenever the answer is a fallback;
- ``target_pose`` (geometry_msgs/PoseStamped), stamped with the observation's stamp: for a target action
  (attack_k / heal_k) the position of the unit aimed at, ``header.frame_id`` = ``map``; for every other action an
  empty ``frame_id`` (no target this step), so a turret or arm controller knows the target was dropped.

Outside the loop the adapter publishes a zero twist on deactivate and once when no observation has been answered for
``observation_timeout_s`` (the provider stopped delivering: sensors lost, a simulator gone), so the base stops.
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING

from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped, Twist

from stsr_ros import topics
from stsr_ros.qos import COMMAND_QOS

if TYPE_CHECKING:
    from rclpy.lifecycle import LifecycleNode, LifecyclePublisher

    from stsr_ros.robot_io.provider import ObservationProvider

__all__ = ["CommandAdapter"]

_ZERO = Twist()


class CommandAdapter:
    """Publishes one robot's cmd_vel and target_pose from its agent's answers."""

    def __init__(
        self, node: LifecycleNode, provider: ObservationProvider, max_linear_speed: float, observation_timeout_s: float
    ) -> None:
        self.provider = provider
        self.max_linear_speed = max_linear_speed
        self.observation_timeout_s = observation_timeout_s
        self.cmd_vel: LifecyclePublisher = node.create_lifecycle_publisher(Twist, topics.CMD_VEL, COMMAND_QOS)
        self.target_pose: LifecyclePublisher = node.create_lifecycle_publisher(
            PoseStamped, topics.TARGET_POSE, COMMAND_QOS
        )
        self.zero_twists = 0
        """Zero twists sent outside the loop (deactivate, observation timeout)."""
        self._last_answer = time.monotonic()
        self._stopped = True

    def send(self, action: int, fallback: bool, stamp: Time) -> None:
        """The commands of one answer."""
        command = self.provider.command(action)
        twist = Twist()
        if not fallback:
            vx, vy = command.linear_x, command.linear_y
            speed = math.hypot(vx, vy)
            if self.max_linear_speed > 0 and speed > self.max_linear_speed:
                vx, vy = vx * self.max_linear_speed / speed, vy * self.max_linear_speed / speed
            twist.linear.x, twist.linear.y = vx, vy
        pose = PoseStamped()
        pose.header.stamp = stamp
        if command.target is not None and not fallback:
            pose.header.frame_id = topics.WORLD_FRAME
            pose.pose.position.x, pose.pose.position.y = command.target
        pose.pose.orientation.w = 1.0
        self.cmd_vel.publish(twist)
        self.target_pose.publish(pose)
        self._last_answer = time.monotonic()
        self._stopped = False

    def stop(self) -> None:
        """A zero twist now (deactivate; the node calls it while the publisher is still active)."""
        self.cmd_vel.publish(_ZERO)
        self.zero_twists += 1
        self._stopped = True

    def check_timeout(self) -> bool:
        """Stop the base once when no answer went out for ``observation_timeout_s``; True when it did now."""
        if self._stopped or time.monotonic() - self._last_answer < self.observation_timeout_s:
            return False
        self.stop()
        return True

    def destroy(self, node: LifecycleNode) -> None:
        node.destroy_lifecycle_publisher(self.cmd_vel)
        node.destroy_lifecycle_publisher(self.target_pose)
