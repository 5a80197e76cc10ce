"""Observation providers: the plug-in point that turns a robot's standard messages into its agent's observation.

The agent node (``observation_provider:=<name>``) hands its robot's observations over to a provider instead of
subscribing to ``observation``; each observation the provider delivers is answered as one from the simulator would be
(same checks, same counters), and the answer goes to the command adapter (``stsr_ros.robot_io.commands``). The
provider runs inside the agent's process: no extra DDS hop between what the robot reports and the policy.

A provider is a class with the methods of :class:`ObservationProvider`; its factory is called as
``factory(node, agent_id)`` once the node is configured. Where a provider comes from (docs/DEPLOYMENT.md, trust):

- a name given with ``-p observation_provider:=NAME``: ``skirmish`` (:class:`SkirmishOdometryProvider`, built in), or
  an entry point of that name in the group ``stsr_ros.observation_providers`` of an installed package (installed code
  is trusted as installed);
- an import path ``package.module:Factory``, only with the node's own command-line flag
  ``--observation-provider-import package.module:Factory``. It is never read from a parameter (a parameters file or a
  launch file could set one), so no file the robot reads can make it import code.
"""

from __future__ import annotations

import functools
import importlib
from collections.abc import Callable
from dataclasses import dataclass
from importlib.metadata import entry_points
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

import numpy as np
import numpy.typing as npt
from builtin_interfaces.msg import Time
from nav_msgs.msg import Odometry
from sensor_msgs.msg import BatteryState, JointState

from stsr_ros import topics
from stsr_ros.contract.observation import MOVE_NAMES, MOVE_X, MOVE_Y, WorldDescription
from stsr_ros.errors import StsrRosError
from stsr_ros.qos import ROBOT_STATE_QOS
from stsr_ros.robot_io.skirmish import SkirmishObservation, UnitStates

if TYPE_CHECKING:
    from rclpy.node import Node
    from rclpy.subscription import Subscription

__all__ = [
    "ENTRY_POINT_GROUP",
    "JOINT_SHIELD",
    "JOINT_WEAPON",
    "PROVIDER_MODES",
    "ObservationProvider",
    "ProvidedObservation",
    "ProviderError",
    "RobotCommand",
    "SkirmishOdometryProvider",
    "load_provider_factory",
]

ENTRY_POINT_GROUP = "stsr_ros.observation_providers"
BUILT_IN = "skirmish"
# Joint names of sensor_msgs/JointState that carry the skirmish's two game-only unit states (position field).
JOINT_SHIELD = "shield"
"""Shield points left."""
JOINT_WEAPON = "weapon_cooldown"
"""Seconds until the weapon can fire again."""
PROVIDER_MODES = ("world", "robot")


class ProviderError(StsrRosError):
    """An observation provider cannot be found, loaded or configured; the message says which and what to do."""


@dataclass
class ProvidedObservation:
    """One observation of the robot, as the provider built it."""

    episode_id: int
    step: int
    observation: npt.NDArray[np.float32]
    action_mask: npt.NDArray[np.bool_]
    stamp: Time
    """The stamp of the messages it was built from (the adapter stamps its commands with it)."""


@dataclass(frozen=True)
class RobotCommand:
    """What one action asks of the robot: a velocity (map frame, units per second) and, for target actions, the
    position of the unit to attack or heal."""

    linear_x: float = 0.0
    linear_y: float = 0.0
    target: tuple[float, float] | None = None


Deliver = Callable[[ProvidedObservation], None]


class ObservationProvider(Protocol):
    """What the agent node asks of a provider."""

    def start(self, deliver: Deliver) -> None:
        """Subscribe to the robot's inputs; call ``deliver`` with each observation built (on the node's executor)."""

    def stop(self) -> None:
        """Release the subscriptions (deactivate / cleanup)."""

    def command(self, action: int) -> RobotCommand:
        """What ``action`` (chosen for the last delivered observation) asks of the robot."""


ProviderFactory = Callable[["Node", str], ObservationProvider]


def load_provider_factory(name: str, import_path: str = "") -> ProviderFactory:
    """The factory of provider ``name`` (built in or an installed entry point), or of ``import_path`` when given."""
    if import_path:
        module_name, _, attribute = import_path.partition(":")
        if not module_name or not attribute:
            raise ProviderError(
                f"--observation-provider-import {import_path!r} is not of the form package.module:Factory; give the "
                "module and the factory's name separated by ':'"
            )
        try:
            factory: ProviderFactory = getattr(importlib.import_module(module_name), attribute)
        except (ImportError, AttributeError) as error:
            raise ProviderError(
                f"--observation-provider-import {import_path!r} cannot be loaded ({type(error).__name__}: {error}); "
                "install the package that defines it in this environment"
            ) from error
        return factory
    if name == BUILT_IN:
        return SkirmishOdometryProvider
    found = [point for point in entry_points(group=ENTRY_POINT_GROUP) if point.name == name]
    if not found:
        installed = sorted({BUILT_IN, *(point.name for point in entry_points(group=ENTRY_POINT_GROUP))})
        raise ProviderError(
            f"observation_provider {name!r} is neither built in nor an installed entry point of group "
            f"{ENTRY_POINT_GROUP!r}; known providers: {installed!r} (or give --observation-provider-import "
            "package.module:Factory on the command line)"
        )
    loaded: ProviderFactory = found[0].load()
    return loaded


def _stamp_key(stamp: Time) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


