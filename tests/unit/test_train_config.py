"""Config validation and the CLI generated from the dataclasses."""

from __future__ import annotations

import dataclasses
import os
import typing
from pathlib import Path

import pytest

from stsr_train.cli import SUBCOMMANDS, main
from stsr_train.cli.train import config_from_args
from stsr_train.config import POSITIVE, Rule, TrainConfig, build_dataclass, config_from_dict, resolve_threads
from stsr_train.envs import check_team_env
from stsr_train.errors import ConfigError, TeamSpecError


def test_validation_names_field_and_allowed_values() -> None:
    with pytest.raises(ConfigError, match=r"method='ppo' is not allowed; choose one of stsr, qmix, vdn, iql"):
        TrainConfig(method="ppo").validate()  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=r"ablations='no-mixer' is not allowed; choose one of no-repr-learning"):
        TrainConfig(ablations=("no-mixer",)).validate()  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=r"only with method='stsr'"):
        TrainConfig(method="qmix", ablations=("no-re",)).validate()
    with pytest.raises(ConfigError, match=r"learner.gamma=1.5 must lie in \[0.0, 1.0\]"):
        config_from_dict({"learner": {"gamma": 1.5}}).validate()
    with pytest.raises(ConfigError, match=r"num_worlds=0 must be a positive integer"):
        TrainConfig(num_worlds=0).validate()
    with pytest.raises(ConfigError, match=r"learner.batch_size=64 exceeds learner.buffer_episodes=32"):
        config_from_dict({"learner": {"batch_size": 64, "buffer_episodes": 32}}).validate()


def test_unknown_config_field_is_named() -> None:
    with pytest.raises(ConfigError, match=r"unknown config field 'learner.learning_rate'"):
        config_from_dict({"learner": {"learning_rate": 1.0}})


def test_flags_override_preset_which_overrides_defaults() -> None:
    config = config_from_args(["--scenario", "1s1z_vs_1z", "--learner.lr", "0.01", "--ablation", "no-re", "no-rd"])
    assert config.learner.lr == 0.01
    assert config.ablations == ("no-re", "no-rd")
    assert config.budget_steps == 20_000  # the preset of 1s1z_vs_1z
    assert config_from_args(["--scenario", "1s1z_vs_1z", "--preset", "none"]).budget_steps == TrainConfig().budget_steps
    explicit = config_from_args(["--scenario", "1s1z_vs_1z", "--budget-steps", "77", "--no-progress"])
    assert explicit.budget_steps == 77
    assert not explicit.progress


