"""Scenarios as data: `load_scenario("3s5z")` or `load_scenario("path/to/file.json")`.

Built-in scenarios are the JSON files in this folder (not `archetypes.json`, which is the catalogue they draw from).
"""

from __future__ import annotations

import json
from pathlib import Path

from sim_node.errors import ScenarioError, UnknownScenarioError
from sim_node.scenarios._schema import (
    ATTRIBUTES,
    MAX_CORE_BYTES,
    MAX_EPISODE_LIMIT,
    MAX_MAP_SIDE,
    MAX_NESTING_DEPTH,
    MAX_OBSERVED_UNITS,
    MAX_UNITS_PER_TEAM,
    ROLES,
    Archetype,
    Scenario,
    SpawnArea,
    TeamEntry,
    check_core_memory,
    check_nesting,
    parse_scenario,
)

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
    "available_scenarios",
    "check_core_memory",
    "check_nesting",
    "load_scenario",
    "parse_scenario",
]

_FOLDER = Path(__file__).parent
_NOT_SCENARIOS = {"archetypes"}


def available_scenarios() -> tuple[str, ...]:
    """Names of the built-in scenarios, sorted."""
    return tuple(sorted(p.stem for p in _FOLDER.glob("*.json") if p.stem not in _NOT_SCENARIOS))


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a built-in scenario by name, or any scenario file by path; validates it."""
    text = str(name_or_path)
    if text in available_scenarios():
        path = _FOLDER / f"{text}.json"
    elif text.endswith(".json") or Path(text).is_file():
        path = Path(text)
        if not path.is_file():
            raise UnknownScenarioError(
                f"scenario file {text!r} does not exist; give a path to a JSON file or one of "
                f"the built-in scenarios {available_scenarios()}"
            )
    else:
        raise UnknownScenarioError(
            f"unknown scenario {text!r}; available scenarios are {available_scenarios()} "
            "(or give a path to a .json file)"
        )
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise ScenarioError(f"scenario file {path}: is not valid JSON ({error}); fix the syntax") from error
    except RecursionError:
        # The json decoder recurses once per nesting level; a scenario needs 4 (see MAX_NESTING_DEPTH).
        raise ScenarioError(
            f"scenario file {path}: JSON is nested deeper than the decoder can follow; the scenario format needs at "
            f"most 4 levels ({MAX_NESTING_DEPTH} allowed): fix or replace the file"
        ) from None
    return parse_scenario(data, str(path))
