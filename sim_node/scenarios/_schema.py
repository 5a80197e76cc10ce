"""Scenario files: parsing and validation. A scenario is data; every rule it breaks is reported with file and field."""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sim_node.errors import ScenarioError

__all__ = [
    "ATTRIBUTES",
    "MAX_CORE_BYTES",
    "MAX_EPISODE_LIMIT",
    "MAX_MAP_SIDE",
    "MAX_NESTING_DEPTH",
    "MAX_OBSERVED_UNITS",
    "MAX_UNITS_PER_TEAM",
    "ROLES",
    "Archetype",
    "Scenario",
    "SpawnArea",
    "TeamEntry",
    "check_core_memory",
    "check_nesting",
    "parse_scenario",
]

ROLES = ("fighter", "healer")
ATTRIBUTES = ("light", "armored", "bio", "mech", "massive", "structure")
_TYPE_NAME = re.compile(r"^[a-z][a-z0-9]*(?:_[a-z][a-z0-9]*)*$")
_CATALOGUE_PATH = Path(__file__).with_name("archetypes.json")

_NUMBER_FIELDS = (
    "health",
    "shield",
    "shield_regen",
    "armor",
    "damage",
    "attack_range",
    "cooldown",
    "splash_radius",
    "heal_rate",
    "heal_range",
    "speed",
    "sight_range",
    "radius",
)
_INT_FIELDS = ("obs_allies", "obs_enemies")

# Bounds on what a scenario may ask for. A file is data from anywhere (a shared run directory, a download): without
# them `"count": 1000000000` passed validation and the trainer and the sim node were stopped by the kernel's OOM killer
# at ~22 GB. Each bound is far above the built-in scenarios (at most 30 units a team, a 48 x 8 map, 400 steps).
MAX_UNITS_PER_TEAM = 256
"""Units in one team (the sum of its entries' counts)."""
MAX_OBSERVED_UNITS = 64
"""``obs_allies`` and ``obs_enemies`` of an archetype: the observation and action sizes grow with them."""
MAX_MAP_SIDE = 4096.0
"""``map.width`` and ``map.height``, in SC2 distance units."""
MAX_EPISODE_LIMIT = 100_000
"""Steps of one episode (the trainer's buffers hold whole episodes)."""
MAX_NESTING_DEPTH = 16
"""JSON nesting of a scenario file; the deepest real field is 4 (``archetypes.<name>.bonus_damage.<attribute>``)."""
MAX_CORE_BYTES = 8 << 30
"""What :func:`check_core_memory` lets a batched simulator core allocate (8 GiB, a third of a 24 GiB machine)."""
_ARCHETYPE_FIELDS = (*_NUMBER_FIELDS, *_INT_FIELDS, "role", "attributes", "bonus_damage", "suicide")


@dataclass(frozen=True)
class Archetype:
    """A robot archetype: its combat stats (SC2 units, 'faster' seconds) and how much it observes."""

    name: str
    role: str
    health: float
    shield: float
    shield_regen: float
    armor: float
    attributes: tuple[str, ...]
    damage: float
    bonus_damage: tuple[tuple[str, float], ...]
    attack_range: float
    cooldown: float
    splash_radius: float
    suicide: bool
    heal_rate: float
    heal_range: float
    speed: float
    sight_range: float
    radius: float
    obs_allies: int
    obs_enemies: int

    @property
    def is_healer(self) -> bool:
        return self.role == "healer"

    @property
    def n_targets(self) -> int:
        """Target slots in the action set: ally slots for healers, enemy slots for fighters."""
        return self.obs_allies if self.is_healer else self.obs_enemies

    def damage_against(self, target: Archetype) -> float:
        """Damage of one attack on `target`: base + attribute bonus - armor, at least 0.5 as in SC2."""
        bonus = sum(v for attribute, v in self.bonus_damage if attribute in target.attributes)
        return max(0.5, self.damage + bonus - target.armor)


@dataclass(frozen=True)
class TeamEntry:
    archetype: str
    count: int


@dataclass(frozen=True)
class SpawnArea:
    """Units spawn uniformly in the box centre +- spread (clipped to the map)."""

    centre: tuple[float, float]
    spread: tuple[float, float]


