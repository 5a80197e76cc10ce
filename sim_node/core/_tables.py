"""A scenario compiled to per-unit constant arrays and per-type observation/action layouts.

Units are indexed allies first (types in order, agents of a type in order), then enemies. Every array here is
constant for the scenario and shared by all worlds of a batch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from sim_node.scenarios import Archetype, Scenario
from stsr_ros.contract import AgentTypeSpec, TeamSpec
from stsr_ros.contract.observation import (
    MOVE_NAMES,
    N_BASE_ACTIONS,
    UNIT_FEATURES_BASE,
    TypeDescription,
    UnitDescription,
    WorldDescription,
    ally_slot_size,
    enemy_slot_size,
    own_size,
    type_action_names,
)

__all__ = ["MOVE_NAMES", "N_BASE_ACTIONS", "TypeLayout", "UnitTable", "compile_scenario", "describe_world"]

F32 = npt.NDArray[np.float32]
I64 = npt.NDArray[np.int64]
B8 = npt.NDArray[np.bool_]

# The observation layout (sizes, features, action names) is owned by stsr_ros/contract/observation.py.


@dataclass(frozen=True)
class TypeLayout:
    """Where one agent type lives in the unit arrays and how its observation vector is laid out."""

    name: str
    archetype: Archetype
    start: int  # first unit index of this type
    stop: int
    k_allies: int
    k_enemies: int
    own_size: int
    ally_slot_size: int
    enemy_slot_size: int
    action_names: tuple[str, ...]

    @property
    def n_agents(self) -> int:
        return self.stop - self.start

    @property
    def n_targets(self) -> int:
        return self.archetype.n_targets

    @property
    def n_actions(self) -> int:
        return len(self.action_names)

    @property
    def obs_size(self) -> int:
        return self.own_size + self.k_allies * self.ally_slot_size + self.k_enemies * self.enemy_slot_size

    @property
    def has_shield(self) -> bool:
        return self.archetype.shield > 0

    def agent_names(self) -> tuple[str, ...]:
        return tuple(f"{self.name}_{i}" for i in range(self.n_agents))


@dataclass(frozen=True)
class UnitTable:
    """Constant per-unit arrays of a scenario (length U = allies + enemies) and the pairwise damage table."""

    n_allies: int
    n_enemies: int
    team: I64  # 0 ally, 1 enemy
    kind: I64  # index into scenario.unit_kinds
    archetype_names: tuple[str, ...]
    max_health: F32
    max_shield: F32
    shield_regen_per_step: F32
    weapon_cooldown: F32
    attack_range: F32
    splash_radius: F32
    suicide: B8
    is_healer: B8
    heal_per_step: F32
    heal_range: F32
    move_per_step: F32
    sight_range: F32
    radius: F32
    damage: F32  # (U, U): damage of one attack of unit i on unit j (0 on own team)
    kind_one_hot: F32  # (U, n_kinds)

    @property
    def n_units(self) -> int:
        return self.n_allies + self.n_enemies


def _unit_archetypes(scenario: Scenario) -> list[Archetype]:
    units: list[Archetype] = []
    for entry in (*scenario.allies, *scenario.enemies):
        units.extend([scenario.archetypes[entry.archetype]] * entry.count)
    return units


def compile_scenario(scenario: Scenario) -> tuple[UnitTable, tuple[TypeLayout, ...], TeamSpec]:
    """Turn a validated scenario into the unit table, the per-type layouts and the TeamSpec."""
    units = _unit_archetypes(scenario)
    n_allies = scenario.n_allies
    kinds = scenario.unit_kinds
    n_kinds = len(kinds)
    dt = scenario.step_seconds
    team = np.array([0] * n_allies + [1] * scenario.n_enemies, dtype=np.int64)
    kind = np.array([kinds.index(u.name) for u in units], dtype=np.int64)

    def column(values: list[float]) -> F32:
        return np.asarray(values, dtype=np.float32)

    damage = np.zeros((len(units), len(units)), dtype=np.float32)
    for i, attacker in enumerate(units):
        if attacker.is_healer:
            continue
        for j, target in enumerate(units):
            if team[i] != team[j]:
                damage[i, j] = attacker.damage_against(target)
    table = UnitTable(
        n_allies=n_allies,
        n_enemies=scenario.n_enemies,
        team=team,
        kind=kind,
        archetype_names=tuple(u.name for u in units),
        max_health=column([u.health for u in units]),
        max_shield=column([u.shield for u in units]),
        shield_regen_per_step=column([u.shield_regen * dt for u in units]),
        weapon_cooldown=column([u.cooldown for u in units]),
        attack_range=column([0.0 if u.is_healer else u.attack_range for u in units]),
        splash_radius=column([u.splash_radius for u in units]),
        suicide=np.array([u.suicide for u in units], dtype=np.bool_),
        is_healer=np.array([u.is_healer for u in units], dtype=np.bool_),
        heal_per_step=column([u.heal_rate * dt for u in units]),
        heal_range=column([u.heal_range for u in units]),
        move_per_step=column([u.speed * dt for u in units]),
        sight_range=column([u.sight_range for u in units]),
        radius=column([u.radius for u in units]),
        damage=damage,
        kind_one_hot=np.eye(n_kinds, dtype=np.float32)[kind],
    )

    layouts: list[TypeLayout] = []
    start = 0
    for entry in scenario.allies:
        archetype = scenario.archetypes[entry.archetype]
        has_shield, is_healer = archetype.shield > 0, archetype.is_healer
        layouts.append(
            TypeLayout(
                name=archetype.name,
                archetype=archetype,
                start=start,
                stop=start + entry.count,
                k_allies=archetype.obs_allies,
                k_enemies=archetype.obs_enemies,
                own_size=own_size(has_shield, is_healer),
                ally_slot_size=ally_slot_size(n_kinds, is_healer),
                enemy_slot_size=enemy_slot_size(n_kinds, is_healer),
                action_names=type_action_names(is_healer, archetype.n_targets),
            )
        )
        start += entry.count

    state_size = table.n_units * (UNIT_FEATURES_BASE + 2 + n_kinds)
    spec = TeamSpec(
        types=tuple(
            AgentTypeSpec(
                name=layout.name,
                agent_names=layout.agent_names(),
                obs_size=layout.obs_size,
                n_actions=layout.n_actions,
                action_names=layout.action_names,
            )
            for layout in layouts
        ),
        state_size=state_size,
        episode_limit=scenario.episode_limit,
    )
    return table, tuple(layouts), spec


def opponent_name(index: int) -> str:
    """The name of the opponent unit ``index`` (0-based among the opponents): its topics are ``/opponent_<j>/...``."""
    return f"opponent_{index}"


def describe_world(scenario: Scenario) -> WorldDescription:
    """The constants the observation rules read, taken from the compiled tables (so exactly the core's float32)."""
    units, layouts, spec = compile_scenario(scenario)
    names = (*spec.agent_names, *(opponent_name(j) for j in range(units.n_enemies)))
    reach = np.where(units.is_healer, units.heal_range, units.attack_range)
    return WorldDescription(
        scenario=scenario.name,
        width=float(np.float32(scenario.width)),
        height=float(np.float32(scenario.height)),
        step_seconds=float(scenario.step_seconds),
        n_kinds=len(scenario.unit_kinds),
        units=tuple(
            UnitDescription(
                name=names[u],
                team=int(units.team[u]),
                archetype=units.archetype_names[u],
                kind=int(units.kind[u]),
                radius=float(units.radius[u]),
                max_health=float(units.max_health[u]),
                max_shield=float(units.max_shield[u]),
                weapon_cooldown=float(units.weapon_cooldown[u]),
                sight_range=float(units.sight_range[u]),
                reach=float(reach[u]),
                move_per_step=float(units.move_per_step[u]),
                is_healer=bool(units.is_healer[u]),
            )
            for u in range(units.n_units)
        ),
        types=tuple(
            TypeDescription(
                name=layout.name,
                start=layout.start,
                stop=layout.stop,
                k_allies=layout.k_allies,
                k_enemies=layout.k_enemies,
                n_targets=layout.n_targets,
                has_shield=layout.has_shield,
                is_healer=layout.archetype.is_healer,
            )
            for layout in layouts
        ),
    )
