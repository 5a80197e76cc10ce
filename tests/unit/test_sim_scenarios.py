"""Scenario files: every built-in one loads; malformed files and unknown names fail with clear messages."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from sim_node.core import SkirmishCore
from sim_node.errors import ScenarioError, UnknownScenarioError
from sim_node.scenarios import available_scenarios, check_core_memory, load_scenario

REQUIRED = (
    "2s3z",
    "3s5z",
    "1c3s5z",
    "MMM2",
    "3s5z_vs_3s6z",
    "bane_vs_bane",
    "5m_vs_6m",
    "10m_vs_11m",
    "27m_vs_30m",
    "3s_vs_5z",
    "2s_vs_1sc",
    "6h_vs_8z",
    "corridor",
    "4s5z_vs_4s6z",
    "3s6z_vs_3s7z",
    "1s1z_vs_1z",
)


def test_built_in_scenarios_are_all_there_and_load() -> None:
    assert set(REQUIRED) <= set(available_scenarios())
    for name in available_scenarios():
        scenario = load_scenario(name)
        assert scenario.name == name


def test_transfer_variants_keep_every_type_size() -> None:
    base = SkirmishCore("3s5z_vs_3s6z", 1).spec
    for bigger in ("4s5z_vs_4s6z", "3s6z_vs_3s7z"):
        spec = SkirmishCore(bigger, 1).spec
        for t in base.types:
            assert (spec[t.name].obs_size, spec[t.name].n_actions) == (t.obs_size, t.n_actions)
        assert spec.n_agents == base.n_agents + 1


def test_types_differ_in_observation_and_action_sizes() -> None:
    spec = SkirmishCore("MMM2", 1).spec
    assert len({t.obs_size for t in spec.types}) >= 2
    assert spec["medivac"].action_names[-1] == f"heal_{spec['medivac'].n_actions - 7}"


def test_unknown_scenario_lists_the_available_ones() -> None:
    with pytest.raises(UnknownScenarioError, match=r"unknown scenario 'nope'; available scenarios are \(.*'MMM2'"):
        load_scenario("nope")


def _write(tmp_path: Path, change: dict[str, object]) -> Path:
    data = json.loads(Path(load_scenario("2s3z").source).read_text())
    data.update(change)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    return path


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"episode_limit": 0}, r"field 'episode_limit' must be >= 1; got 0"),
        ({"episode_limit": "long"}, r"field 'episode_limit' must be an integer; got 'long'"),
        ({"allies": [{"archetype": "tank", "count": 2}]}, r"field 'allies\[0\].archetype' must name an archetype"),
        ({"map": {"width": 32}}, r"field 'map.height' is required"),
        (
            {"archetypes": {"stalker": {"from": "stalker", "speed": -1}, "zealot": {"from": "zealot"}}},
            r"field 'archetypes.stalker.speed' must be >= 0.0; got -1",
        ),
        ({"archetypes": {"stalker": {"from": "drone"}}}, r"field 'archetypes.stalker.from' must name a catalogue"),
        (
            {
                "spawn": {
                    "allies": {"centre": [99, 1], "spread": [1, 1]},
                    "enemies": {"centre": [1, 1], "spread": [1, 1]},
                }
            },
            r"field 'spawn.allies.centre' must lie on the map",
        ),
        ({"colour": "red"}, r"field 'colour' is not a known field"),
    ],
)
def test_malformed_file_names_file_field_and_rule(tmp_path: Path, change: dict[str, object], message: str) -> None:
    path = _write(tmp_path, change)
    with pytest.raises(ScenarioError, match=rf"scenario file {path}: {message}"):
        load_scenario(str(path))


def test_invalid_json_names_the_file(tmp_path: Path) -> None:
    path = tmp_path / "broken.json"
    path.write_text("{")
    with pytest.raises(ScenarioError, match=rf"scenario file {path}: is not valid JSON"):
        load_scenario(str(path))


def test_missing_file_path_is_reported(tmp_path: Path) -> None:
    with pytest.raises(UnknownScenarioError, match="does not exist"):
        load_scenario(str(tmp_path / "gone.json"))


@pytest.mark.parametrize(
    ("change", "message"),
    [
        # A billion units passed validation before and the simulator ran into the kernel's OOM killer.
        (
            {"allies": [{"archetype": "stalker", "count": 1_000_000_000}]},
            r"field 'allies\[0\].count' must be <= 256 \(the documented bound\); got 1000000000",
        ),
        (
            {"enemies": [{"archetype": "stalker", "count": 200}, {"archetype": "zealot", "count": 100}]},
            r"field 'enemies' holds 300 units in all; a team may have at most 256",
        ),
        ({"map": {"width": 1e9, "height": 32}}, r"field 'map.width' must be <= 4096 \(the documented bound\)"),
        ({"episode_limit": 10**12}, r"field 'episode_limit' must be <= 100000 \(the documented bound\)"),
        (
            {"archetypes": {"stalker": {"from": "stalker", "obs_enemies": 10**6}, "zealot": {"from": "zealot"}}},
            r"field 'archetypes.stalker.obs_enemies' must be <= 64 \(the documented bound\)",
        ),
    ],
)
def test_unbounded_sizes_are_refused(tmp_path: Path, change: dict[str, object], message: str) -> None:
    path = _write(tmp_path, change)
    with pytest.raises(ScenarioError, match=rf"scenario file {path}: {message}"):
        load_scenario(str(path))


@pytest.mark.parametrize("depth", [20, 100_000])
def test_deeply_nested_json_is_refused_cleanly(tmp_path: Path, depth: int) -> None:
    # 100,000 levels is past the json decoder's recursion limit (a RecursionError traceback before); 20 decodes but
    # is past MAX_NESTING_DEPTH, and repr() of such a value in an error message would recurse as deep.
    path = _write(tmp_path, {})
    data = json.loads(path.read_text())
    path.write_text(json.dumps(data)[:-1] + ', "description": ' + "[" * depth + "]" * depth + "}")
    with pytest.raises(ScenarioError, match=rf"scenario file {path}: JSON is nested deeper than"):
        load_scenario(str(path))


def test_core_memory_estimate_refuses_a_batch_that_cannot_fit() -> None:
    scenario = load_scenario("27m_vs_30m")
    check_core_memory(scenario, 64)  # what training runs: far below the bound
    core = SkirmishCore(scenario, num_worlds=2)
    allocated = sum(a.nbytes for a in vars(core).values() if isinstance(a, np.ndarray) and a.ndim and a.shape[0] == 2)
    assert scenario.core_bytes(2) >= allocated  # the estimate covers the per-world arrays the core really holds
    with pytest.raises(ScenarioError, match=r"1000000 worlds of 57 units need about \d+\.\d GiB, over the 8\.0 GiB"):
        check_core_memory(scenario, 1_000_000)


def test_the_core_refuses_a_batch_over_the_memory_bound_before_allocating() -> None:
    from sim_node.core import SkirmishCore
    from sim_node.errors import ScenarioError

    with pytest.raises(ScenarioError, match=r"worlds of \d+ units need about .* GiB, over the 8.0 GiB bound"):
        SkirmishCore("27m_vs_30m", 10_000_000)
