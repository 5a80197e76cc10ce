"""The skirmish observation and action mask: one owner of the layout, for the simulator and for the robots.

What an agent of a skirmish type sees, and which of its actions are allowed, is written here once:

- the layout sizes (:func:`own_size`, :func:`ally_slot_size`, :func:`enemy_slot_size`, :func:`type_action_names`);
- three rule kernels over one world's unit arrays: :func:`select_views` (the nearest visible allies and enemies of an
  agent, in distance order with ties by unit index, and which target slots it can act on), :func:`fill_observation`
  (the feature vector) and :func:`fill_mask` (the action mask);
- :class:`WorldDescription`, the constants of a scenario that the rules read (per unit: radius, health, shield,
  weapon, sight, reach, speed, kind), as plain JSON data (``python -m sim_node world SCENARIO``).

The kernels are plain Python over numpy arrays, written with scalar float32 arithmetic only: the simulator core
compiles these same functions with numba (``sim_node/core/_kernels.py``) and runs them over B worlds; a robot's
observation provider (``stsr_ros.robot_io``) runs them as they are, for one agent, from what its sensors report. Both
therefore give the same float32 observation bit for bit. A kernel calls no other function of this module (numba
compiles each on its own); ``_kernels.py`` passes the arrays positionally.

Units are indexed allies first (types in order, agents of a type in order), then enemies; index U is "no unit".
"""

# Kernels take their arrays positionally: numba compiles plain positional signatures.
# ruff: noqa: PLR0917

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = [
    "HURT",
    "MISSING_HEALTH_SCALE",
    "MOVE_NAMES",
    "MOVE_X",
    "MOVE_Y",
    "N_BASE_ACTIONS",
    "SLOT_GEOMETRY",
    "UNIT_FEATURES_BASE",
    "TypeDescription",
    "UnitDescription",
    "WorldDescription",
    "ally_slot_size",
    "enemy_slot_size",
    "fill_mask",
    "fill_observation",
    "inverse_or_zero",
    "own_size",
    "pair_distance",
    "select_views",
    "type_action_names",
]

F32 = npt.NDArray[np.float32]

MOVE_NAMES = ("north", "south", "east", "west")
N_BASE_ACTIONS = 6  # no_op, stop, four moves
# (dx, dy) of north, south, east, west: north is +y.
MOVE_X = np.array([0.0, 0.0, 1.0, -1.0], dtype=np.float32)
MOVE_Y = np.array([1.0, -1.0, 0.0, 0.0], dtype=np.float32)
# Per-unit features every observer reads about another unit: health, shield, cooldown fractions + kind one-hot.
UNIT_FEATURES_BASE = 3
# Slot features before the unit features: visible, distance, dx, dy (the last three divided by the sight range).
SLOT_GEOMETRY = 4
# Healers see the missing health of an ally in units of 100 hit points.
MISSING_HEALTH_SCALE = np.float32(100.0)
# An ally missing more health than this can be healed.
HURT = np.float32(1e-3)
_INF = np.float32(np.inf)


# --- the layout -----------------------------------------------------------------------------------------------------
def own_size(has_shield: bool, is_healer: bool) -> int:
    """Own features: health, shield (types with shields), weapon cooldown (fighters), x, y."""
    return 1 + int(has_shield) + int(not is_healer) + 2


def ally_slot_size(n_kinds: int, is_healer: bool) -> int:
    """An ally slot: geometry, unit features; healers also see whether the ally is healable and its missing health."""
    return SLOT_GEOMETRY + UNIT_FEATURES_BASE + n_kinds + (2 if is_healer else 0)


def enemy_slot_size(n_kinds: int, is_healer: bool) -> int:
    """An enemy slot: geometry, unit features; fighters also see whether the enemy is attackable now."""
    return SLOT_GEOMETRY + UNIT_FEATURES_BASE + n_kinds + (0 if is_healer else 1)


def type_action_names(is_healer: bool, n_targets: int) -> tuple[str, ...]:
    """no_op, stop, the four moves, then one action per target slot (heal_k for healers, attack_k for fighters)."""
    word = "heal" if is_healer else "attack"
    return ("no_op", "stop", *MOVE_NAMES, *(f"{word}_{k}" for k in range(n_targets)))


def inverse_or_zero(values: F32) -> F32:
    """1 / value in float32, 0 where the value is 0 (a unit without shield has shield fraction 0)."""
    values = np.asarray(values, dtype=np.float32)
    out: F32 = np.divide(np.float32(1.0), values, out=np.zeros_like(values), where=values > 0)
    return out


# --- the rule kernels (plain Python; numba-compiled by the simulator) -------------------------------------------------
def pair_distance(dx, dy):  # type: ignore[no-untyped-def]
    """Centre distance of two units from their float32 offsets."""
    return np.sqrt(dx * dx + dy * dy)