def test_cli_rejects_bad_choices_with_allowed_values(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        config_from_args(["--method", "ppo"])
    assert "invalid choice: 'ppo' (choose from 'stsr', 'qmix'" in capsys.readouterr().err
    assert main(["train", "--method", "qmix", "--ablations", "no-re"]) == 2
    assert "only with method='stsr'" in capsys.readouterr().err
    assert main(["no-such-command"]) == 2


def test_registry_lists_the_shared_subcommands() -> None:
    assert {"train", "eval", "plot", "represent", "export", "compare"} <= set(SUBCOMMANDS)


def test_untyped_external_env_is_refused_with_a_mapping_hint() -> None:
    class Untyped:
        possible_agents = ("robot_a", "robot_b")

    with pytest.raises(TeamSpecError, match=r"agents \['robot_a', 'robot_b'\].*agent_types"):
        check_team_env(Untyped(), "pkg.mod:env")


def test_automatic_torch_threads(monkeypatch: pytest.MonkeyPatch) -> None:
    assert TrainConfig().torch_threads == 1  # the robust default (docs/TRAINING.md#speed)
    assert resolve_threads(3) == 3
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    assert resolve_threads(0) == 1  # compare workers set it: one thread per job
    monkeypatch.delenv("OMP_NUM_THREADS")
    assert 1 <= resolve_threads(0) <= min(len(os.sched_getaffinity(0)), 4)
    with pytest.raises(ConfigError, match=r"torch_threads=-1 must be 0 \(automatic\) or a positive integer"):
        TrainConfig(torch_threads=-1).validate()


def test_field_classes_say_what_a_resume_and_a_campaign_may_let_differ() -> None:
    """One owner (field metadata in stsr_train/config.py) for what the trainer's resume check and a campaign's
    declaration each leave out; a field with no class, such as a new nested hyperparameter, is fixed by both."""
    from lab.campaign import PER_RUN_KEYS, flat_hyperparameters
    from stsr_train.config import fields_of_class, flat_config
    from stsr_train.running.trainer import _RESUMABLE_CHANGES

    run_time = {"budget_steps", "checkpoint_replay", "device", "progress", "run_dir", "torch_threads"}
    identity = {"scenario", "method", "ablations", "seed", "budget_steps", "run_dir", "eval_interval_steps"}
    identity |= {"eval_episodes", "progress"}
    assert fields_of_class("run_time") == run_time == _RESUMABLE_CHANGES
    assert fields_of_class("identity") == identity == PER_RUN_KEYS
    flat = flat_config(TrainConfig())
    assert set(flat_hyperparameters(TrainConfig())) == set(flat) - identity
    assert "forward_model.lr" in flat_hyperparameters(TrainConfig())
    assert flat["ablations"] == []
    assert isinstance(flat["env_kwargs"], dict)
    with pytest.raises(ConfigError, match=r"field class 'resumable' is not one of \('identity', 'run_time'\)"):
        fields_of_class("resumable")


def test_every_numeric_field_states_its_rule_beside_it() -> None:
    """validate() names no field itself: each int/float field carries a Rule in its metadata, so a new field
    cannot be added without saying what values it takes."""
    hints_of = typing.get_type_hints

    def unruled(cls: type, prefix: str = "") -> list[str]:
        hints, missing = hints_of(cls), []
        for f in dataclasses.fields(cls):
            hint = hints[f.name]
            if dataclasses.is_dataclass(hint) and isinstance(hint, type):
                missing += unruled(hint, f"{prefix}{f.name}.")
            elif hint in (int, float) and not isinstance(f.metadata.get("rule"), Rule):
                missing.append(prefix + f.name)
        return missing

    assert unruled(TrainConfig) == []


@pytest.mark.parametrize(
    ("data", "refusal"),
    [
        ({"budget_steps": "100"}, "budget_steps='100' must be an integer"),
        ({"budget_steps": 2e6}, "budget_steps=2000000.0 must be an integer"),
        ({"learner": {"lr": "1e-3"}}, "learner.lr='1e-3' must be a number"),
        ({"learner": {"double_q": 1}}, "learner.double_q=1 must be true or false"),
        ({"seed": True}, "seed=True must be an integer"),
        ({"learner": {"gamma": 1.5}}, r"learner.gamma=1.5 must lie in \[0.0, 1.0\]"),
        ({"forward_model": {"kl_weight": -1.0}}, "forward_model.kl_weight=-1.0 must be >= 0"),
        ({"ablations": ["no-re", "bogus"]}, "ablations='bogus' is not allowed; choose one of"),
        ({"scenario": 7}, "scenario=7 must be a string"),
    ],
)
def test_a_value_of_the_wrong_type_or_range_is_named_by_its_field(data: dict[str, object], refusal: str) -> None:
    with pytest.raises(ConfigError, match=f"^{refusal}"):
        config_from_dict(data).validate()


def test_a_float_field_takes_an_integer() -> None:
    assert config_from_dict({"learner": {"lr": 1, "grad_clip": 5}}).validate().learner.lr == 1


@dataclasses.dataclass(frozen=True)
class _Part:
    name: str
    steps: int = dataclasses.field(metadata=POSITIVE)
    weight: float = 1.0
    tags: tuple[str, ...] = ()
    source: Path | None = None


class _PartError(ValueError):
    pass


def test_the_builder_names_missing_unknown_and_mistyped_fields_in_the_callers_error() -> None:
    def build(data: dict[str, object]) -> _Part:
        return build_dataclass(_Part, data, derived={"source": Path("p.json")}, error=lambda m: _PartError(f"p: {m}"))

    assert build({"name": "a", "steps": 2, "weight": 3, "tags": ["x"]}) == _Part("a", 2, 3.0, ("x",), Path("p.json"))
    assert isinstance(build({"name": "a", "steps": 2, "weight": 3}).weight, float)  # JSON's 3 for a float field
    with pytest.raises(_PartError, match=r"^p: missing field 'steps'; give it \(a _Part needs name, steps\)$"):
        build({"name": "a"})
    with pytest.raises(_PartError, match=r"^p: unknown field 'source'; known fields of _Part: name, steps, tags, we"):
        build({"name": "a", "steps": 2, "source": "elsewhere"})  # a derived field is not read from the data
    with pytest.raises(_PartError, match=r"^p: steps=2.0 must be an integer$"):
        build({"name": "a", "steps": 2.0})
    with pytest.raises(_PartError, match=r"^p: steps=0 must be a positive integer; give 1 or more$"):
        build({"name": "a", "steps": 0})
    with pytest.raises(_PartError, match=r"^p: tags='x' must be a list of strings$"):
        build({"name": "a", "steps": 1, "tags": "x"})
