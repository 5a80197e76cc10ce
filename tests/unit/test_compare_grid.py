"""Grid files: validation errors name the field, expansion gives one job per (scenario, variant, seed)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from lab.grid import (
    CompareError,
    Variant,
    expand_jobs,
    grid_from_json,
    grid_runs,
    load_grid,
    parse_variant,
)
from lab.grid_select import adhoc_grid, select_sections
from stsr_train.config import config_to_dict


def _grid(**over: Any) -> dict[str, Any]:
    base: dict[str, Any] = {
        "name": "g",
        "seeds": [0, 1, 2],
        "scenarios": {
            "3s5z_vs_3s6z": {"budget_steps": 1000, "composition": "heterogeneous"},
            "5m_vs_6m": {
                "budget_steps": 500,
                "composition": "homogeneous",
                "train_args": ["--exploration.epsilon-anneal-steps", "100"],
            },
        },
        "sections": [
            {"name": "main", "scenarios": ["3s5z_vs_3s6z", "5m_vs_6m"], "variants": ["stsr", "qmix"]},
            {"name": "ablation", "scenarios": ["3s5z_vs_3s6z"], "variants": ["stsr", "stsr-no-re"]},
        ],
        "transfer": {
            "source_scenario": "3s5z_vs_3s6z",
            "source_variant": "stsr",
            "targets": ["4s5z_vs_4s6z"],
            "episodes": 20,
        },
        "represent": {"scenario": "3s5z_vs_3s6z", "variant": "stsr", "seeds": [0]},
    }
    base.update(over)
    return base


def test_parse_variant_reads_method_and_trainer_ablation() -> None:
    assert parse_variant("qmix") == Variant("qmix")
    assert parse_variant("stsr-no-repr-update") == Variant("stsr", "no-repr-update")
    assert parse_variant("stsr-no-re").name == "stsr-no-re"


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("qmax", r"unknown method 'qmax'"),
        ("qmix-no-re", r"ablation switches apply to stsr only"),
        ("stsr-no-everything", r"unknown ablation 'no-everything'"),
    ],
)
def test_parse_variant_rejects_bad_names(text: str, match: str) -> None:
    with pytest.raises(CompareError, match=match):
        parse_variant(text)


def test_runs_are_unique_and_shared_between_sections() -> None:
    grid = grid_from_json(_grid())
    ids = [r.run_id for r in grid_runs(grid)]
    # main: 2 scenarios x 2 variants x 3 seeds = 12; ablation adds only stsr-no-re (stsr is shared): 3.
    assert len(ids) == len(set(ids)) == 15
    assert ids[0] == "3s5z_vs_3s6z/stsr/seed0"
    # seed-major inside a section: every variant of seed 0 before seed 1
    assert ids.index("5m_vs_6m/qmix/seed0") < ids.index("3s5z_vs_3s6z/stsr/seed1")


def test_expand_jobs_builds_trainer_commands_and_dependencies(tmp_path: Path) -> None:
    grid = grid_from_json(_grid())
    jobs = {j.job_id: j for j in expand_jobs(grid, tmp_path)}
    train = jobs["train:3s5z_vs_3s6z/stsr-no-re/seed1"]
    config = train.config
    assert config is not None
    assert train.task.function == "lab.trainer_tasks:train"
    assert train.task.kwargs["config"] == config_to_dict(config)  # the whole configuration, as data
    assert (config.scenario, config.budget_steps, config.seed, config.ablations) == (
        "3s5z_vs_3s6z",
        1000,
        1,
        ("no-re",),
    )
    assert config.run_dir == str(tmp_path / "runs" / "3s5z_vs_3s6z" / "stsr-no-re" / "seed1")
    assert config.progress is False
    assert train.directory == tmp_path / "runs" / "3s5z_vs_3s6z" / "stsr-no-re" / "seed1"
    transfer = jobs["transfer:3s5z_vs_3s6z/stsr/seed2->4s5z_vs_4s6z"]
    assert transfer.requires == ("train:3s5z_vs_3s6z/stsr/seed2",)
    assert transfer.task.kwargs["run_dir"] == str(jobs["train:3s5z_vs_3s6z/stsr/seed2"].directory)
    assert jobs["represent:3s5z_vs_3s6z/stsr/seed0"].requires == ("train:3s5z_vs_3s6z/stsr/seed0",)
    assert len(jobs) == 15 + 3 + 1
    qmix = jobs["train:5m_vs_6m/qmix/seed0"].config
    assert qmix is not None
    assert qmix.exploration.epsilon_anneal_steps == 100  # the scenario's train_args, read by the trainer's parser


@pytest.mark.parametrize(
    ("over", "match"),
    [
        ({"seeds": []}, r"no seeds"),
        ({"seeds": [1, 1]}, r"seeds \(1, 1\) repeat"),
        ({"colour": "red"}, r"^grid: unknown field 'colour'; known fields of GridSpec: campaign, claims, name"),
        (
            {"sections": [{"name": "main", "scenarios": ["MMM2"], "variants": ["stsr"]}]},
            r"scenario 'MMM2' has no budget",
        ),
        (
            {"scenarios": {"3s5z_vs_3s6z": {"budget_steps": -5, "composition": "heterogeneous"}}},
            r"^grid: scenarios.3s5z_vs_3s6z: budget_steps=-5 must be a positive integer; give 1 or more$",
        ),
        (
            {"scenarios": {"3s5z_vs_3s6z": {"budget_steps": 5, "composition": "mixed"}}},
            r"composition='mixed' is not allowed; choose one of heterogeneous, homogeneous",
        ),
        ({"scenarios": {"a/b": {"budget_steps": 5, "composition": "homogeneous"}}}, r"scenario key 'a/b'"),
    ],
)
def test_bad_grids_name_the_field(over: dict[str, Any], match: str) -> None:
    with pytest.raises(CompareError, match=match):
        grid_from_json(_grid(**over))


_DROP = object()


def _edited(path: tuple[Any, ...], value: object = _DROP) -> dict[str, Any]:
    """``_grid()`` with the value at ``path`` (keys and list indices) replaced, or dropped."""
    obj = _grid()
    *parents, last = path
    node = obj
    for key in parents:
        node = node[key]
    if value is _DROP:
        del node[last]
    else:
        node[last] = value
    return obj


@pytest.mark.parametrize(
    ("obj", "match"),
    [
        (
            _edited(("scenarios", "5m_vs_6m", "budget_steps")),
            r"^grid: scenarios.5m_vs_6m: missing field 'budget_steps'; give it \(a ScenarioSpec needs budget_steps, "
            r"composition\)$",
        ),
        (_edited(("sections", 1, "variants")), r"^grid: sections\[1\]: missing field 'variants'"),
        (_edited(("transfer", "episodes")), r"^grid: transfer: missing field 'episodes'"),
        (_edited(("seeds",)), r"^grid: missing field 'seeds'; give it \(a GridSpec needs name, seeds,"),
    ],
)
def test_a_missing_field_is_named_with_where_it_belongs(obj: dict[str, Any], match: str) -> None:
    with pytest.raises(CompareError, match=match):
        grid_from_json(obj)


@pytest.mark.parametrize(
    ("obj", "match"),
    [
        # Each of these was coerced before (int('0'), str(3), int('20')) or passed through unchecked.
        (_edited(("seeds",), ["0", 1]), r"^grid: seeds='0' must be an integer$"),
        (
            _edited(("scenarios", "5m_vs_6m", "budget_steps"), 2e6),
            r"^grid: scenarios.5m_vs_6m: budget_steps=2000000.0 must be an integer$",
        ),
        (_edited(("transfer", "episodes"), "20"), r"^grid: transfer: episodes='20' must be an integer$"),
        (_edited(("represent", "seeds"), [0.5]), r"^grid: represent: seeds=0.5 must be an integer$"),
        (_edited(("scenarios", "5m_vs_6m", "why"), 3), r"^grid: scenarios.5m_vs_6m: why=3 must be a string$"),
        (
            _edited(("scenarios", "5m_vs_6m", "train_args"), "--seed 1"),
            r"^grid: scenarios.5m_vs_6m: train_args='--seed 1' must be a list of strings$",
        ),
        (
            _edited(("scenarios", "5m_vs_6m", "env"), "mpe2"),
            r"^grid: scenarios.5m_vs_6m: env='mpe2' must be 'package.module:factory'$",
        ),
        (
            _edited(("sections", 0, "variants"), ["stsr", 3]),
            r"^grid: sections\[0\]: variants\[1\]=3 must be a string naming a Variant$",
        ),
        (_edited(("sections", 0, "budget_steps"), 0), r"^grid: sections\[0\]: budget_steps=0 must be a positive"),
        (_edited(("sections",), {"main": {}}), r"^grid: sections=\{'main': \{\}\} must be a list$"),
        (_edited(("transfer",), ["stsr"]), r"^grid: transfer=\['stsr'\] must be a mapping of EvalSpec fields$"),
        (_edited(("name",), 7), r"^grid: name=7 must be a string$"),
    ],
)
def test_a_value_of_the_wrong_type_is_named_not_coerced(obj: dict[str, Any], match: str) -> None:
    with pytest.raises(CompareError, match=match):
        grid_from_json(obj)


@pytest.mark.parametrize(
    ("obj", "match"),
    [
        (
            _edited(("scenarios", "5m_vs_6m", "colour"), "red"),
            r"^grid: scenarios.5m_vs_6m: unknown field 'colour'; known fields of ScenarioSpec: budget_steps, ",
        ),
        # The key names the scenario; the object may not name it again.
        (_edited(("scenarios", "5m_vs_6m", "name"), "x"), r"^grid: scenarios.5m_vs_6m: unknown field 'name'"),
        (_edited(("transfer", "seeds"), [0]), r"^grid: transfer: unknown field 'seeds'; known fields of EvalSpec"),
        (_edited(("sections", 1, "budget"), 5), r"^grid: sections\[1\]: unknown field 'budget'"),
        (_edited(("source",), "x.json"), r"^grid: unknown field 'source'"),
    ],
)
def test_an_unknown_field_is_named(obj: dict[str, Any], match: str) -> None:
    with pytest.raises(CompareError, match=match):
        grid_from_json(obj)


def test_a_section_title_defaults_to_its_name_and_variants_are_read_from_their_names() -> None:
    grid = grid_from_json(_edited(("sections", 1, "title"), "Ablations"))
    assert [(s.name, s.title) for s in grid.sections] == [("main", "main"), ("ablation", "Ablations")]
    assert grid.sections[1].variants == (Variant("stsr"), Variant("stsr", "no-re"))
    assert grid.transfer is not None
    assert grid.transfer.source_variant == Variant("stsr")


def test_transfer_needs_a_trained_source(tmp_path: Path) -> None:
    obj = _grid()
    obj["transfer"]["source_variant"] = "vdn"
    with pytest.raises(CompareError, match=r"transfer needs run '3s5z_vs_3s6z/vdn/seed0', which no section trains"):
        expand_jobs(grid_from_json(obj), tmp_path)


def test_load_grid_names_the_file(tmp_path: Path) -> None:
    bad = tmp_path / "g.json"
    bad.write_text("{nope")
    with pytest.raises(CompareError, match=r"g.json' is not valid JSON"):
        load_grid(bad)
    with pytest.raises(CompareError, match=r"does not exist"):
        load_grid(tmp_path / "missing.json")


def test_select_sections_drops_jobs_whose_source_is_gone() -> None:
    grid = grid_from_json(_grid())
    only_ablation = select_sections(grid, ["ablation"])
    assert [s.name for s in only_ablation.sections] == ["ablation"]
    assert only_ablation.transfer is not None  # stsr on 3s5z_vs_3s6z is trained by the ablation section too
    with pytest.raises(CompareError, match=r"sections \['extra'\] are not in grid 'g'"):
        select_sections(grid, ["extra"])


def test_adhoc_grid_aliases_external_envs_and_needs_a_budget() -> None:
    grid = adhoc_grid(
        "x", scenarios=["mpe2.simple_world_comm_v3:parallel_env"], methods=["stsr"], seeds=[0], budget_steps=10
    )
    spec = grid.scenarios["simple_world_comm_v3"]
    assert spec.env == "mpe2.simple_world_comm_v3:parallel_env"
    assert spec.metric == "return"
    with pytest.raises(CompareError, match=r"scenario 'no_such_map' has no preset budget"):
        adhoc_grid("x", scenarios=["no_such_map"], methods=["stsr"], seeds=[0], budget_steps=None)


def test_shipped_paper_grid_is_valid_and_meets_the_issue_minimum(tmp_path: Path) -> None:
    grid = load_grid(Path(__file__).resolve().parents[2] / "experiments" / "paper_grid.json")
    assert len(grid.seeds) >= 3
    main = next(s for s in grid.sections if s.name == "main")
    compositions = [grid.scenarios[s].composition for s in main.scenarios]
    assert compositions.count("heterogeneous") >= 3
    assert "homogeneous" in compositions
    assert any(grid.scenarios[s].env is not None for s in main.scenarios)  # an external PettingZoo env
    assert {v.name for v in main.variants} == {"stsr", "qmix", "vdn", "iql", "independent"}
    ablation = next(s for s in grid.sections if s.name == "ablation")
    assert len(ablation.variants) == 6
    assert len(expand_jobs(grid, tmp_path)) == 120 + 9 + 3


@pytest.mark.parametrize(
    ("over", "match"),
    [
        ({"name": "g\n\nSigned-off-by: mallory"}, r"grid name 'g\\n\\nSigned-off-by: mallory' names a folder"),
        ({"name": "../elsewhere"}, r"grid name '../elsewhere' names a folder"),
        ({"name": ".."}, r"grid name '..' names a folder"),
    ],
)
def test_a_grid_name_is_a_folder_name(over: dict[str, Any], match: str) -> None:
    """Issue 30: the grid name becomes the output folder and a campaign's commit subject; it was not checked."""
    with pytest.raises(CompareError, match=match):
        grid_from_json(_grid(**over))


def test_a_scenario_key_cannot_climb_out_of_the_output_folder() -> None:
    """Issue 30: the key '..' matched the old rule (letters, digits, '_' or '.') and named the parent folder."""
    obj = _grid()
    obj["scenarios"][".."] = obj["scenarios"].pop("5m_vs_6m")
    obj["sections"][0]["scenarios"] = ["3s5z_vs_3s6z", ".."]
    with pytest.raises(CompareError, match=r"scenario key '\.\.' names a folder, so it must .* not start with '\.'"):
        grid_from_json(obj)


def test_a_transfer_target_is_a_folder_name() -> None:
    """Issue 30: transfer targets name folders under transfer/ and were not checked at all."""
    obj = _grid()
    obj["transfer"]["targets"] = ["4s5z_vs_4s6z", "../../../tmp/x"]
    with pytest.raises(CompareError, match=r"transfer target '\.\./\.\./\.\./tmp/x' names a folder"):
        grid_from_json(obj)
