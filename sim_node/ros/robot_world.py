"""The simulator as a robot world: the sim node's ``interface:=standard`` mode, standard messages only.

Each step, for every unit ``u`` (the agents, and the opponents as ``opponent_<j>``), the world publishes what a
team of real robots and their perception would: ``/<u>/odom`` (nav_msgs/Odometry, map frame), ``/<u>/battery``
(sensor_msgs/BatteryState: ``charge`` = health, ``capacity`` = max health, ``percentage`` = their ratio, ``present``
= alive) and ``/<u>/joint_states`` (sensor_msgs/JointState: joints ``shield`` and ``weapon_cooldown``). Every
message of step s of episode e is stamped sec=e, nanosec=s (the provider's ``world`` mode). It takes each robot's
``/<robot>/cmd_vel`` (geometry_msgs/Twist) and ``/<robot>/target_pose`` (geometry_msgs/PoseStamped, stamped with
the step) and turns them back into the robot's action:

- a target pose in the ``map`` frame: the target slot whose unit stands at that position (attack_k / heal_k);
- else the twist: zero is stop (no-op for a dead unit); otherwise the move along the larger of ``linear.x`` (east
  +) and ``linear.y`` (north +).

A robot's answer for a step is complete when its target pose of that step and a twist since the step was published
have both arrived. The core, and so every rule, is the same as in the ``stsr`` mode.
"""

from __future__ import annotations

import functools
from typing import TYPE_CHECKING

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped, Twist
from nav_msgs.msg import Odometry
from sensor_msgs.msg import BatteryState, JointState
from stsr_msgs.msg import AgentAction

from sim_node.core import N_BASE_ACTIONS, SkirmishCore, describe_world
from stsr_ros import topics
from stsr_ros.qos import COMMAND_QOS, ROBOT_STATE_QOS
from stsr_ros.robot_io.provider import JOINT_SHIELD, JOINT_WEAPON

if TYPE_CHECKING:
    from rclpy.node import Node
    from rclpy.publisher import Publisher
    from rclpy.subscription import Subscription

__all__ = ["TARGET_TOLERANCE", "RobotWorld"]

TARGET_TOLERANCE = 1e-3
"""How far (map units) a target pose may lie from the unit of a target slot and still name it."""
_STILL = 1e-9