@dataclass(frozen=True)
class Scenario:
    """A skirmish: the archetype table, both teams, the map, the episode limit and the spawn layout."""

    name: str
    description: str
    source: str
    width: float
    height: float
    episode_limit: int
    step_seconds: float
    shield_regen_delay: float
    archetypes: dict[str, Archetype]
    allies: tuple[TeamEntry, ...]
    enemies: tuple[TeamEntry, ...]
    ally_spawn: SpawnArea
    enemy_spawn: SpawnArea
    kill_bonus: float
    win_bonus: float
    reward_scale: float

    @property
    def n_allies(self) -> int:
        return sum(e.count for e in self.allies)

    @property
    def n_enemies(self) -> int:
        return sum(e.count for e in self.enemies)

    def core_bytes(self, num_worlds: int) -> int:
        """Estimated bytes a simulator core of ``num_worlds`` worlds allocates for this scenario.

        The pairwise tables dominate: four float32 [worlds, units, units] arrays (offsets, distances, edges), plus
        about 64 bytes per unit and world for the per-unit state and the observed-unit slots, and one units x units
        damage table.
        """
        units = self.n_allies + self.n_enemies
        return num_worlds * (16 * units * units + 64 * units) + 4 * units * units

    @property
    def unit_kinds(self) -> tuple[str, ...]:
        """Archetypes that appear in either team, in archetype-table order (the one-hot order of unit kind)."""
        used = {e.archetype for e in (*self.allies, *self.enemies)}
        return tuple(name for name in self.archetypes if name in used)


