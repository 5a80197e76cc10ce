"""The skirmish observation of one robot, built from what the team's sensors report (numpy only, no ROS).

The rules are the simulator's own (``stsr_ros.contract.observation``, run here uncompiled): given every unit's
position, health, shield and weapon cooldown, :class:`SkirmishObservation` gives an agent exactly the observation
and action mask the simulator would, and the target each target action means. The ROS side that fills
:class:`UnitStates` from odometry, battery and joint-state messages is ``stsr_ros.robot_io.provider``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from stsr_ros.contract import observation as rules
from stsr_ros.contract.observation import WorldDescription

__all__ = ["SkirmishObservation", "UnitStates"]

F32 = npt.NDArray[np.float32]
B8 = npt.NDArray[np.bool_]
I64 = npt.NDArray[np.int64]


@dataclass
class UnitStates:
    """Every unit's state in one world (units as in the WorldDescription: allies first, then opponents).

    A unit nothing is known about is not alive: it is seen by nobody and cannot be a target.
    """

    positions: F32
    """(U, 2) x east, y north, in the map frame."""
    alive: B8
    health: F32
    """Hit points (sensor_msgs/BatteryState.charge)."""
    shield: F32
    cooldown: F32
    """Seconds until the weapon is ready."""

    @classmethod
    def unknown(cls, n_units: int) -> UnitStates:
        return cls(
            positions=np.zeros((n_units, 2), dtype=np.float32),
            alive=np.zeros(n_units, dtype=np.bool_),
            health=np.zeros(n_units, dtype=np.float32),
            shield=np.zeros(n_units, dtype=np.float32),
            cooldown=np.zeros(n_units, dtype=np.float32),
        )


class SkirmishObservation:
    """One agent's observation and action mask, by the simulator's rules, from the units' states."""

    def __init__(self, world: WorldDescription, agent: str) -> None:
        self.world = world
        self.agent = agent
        self.index = world.unit_index(agent)
        self.layout = world.type_of(agent)
        self.n_units = len(world.units)
        self.obs_size = self.layout.obs_size(world.n_kinds)
        self.action_names = self.layout.action_names()
        i = self.index
        self._radius = world.column("radius")
        self._max_health = world.column("max_health")
        self._inverse_max_shield = rules.inverse_or_zero(world.column("max_shield"))
        self._weapon_cooldown = world.column("weapon_cooldown")
        self._kind = world.column("kind")
        sight = world.column("sight_range")
        self._sight = sight[i]
        self._inverse_sight = rules.inverse_or_zero(sight)[i]
        self._reach = world.column("reach")[i]
        self._move_per_step = world.column("move_per_step")[i]
        self._centre_x, self._centre_y = np.float32(world.width / 2), np.float32(world.height / 2)
        self._width, self._height = np.float32(world.width), np.float32(world.height)
        layout, U = self.layout, self.n_units
        self.ally_unit = np.full(layout.k_allies, U, dtype=np.int64)
        self.ally_dist = np.zeros(layout.k_allies, dtype=np.float32)
        self.enemy_unit = np.full(layout.k_enemies, U, dtype=np.int64)
        self.enemy_dist = np.zeros(layout.k_enemies, dtype=np.float32)
        self.target_unit = np.full(layout.n_targets, U, dtype=np.int64)
        self.targetable = np.zeros(layout.n_targets, dtype=np.bool_)
        self._n_allies = world.n_allies
        self._ally_slot = layout.ally_slot_size(world.n_kinds)
        self._enemy_slot = layout.enemy_slot_size(world.n_kinds)
        # Filled in place by every build (the kernels clear them first).
        self._observation = np.zeros(self.obs_size, dtype=np.float32)
        self._mask = np.zeros(len(self.action_names), dtype=np.bool_)

    @property
    def speed(self) -> float:
        """The type's speed in map units per second (a move action covers ``move_per_step`` in one step)."""
        return float(self._move_per_step) / self.world.step_seconds

    def build(self, states: UnitStates) -> tuple[F32, B8]:
        """The observation (obs_size,) float32 and the action mask (n_actions,) bool of this agent now.

        The two arrays are this builder's own buffers, overwritten by the next build: copy them to keep them.
        """
        i, layout = self.index, self.layout
        offsets = states.positions - states.positions[i]
        distance = rules.pair_distance(offsets[:, 0], offsets[:, 1])
        rules.select_views(
            i,
            distance,
            states.alive,
            states.health,
            self._n_allies,
            self._radius,
            self._max_health,
            self._sight,
            layout.is_healer,
            self._reach,
            layout.n_targets,
            self.ally_unit,
            self.ally_dist,
            self.enemy_unit,
            self.enemy_dist,
            self.target_unit,
            self.targetable,
        )
        observation = self._observation
        rules.fill_observation(
            observation,
            i,
            self._ally_slot,
            self._enemy_slot,
            layout.has_shield,
            layout.is_healer,
            layout.n_targets,
            states.positions,
            states.health,
            states.shield,
            states.cooldown,
            states.alive,
            self.ally_unit,
            self.ally_dist,
            self.enemy_unit,
            self.enemy_dist,
            self.targetable,
            self._max_health,
            self._inverse_max_shield,
            self._weapon_cooldown,
            self._kind,
            self.world.n_kinds,
            self._inverse_sight,
            self._centre_x,
            self._centre_y,
        )
        mask = self._mask
        x, y = states.positions[i]
        rules.fill_mask(
            mask, states.alive[i], False, x, y, self._move_per_step, self.targetable, self._width, self._height
        )
        return observation, mask

    def target_of(self, action: int) -> int | None:
        """The unit index a target action (attack_k / heal_k) of the last :meth:`build` aims at; None otherwise."""
        slot = action - rules.N_BASE_ACTIONS
        if 0 <= slot < self.layout.n_targets and self.target_unit[slot] < self.n_units:
            return int(self.target_unit[slot])
        return None