def select_views(  # type: ignore[no-untyped-def]
    i,
    distance,
    alive,
    health,
    n_allies,
    radius,
    max_health,
    sight,
    is_healer,
    reach,
    n_targets,
    ally_unit,
    ally_dist,
    enemy_unit,
    enemy_dist,
    target_unit,
    targetable,
):
    """Agent i's nearest visible allies and enemies (sorted by distance, ties keep index order) and its target slots.

    ``distance`` is the row of centre distances from unit i to every unit (U,). Outputs, filled in place: ``ally_unit``
    / ``ally_dist`` (k_allies,), ``enemy_unit`` / ``enemy_dist`` (k_enemies,) with U / inf where empty, and
    ``target_unit`` / ``targetable`` (T,): slot k is the k-th nearest enemy (fighters) or ally (healers), and is
    targetable when the agent is alive and the unit is within ``reach`` edge to edge (and hurt, for healers).
    """
    U = alive.shape[0]
    for group in range(2):
        units = ally_unit if group == 0 else enemy_unit
        dists = ally_dist if group == 0 else enemy_dist
        k = units.shape[0]
        units[:] = U
        dists[:] = _INF
        if k == 0:
            continue
        count = 0
        for j in range(0 if group == 0 else n_allies, n_allies if group == 0 else U):
            d = distance[j]
            if j == i or not alive[j] or d > sight:
                continue
            # insertion into the sorted first `count` entries; an equal distance goes behind (index order)
            if count == k and d >= dists[k - 1]:
                continue
            position = count if count < k else k - 1
            while position > 0 and dists[position - 1] > d:
                if position < k:
                    units[position] = units[position - 1]
                    dists[position] = dists[position - 1]
                position -= 1
            units[position] = j
            dists[position] = d
            if count < k:
                count += 1
    for k in range(target_unit.shape[0]):
        unit = U
        dist = _INF
        if k < n_targets:
            if is_healer:
                if k < ally_unit.shape[0]:
                    unit, dist = ally_unit[k], ally_dist[k]
            elif k < enemy_unit.shape[0]:
                unit, dist = enemy_unit[k], enemy_dist[k]
        target_unit[k] = unit
        ok = unit < U and alive[i] and dist - radius[i] - radius[unit] <= reach
        if ok and is_healer:
            ok = max_health[unit] - health[unit] > HURT
        targetable[k] = ok


def fill_observation(  # type: ignore[no-untyped-def]
    row,
    i,
    ally_slot,
    enemy_slot,
    has_shield,
    is_healer,
    n_targets,
    positions,
    health,
    shield,
    cooldown,
    alive,
    ally_unit,
    ally_dist,
    enemy_unit,
    enemy_dist,
    targetable,
    max_health,
    inverse_max_shield,
    weapon_cooldown,
    kind,
    n_kinds,
    inverse_sight,
    centre_x,
    centre_y,
):
    """Agent i's observation into ``row`` (obs_size,): own state, then ally slots, then enemy slots; zeros if dead.

    Own: health, shield (types with shields), cooldown (fighters), x, y relative to the map centre.
    Slot: visible, distance, dx, dy (over own sight), health, shield, cooldown fractions, kind one-hot;
    healer ally slots add healable and missing health (/100); fighter enemy slots add attackable.
    """
    U = alive.shape[0]
    row[:] = 0.0
    if not alive[i]:
        return
    row[0] = health[i] / max_health[i]
    o = 1
    if has_shield:
        row[o] = shield[i] * inverse_max_shield[i]
        o += 1
    if not is_healer:
        row[o] = max(cooldown[i], np.float32(0.0)) / weapon_cooldown[i]
        o += 1
    row[o] = (positions[i, 0] - centre_x) / centre_x
    row[o + 1] = (positions[i, 1] - centre_y) / centre_y
    o += 2
    for group in range(2):
        units = ally_unit if group == 0 else enemy_unit
        dists = ally_dist if group == 0 else enemy_dist
        slot = ally_slot if group == 0 else enemy_slot
        for k in range(units.shape[0]):
            j = units[k]
            if j < U:
                row[o] = 1.0
                row[o + 1] = dists[k] * inverse_sight
                row[o + 2] = (positions[j, 0] - positions[i, 0]) * inverse_sight
                row[o + 3] = (positions[j, 1] - positions[i, 1]) * inverse_sight
                f = o + SLOT_GEOMETRY
                row[f] = health[j] / max_health[j]
                row[f + 1] = shield[j] * inverse_max_shield[j]
                row[f + 2] = max(cooldown[j], np.float32(0.0)) / weapon_cooldown[j]
                row[f + 3 + kind[j]] = 1.0
                if group == 0 and is_healer:
                    row[o + slot - 2] = 1.0 if k < n_targets and targetable[k] else 0.0
                    row[o + slot - 1] = (max_health[j] - health[j]) / MISSING_HEALTH_SCALE
                elif group == 1 and not is_healer:
                    row[o + slot - 1] = 1.0 if k < n_targets and targetable[k] else 0.0
            o += slot