class _Reader:
    """Reads fields of one file and raises ScenarioError naming file, field and rule."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, field: str, rule: str, value: object) -> ScenarioError:
        return ScenarioError(f"scenario file {self.source}: field {field!r} {rule}; got {value!r}")

    def mapping(self, data: object, field: str) -> dict[str, Any]:
        if not isinstance(data, dict):
            raise self.fail(field, "must be a JSON object", data)
        return data

    def only_keys(self, data: dict[str, Any], field: str, allowed: tuple[str, ...]) -> None:
        unknown = sorted(set(data) - set(allowed) - {"_comment"})
        if unknown:
            name = f"{field}.{unknown[0]}" if field else unknown[0]
            raise self.fail(name, f"is not a known field (known: {allowed})", data[unknown[0]])

    def get(self, data: dict[str, Any], key: str, field: str) -> Any:
        if key not in data:
            raise self.fail(f"{field}.{key}" if field else key, "is required", None)
        return data[key]

    def number(self, value: object, field: str, minimum: float = 0.0, strict: bool = False) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise self.fail(field, "must be a finite number", value)
        if value < minimum or (strict and value == minimum):
            raise self.fail(field, f"must be {'>' if strict else '>='} {minimum}", value)
        return float(value)

    def integer(self, value: object, field: str, minimum: int, maximum: int | None = None) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(field, "must be an integer", value)
        if value < minimum:
            raise self.fail(field, f"must be >= {minimum}", value)
        if maximum is not None and value > maximum:
            raise self.fail(field, f"must be <= {maximum} (the documented bound)", value)
        return value

    def pair(self, value: object, field: str) -> tuple[float, float]:
        if not isinstance(value, list) or len(value) != 2:
            raise self.fail(field, "must be a list of two numbers [x, y]", value)
        return self.number(value[0], f"{field}[0]"), self.number(value[1], f"{field}[1]")


def _catalogue() -> dict[str, Any]:
    data: dict[str, Any] = json.loads(_CATALOGUE_PATH.read_text())
    return data


def _archetype(reader: _Reader, name: str, raw: object) -> Archetype:
    field = f"archetypes.{name}"
    if not _TYPE_NAME.match(name):
        raise reader.fail(field, "must be a name of lowercase words joined by '_' (it becomes a type name)", name)
    data = dict(reader.mapping(raw, field))
    base: dict[str, Any] = {}
    if "from" in data:
        catalogue = _catalogue()
        parent = data.pop("from")
        if not isinstance(parent, str) or parent.startswith("_") or parent not in catalogue:
            known = sorted(k for k in catalogue if not k.startswith("_"))
            raise reader.fail(f"{field}.from", f"must name a catalogue archetype {known}", parent)
        base = dict(catalogue[parent])
    reader.only_keys(data, field, _ARCHETYPE_FIELDS)
    merged = {**base, **data}
    values: dict[str, Any] = {}
    for key in _NUMBER_FIELDS:
        values[key] = reader.number(reader.get(merged, key, field), f"{field}.{key}")
    for key in _INT_FIELDS:
        values[key] = reader.integer(reader.get(merged, key, field), f"{field}.{key}", 0, MAX_OBSERVED_UNITS)
    role = reader.get(merged, "role", field)
    if role not in ROLES:
        raise reader.fail(f"{field}.role", f"must be one of {ROLES}", role)
    attributes = reader.get(merged, "attributes", field)
    if not isinstance(attributes, list) or any(a not in ATTRIBUTES for a in attributes):
        raise reader.fail(f"{field}.attributes", f"must be a list drawn from {ATTRIBUTES}", attributes)
    bonus = reader.mapping(reader.get(merged, "bonus_damage", field), f"{field}.bonus_damage")
    for attribute, amount in bonus.items():
        if attribute not in ATTRIBUTES:
            raise reader.fail(f"{field}.bonus_damage", f"keys must be attributes {ATTRIBUTES}", attribute)
        reader.number(amount, f"{field}.bonus_damage.{attribute}")
    suicide = reader.get(merged, "suicide", field)
    if not isinstance(suicide, bool):
        raise reader.fail(f"{field}.suicide", "must be true or false", suicide)
    for key in ("health", "radius", "sight_range", "cooldown"):
        if values[key] <= 0:
            raise reader.fail(f"{field}.{key}", "must be > 0", values[key])
    if role == "fighter":
        if values["damage"] <= 0:
            raise reader.fail(f"{field}.damage", "must be > 0 for a fighter", values["damage"])
        if values["obs_enemies"] < 1:
            raise reader.fail(
                f"{field}.obs_enemies", "must be >= 1 for a fighter (its attack target slots)", values["obs_enemies"]
            )
    else:
        if values["heal_rate"] <= 0 or values["heal_range"] <= 0:
            raise reader.fail(
                f"{field}.heal_rate",
                "and heal_range must be > 0 for a healer",
                (values["heal_rate"], values["heal_range"]),
            )
        if values["obs_allies"] < 1:
            raise reader.fail(
                f"{field}.obs_allies", "must be >= 1 for a healer (its heal target slots)", values["obs_allies"]
            )
    return Archetype(
        name=name,
        role=role,
        attributes=tuple(attributes),
        bonus_damage=tuple(sorted((k, float(v)) for k, v in bonus.items())),
        suicide=suicide,
        **values,
    )


def _team(reader: _Reader, raw: object, field: str, archetypes: dict[str, Archetype]) -> tuple[TeamEntry, ...]:
    if not isinstance(raw, list) or not raw:
        raise reader.fail(field, 'must be a non-empty list of {"archetype": name, "count": n}', raw)
    entries: list[TeamEntry] = []
    for i, item in enumerate(raw):
        item_field = f"{field}[{i}]"
        data = reader.mapping(item, item_field)
        reader.only_keys(data, item_field, ("archetype", "count"))
        name = reader.get(data, "archetype", item_field)
        if name not in archetypes:
            raise reader.fail(
                f"{item_field}.archetype", f"must name an archetype of this file {sorted(archetypes)}", name
            )
        if any(e.archetype == name for e in entries):
            raise reader.fail(
                f"{item_field}.archetype", "must appear once per team (give one entry with a count)", name
            )
        count = reader.integer(reader.get(data, "count", item_field), f"{item_field}.count", 1, MAX_UNITS_PER_TEAM)
        entries.append(TeamEntry(name, count))
    total = sum(e.count for e in entries)
    if total > MAX_UNITS_PER_TEAM:
        raise reader.fail(
            field,
            f"holds {total} units in all; a team may have at most {MAX_UNITS_PER_TEAM}",
            [(e.archetype, e.count) for e in entries],
        )
    return tuple(entries)


def _spawn(reader: _Reader, raw: object, field: str, width: float, height: float) -> SpawnArea:
    data = reader.mapping(raw, field)
    reader.only_keys(data, field, ("centre", "spread"))
    centre = reader.pair(reader.get(data, "centre", field), f"{field}.centre")
    if not (0 <= centre[0] <= width and 0 <= centre[1] <= height):
        raise reader.fail(f"{field}.centre", f"must lie on the map [0, {width}] x [0, {height}]", list(centre))
    return SpawnArea(centre, reader.pair(reader.get(data, "spread", field), f"{field}.spread"))


def check_nesting(data: object, source: str, limit: int = MAX_NESTING_DEPTH) -> None:
    """Refuse JSON nested deeper than ``limit`` levels; iterative, so a deep value cannot reach the recursion limit."""
    pending: list[tuple[object, int]] = [(data, 1)]
    while pending:
        value, depth = pending.pop()
        children = value.values() if isinstance(value, dict) else value if isinstance(value, list) else ()
        for child in children:
            if isinstance(child, dict | list):
                if depth + 1 > limit:
                    raise ScenarioError(
                        f"scenario file {source}: JSON is nested deeper than {limit} levels (the scenario format needs "
                        "at most 4); the file is not a scenario: fix or replace it"
                    )
                pending.append((child, depth + 1))


def check_core_memory(scenario: Scenario, num_worlds: int, budget_bytes: int = MAX_CORE_BYTES) -> None:
    """Refuse a batch of ``num_worlds`` worlds whose estimated memory (:meth:`Scenario.core_bytes`) is over budget."""
    needed = scenario.core_bytes(num_worlds)
    if needed > budget_bytes:
        units = scenario.n_allies + scenario.n_enemies
        raise ScenarioError(
            f"scenario file {scenario.source}: {num_worlds!r} worlds of {units} units need about "
            f"{needed / 2**30:.1f} GiB, over the {budget_bytes / 2**30:.1f} GiB bound; run fewer worlds in parallel "
            "or a smaller scenario"
        )


def parse_scenario(data: object, source: str) -> Scenario:
    """Validate the decoded JSON of a scenario file; `source` names the file in error messages."""
    check_nesting(data, source)
    reader = _Reader(source)
    top = reader.mapping(data, "<top level>")
    reader.only_keys(
        top,
        "",
        (
            "name",
            "description",
            "map",
            "episode_limit",
            "step_seconds",
            "shield_regen_delay",
            "archetypes",
            "allies",
            "enemies",
            "spawn",
            "reward",
        ),
    )
    name = reader.get(top, "name", "")
    if not isinstance(name, str) or not name:
        raise reader.fail("name", "must be a non-empty string", name)
    description = top.get("description", "")
    if not isinstance(description, str):
        raise reader.fail("description", "must be a string", description)
    map_data = reader.mapping(reader.get(top, "map", ""), "map")
    reader.only_keys(map_data, "map", ("width", "height"))
    width = reader.number(reader.get(map_data, "width", "map"), "map.width", 1.0)
    height = reader.number(reader.get(map_data, "height", "map"), "map.height", 1.0)
    for key, side in (("width", width), ("height", height)):
        if side > MAX_MAP_SIDE:
            raise reader.fail(f"map.{key}", f"must be <= {MAX_MAP_SIDE:g} (the documented bound)", side)
    archetypes_raw = reader.mapping(reader.get(top, "archetypes", ""), "archetypes")
    if not archetypes_raw:
        raise reader.fail("archetypes", "must define at least one archetype", archetypes_raw)
    archetypes = {k: _archetype(reader, k, v) for k, v in archetypes_raw.items() if k != "_comment"}
    allies = _team(reader, reader.get(top, "allies", ""), "allies", archetypes)
    enemies = _team(reader, reader.get(top, "enemies", ""), "enemies", archetypes)
    spawn = reader.mapping(reader.get(top, "spawn", ""), "spawn")
    reader.only_keys(spawn, "spawn", ("allies", "enemies"))
    reward = reader.mapping(top.get("reward", {}), "reward")
    reader.only_keys(reward, "reward", ("kill_bonus", "win_bonus", "scale"))
    return Scenario(
        name=name,
        description=description,
        source=source,
        width=width,
        height=height,
        episode_limit=reader.integer(reader.get(top, "episode_limit", ""), "episode_limit", 1, MAX_EPISODE_LIMIT),
        step_seconds=reader.number(top.get("step_seconds", 8 / 22.4), "step_seconds", 0.0, strict=True),
        shield_regen_delay=reader.number(top.get("shield_regen_delay", 7.1), "shield_regen_delay"),
        archetypes=archetypes,
        allies=allies,
        enemies=enemies,
        ally_spawn=_spawn(reader, reader.get(spawn, "allies", "spawn"), "spawn.allies", width, height),
        enemy_spawn=_spawn(reader, reader.get(spawn, "enemies", "spawn"), "spawn.enemies", width, height),
        kill_bonus=reader.number(reward.get("kill_bonus", 10.0), "reward.kill_bonus"),
        win_bonus=reader.number(reward.get("win_bonus", 200.0), "reward.win_bonus"),
        reward_scale=reader.number(reward.get("scale", 20.0), "reward.scale", 0.0, strict=True),
    )