class SkirmishOdometryProvider:
    """The reference provider of the skirmish scenarios: every unit's odometry, battery and joint states.

    For every unit ``u`` of the world file (``-p world_file:=``, ``python -m sim_node world SCENARIO``; teammates and
    opponents alike, opponents named ``opponent_<j>``) it reads

    - ``/<u>/odom`` (nav_msgs/Odometry): ``pose.pose.position.x`` / ``.y``, map frame, x east and y north;
    - ``/<u>/battery`` (sensor_msgs/BatteryState): ``charge`` = health points, ``present`` = alive (false: dead or
      not detected); ``capacity`` (max health) and ``percentage`` are for monitors, the layout's max health is the
      world file's;
    - ``/<u>/joint_states`` (sensor_msgs/JointState): position of joint ``shield`` (points) and ``weapon_cooldown``
      (seconds until ready); a unit without shield or weapon leaves its joint out (0).

    The provider applies sight ranges and target reach itself (the simulator's rules), so publish every unit you
    track; a unit nothing was heard of is not alive. ``provider_mode``:

    - ``world`` (the simulator's robot-world mode): every message of step s of episode e is stamped sec=e,
      nanosec=s; the observation of a step is built when every unit's three messages of that stamp are in;
    - ``robot``: built at every odometry message of the robot itself, from the latest message of every unit; one
      episode per activation, steps counted from 0.
    """

    def __init__(self, node: Node, agent_id: str) -> None:
        world_file = str(node.get_parameter("world_file").value)
        mode = str(node.get_parameter("provider_mode").value)
        if not world_file:
            raise ProviderError(
                "observation_provider 'skirmish' needs the world file: -p world_file:=FILE "
                "(write it with `python -m sim_node world SCENARIO --out FILE`)"
            )
        if mode not in PROVIDER_MODES:
            raise ProviderError(f"parameter provider_mode={mode!r} is not one of {PROVIDER_MODES!r}")
        try:
            self.world = WorldDescription.read(Path(world_file))  # JSON data only
            self.builder = SkirmishObservation(self.world, agent_id)
        except (ValueError, KeyError) as error:
            raise ProviderError(f"world file {world_file!r} does not fit agent {agent_id!r}: {error}") from error
        self.node = node
        self.mode = mode
        self.states = UnitStates.unknown(len(self.world.units))
        self._own = self.builder.index
        self._needed = 3 * len(self.world.units)
        self._arrived: dict[int, int] = {}
        self._deliver: Deliver | None = None
        self._subscriptions: list[Subscription] = []
        self._episode, self._step = 0, -1
        self._speed = self.builder.speed

    def start(self, deliver: Deliver) -> None:
        self._deliver = deliver
        self._episode += int(self._step >= 0)  # robot mode: a new activation is a new episode
        self._step = -1
        node = self.node
        for u, unit in enumerate(self.world.units):
            for role, message_type, callback in (
                (topics.ODOMETRY, Odometry, self._on_odometry),
                (topics.BATTERY, BatteryState, self._on_battery),
                (topics.JOINT_STATES, JointState, self._on_joint_states),
            ):
                self._subscriptions.append(
                    node.create_subscription(
                        message_type,
                        topics.robot_topic(unit.name, role),
                        functools.partial(callback, u),
                        ROBOT_STATE_QOS,
                    )
                )

    def stop(self) -> None:
        for subscription in self._subscriptions:
            self.node.destroy_subscription(subscription)
        self._subscriptions = []
        self._deliver = None
        self._arrived.clear()

    # --- inputs -----------------------------------------------------------------------------------------------------
    def _on_odometry(self, u: int, msg: Odometry) -> None:
        position = msg.pose.pose.position
        self.states.positions[u, 0] = position.x
        self.states.positions[u, 1] = position.y
        if self.mode == "robot" and u == self._own:
            self._step += 1
            self._build(msg.header.stamp, self._episode, self._step)
        else:
            self._heard(msg.header.stamp)

    def _on_battery(self, u: int, msg: BatteryState) -> None:
        self.states.health[u] = msg.charge
        self.states.alive[u] = msg.present
        self._heard(msg.header.stamp)

    def _on_joint_states(self, u: int, msg: JointState) -> None:
        for name, value in zip(msg.name, msg.position, strict=False):
            if name == JOINT_SHIELD:
                self.states.shield[u] = value
            elif name == JOINT_WEAPON:
                self.states.cooldown[u] = value
        self._heard(msg.header.stamp)

    def _heard(self, stamp: Time) -> None:
        if self.mode != "world":
            return
        key = _stamp_key(stamp)
        count = self._arrived.get(key, 0) + 1
        if count < self._needed:
            self._arrived[key] = count
            if len(self._arrived) > 16:  # steps that never completed (a lost message): forget the oldest
                del self._arrived[min(self._arrived)]
            return
        self._arrived.pop(key, None)
        self._build(stamp, int(stamp.sec), int(stamp.nanosec))

    def _build(self, stamp: Time, episode_id: int, step: int) -> None:
        if self._deliver is None:
            return
        observation, mask = self.builder.build(self.states)
        self._deliver(ProvidedObservation(episode_id, step, observation, mask, stamp))

    # --- output -----------------------------------------------------------------------------------------------------
    def command(self, action: int) -> RobotCommand:
        names = self.builder.action_names
        name = names[action] if 0 <= action < len(names) else ""
        if name in MOVE_NAMES:
            move = MOVE_NAMES.index(name)
            return RobotCommand(float(MOVE_X[move]) * self._speed, float(MOVE_Y[move]) * self._speed)
        target = self.builder.target_of(action)
        if target is not None:
            x, y = self.states.positions[target]
            return RobotCommand(target=(float(x), float(y)))
        return RobotCommand()