class RobotWorld:
    """Publishes one world's units as standard messages and decodes the robots' commands into actions."""

    def __init__(self, node: Node, core: SkirmishCore, deliver: object) -> None:
        self.node = node
        self.core = core
        self.world = describe_world(core.scenario)
        self._deliver = deliver  # SimNode._on_action(agent, AgentAction)
        self.unit_names = tuple(unit.name for unit in self.world.units)
        self.agents = core.spec.agent_names
        self._odometry: list[Publisher] = []
        self._battery: list[Publisher] = []
        self._joints: list[Publisher] = []
        for name in self.unit_names:
            self._odometry.append(
                node.create_publisher(Odometry, topics.robot_topic(name, topics.ODOMETRY), ROBOT_STATE_QOS)
            )
            self._battery.append(
                node.create_publisher(BatteryState, topics.robot_topic(name, topics.BATTERY), ROBOT_STATE_QOS)
            )
            self._joints.append(
                node.create_publisher(JointState, topics.robot_topic(name, topics.JOINT_STATES), ROBOT_STATE_QOS)
            )
        self.twist_subscriptions: list[Subscription] = []
        self.target_subscriptions: list[Subscription] = []
        for agent in self.agents:
            for message_type, role, callback, kept in (
                (Twist, topics.CMD_VEL, self._on_twist, self.twist_subscriptions),
                (PoseStamped, topics.TARGET_POSE, self._on_target, self.target_subscriptions),
            ):
                kept.append(
                    node.create_subscription(
                        message_type, topics.robot_topic(agent, role), functools.partial(callback, agent), COMMAND_QOS
                    )
                )
        self.unmatched_targets = 0
        """Target poses that named no target slot of the robot (taken as stop, then refused or kept by the core)."""
        self._step: tuple[int, int] = (-1, -1)
        self._twists: dict[str, Twist] = {}
        self._targets: dict[str, PoseStamped] = {}
        self._previous = np.zeros((len(self.unit_names), 2), dtype=np.float32)

    def observation_publishers(self) -> dict[str, Publisher]:
        """Each agent's own odometry publisher (the topics whose readers the sim's start check counts)."""
        return dict(zip(self.agents, self._odometry[: len(self.agents)], strict=True))

    def state_publishers(self) -> list[Publisher]:
        """Every unit's odometry, battery and joint-state publishers: each agent's provider reads all of them."""
        return [*self._odometry, *self._battery, *self._joints]

    def not_connected(self, recorders: int) -> tuple[list[str], list[str]]:
        """The robots whose agent is not connected yet, and the state topics short of ``recorders`` more readers.

        The sim node's start check in this mode. The reference provider reads every unit's state, so an agent is
        connected when its ``cmd_vel`` and ``target_pose`` have a writer and every state topic has its reader: each
        needs as many readers as there are agents. Readers are not named by agent (a robot's namespace need not be
        its name), so when a state topic is short the robots named are those whose namespace reads none of it, or
        every robot when namespaces do not tell.
        """
        agents = [
            agent
            for agent, twist, target in zip(
                self.agents, self.twist_subscriptions, self.target_subscriptions, strict=True
            )
            if twist.get_publisher_count() == 0 or target.get_publisher_count() == 0
        ]
        counts = {publisher.topic_name: publisher.get_subscription_count() for publisher in self.state_publishers()}
        short = [topic for topic, count in counts.items() if count < len(self.agents)]
        if short:
            readers = {info.node_namespace.rstrip("/") for info in self.node.get_subscriptions_info_by_topic(short[0])}
            unread = [agent for agent in self.agents if f"/{agent}" not in readers] or list(self.agents)
            agents = sorted(set(agents) | set(unread), key=self.agents.index)
        unrecorded = sorted(topic for topic, count in counts.items() if count < len(self.agents) + recorders)
        return agents, [] if short else unrecorded

    def publish(self, episode_id: int, step: int) -> None:
        """Every unit's odometry, battery and joint states of this step, stamped (sec=episode, nanosec=step)."""
        self._step = (episode_id, step)
        self._twists.clear()
        self._targets.clear()
        stamp = Time(sec=episode_id, nanosec=step)
        core, world = self.core, self.world
        positions, health, alive = core.positions[0], core.health[0], core.alive[0]
        shield, cooldown = core.shield[0], core.cooldown[0]
        velocity = (
            (positions - self._previous) / np.float32(world.step_seconds) if step > 0 else np.zeros_like(positions)
        )
        self._previous = positions.copy()
        for u, name in enumerate(self.unit_names):
            odometry = Odometry()
            odometry.header.stamp = stamp
            odometry.header.frame_id = topics.WORLD_FRAME
            odometry.child_frame_id = f"{name}/base_link"
            odometry.pose.pose.position.x = float(positions[u, 0])
            odometry.pose.pose.position.y = float(positions[u, 1])
            odometry.pose.pose.orientation.w = 1.0
            odometry.twist.twist.linear.x = float(velocity[u, 0])
            odometry.twist.twist.linear.y = float(velocity[u, 1])
            battery = BatteryState()
            battery.header.stamp = stamp
            battery.header.frame_id = f"{name}/base_link"
            battery.charge = float(health[u])
            battery.capacity = battery.design_capacity = world.units[u].max_health
            battery.percentage = float(health[u] / np.float32(world.units[u].max_health))
            battery.present = bool(alive[u])
            battery.location = name
            joints = JointState()
            joints.header.stamp = stamp
            joints.name = [JOINT_SHIELD, JOINT_WEAPON]
            joints.position = [float(shield[u]), float(cooldown[u])]
            self._odometry[u].publish(odometry)
            self._battery[u].publish(battery)
            self._joints[u].publish(joints)

    def _on_twist(self, agent: str, msg: Twist) -> None:
        self._twists[agent] = msg
        self._complete(agent)

    def _on_target(self, agent: str, msg: PoseStamped) -> None:
        if (int(msg.header.stamp.sec), int(msg.header.stamp.nanosec)) != self._step:
            return  # a command of another step: the sim node counts it late when it is one
        self._targets[agent] = msg
        self._complete(agent)

    def _complete(self, agent: str) -> None:
        twist, target = self._twists.get(agent), self._targets.get(agent)
        if twist is None or target is None:
            return
        answer = AgentAction()
        answer.agent_id = agent
        answer.episode_id, answer.step = self._step
        answer.action = self.decode(agent, twist, target)
        self._deliver(agent, answer)  # type: ignore[operator]

    def decode(self, agent: str, twist: Twist, target: PoseStamped) -> int:
        """The action a robot's twist and target pose stand for (module doc)."""
        i = self.agents.index(agent)
        core = self.core
        if target.header.frame_id:
            x, y = target.pose.position.x, target.pose.position.y
            layout = self.world.type_of(agent)
            for k in range(layout.n_targets):
                unit = int(core.target_units[0, i, k])
                if unit < len(self.unit_names):
                    ux, uy = core.positions[0, unit]
                    if abs(ux - x) <= TARGET_TOLERANCE and abs(uy - y) <= TARGET_TOLERANCE:
                        return N_BASE_ACTIONS + k
            self.unmatched_targets += 1
        vx, vy = twist.linear.x, twist.linear.y
        if abs(vx) <= _STILL and abs(vy) <= _STILL:
            return 1 if core.alive[0, i] else 0
        if abs(vx) >= abs(vy):
            return 4 if vx > 0 else 5
        return 2 if vy > 0 else 3