def fill_mask(mask, alive, done, x, y, move_per_step, targetable, width, height):  # type: ignore[no-untyped-def]
    """One agent's action mask into ``mask`` (n_actions,): no-op only when dead or the episode is done; stop; the
    moves that stay on the map; the target slots it can act on (``targetable``, one per action past the moves)."""
    mask[:] = False
    if not alive or done:
        mask[0] = True
        return
    mask[1] = True
    if move_per_step > 0:
        mask[2] = y + move_per_step <= height
        mask[3] = y - move_per_step >= 0
        mask[4] = x + move_per_step <= width
        mask[5] = x - move_per_step >= 0
    for k in range(mask.shape[0] - N_BASE_ACTIONS):
        mask[N_BASE_ACTIONS + k] = targetable[k]


# --- the constants the rules read ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class UnitDescription:
    """One unit of a scenario, as the observation rules see it (float32 values, written as JSON numbers)."""

    name: str
    """Allies: the agent name (``stalker_0``); enemies: ``opponent_<j>``."""
    team: int
    """0 ally, 1 opponent."""
    archetype: str
    kind: int
    """Index of the archetype in the scenario's unit kinds (the kind one-hot)."""
    radius: float
    max_health: float
    max_shield: float
    weapon_cooldown: float
    """Seconds between two attacks (the cooldown fraction's denominator)."""
    sight_range: float
    reach: float
    """Heal range for healers, attack range for fighters (edge to edge)."""
    move_per_step: float
    """Distance one move action covers in one step (speed x step seconds)."""
    is_healer: bool


@dataclass(frozen=True)
class TypeDescription:
    """One agent type's observation layout."""

    name: str
    start: int
    """First unit index of the type (allies are indexed types in order)."""
    stop: int
    k_allies: int
    k_enemies: int
    n_targets: int
    has_shield: bool
    is_healer: bool

    def own_size(self) -> int:
        return own_size(self.has_shield, self.is_healer)

    def ally_slot_size(self, n_kinds: int) -> int:
        return ally_slot_size(n_kinds, self.is_healer)

    def enemy_slot_size(self, n_kinds: int) -> int:
        return enemy_slot_size(n_kinds, self.is_healer)

    def obs_size(self, n_kinds: int) -> int:
        return (
            self.own_size()
            + self.k_allies * self.ally_slot_size(n_kinds)
            + self.k_enemies * self.enemy_slot_size(n_kinds)
        )

    def action_names(self) -> tuple[str, ...]:
        return type_action_names(self.is_healer, self.n_targets)


@dataclass(frozen=True)
class WorldDescription:
    """What the observation rules read about a scenario: the map, the step, every unit and every type's layout."""

    scenario: str
    width: float
    height: float
    step_seconds: float
    n_kinds: int
    units: tuple[UnitDescription, ...]
    types: tuple[TypeDescription, ...]

    @property
    def n_allies(self) -> int:
        return sum(1 for unit in self.units if unit.team == 0)

    def unit_index(self, name: str) -> int:
        for index, unit in enumerate(self.units):
            if unit.name == name:
                return index
        raise KeyError(
            f"unit {name!r} is not in scenario {self.scenario!r}; units are {[u.name for u in self.units]!r}"
        )

    def type_of(self, agent: str) -> TypeDescription:
        index = self.unit_index(agent)
        for layout in self.types:
            if layout.start <= index < layout.stop:
                return layout
        raise KeyError(f"unit {agent!r} is an opponent in scenario {self.scenario!r}, not an agent of a type")

    def column(self, field_name: str) -> npt.NDArray[Any]:
        """One per-unit constant as the array the rules read (float32, int64 for ``kind``, bool for ``is_healer``)."""
        values = [getattr(unit, field_name) for unit in self.units]
        if field_name == "kind":
            return np.asarray(values, dtype=np.int64)
        if field_name == "is_healer":
            return np.asarray(values, dtype=np.bool_)
        return np.asarray(values, dtype=np.float32)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> WorldDescription:
        return cls(
            scenario=str(data["scenario"]),
            width=float(data["width"]),
            height=float(data["height"]),
            step_seconds=float(data["step_seconds"]),
            n_kinds=int(data["n_kinds"]),
            units=tuple(UnitDescription(**unit) for unit in data["units"]),
            types=tuple(TypeDescription(**layout) for layout in data["types"]),
        )

    def write(self, path: Path) -> None:
        path.write_text(json.dumps(self.to_dict(), indent=1) + "\n", "utf8")

    @classmethod
    def read(cls, path: Path) -> WorldDescription:
        """A world file (JSON data only: nothing in it is executed)."""
        try:
            data = json.loads(Path(path).read_text("utf8"))
            return cls.from_dict(data)
        except (OSError, ValueError, KeyError, TypeError) as error:
            raise ValueError(
                f"world file {str(path)!r} cannot be read as a world description ({type(error).__name__}: {error}); "
                "write it with `python -m sim_node world SCENARIO --out FILE`"
            ) from error
