"""The trainer's command line refuses bad seeds, counts and env keywords with one line, and a finished run is left
alone when `train` runs again (issue 13, finding H)."""

from __future__ import annotations

import hashlib
import inspect
import json
from pathlib import Path
from typing import Any

import pytest

from stsr_train.cli import main
from stsr_train.cli.train import config_from_args
from stsr_train.config import TrainConfig
from stsr_train.envs import ADAPTER_KEYS, EnvAdapterError, PettingZooBatch, make_env
from stsr_train.envs.pettingzoo_batch import call_factory
from stsr_train.errors import ConfigError
from stsr_train.running.trainer import train
from tests.helpers.toy_env import ToyTeamEnv

pytestmark = pytest.mark.slow  # real training runs cut and resumed: make test-fast skips this file

SCENARIO = ["--scenario", "1s1z_vs_1z"]


# ----- seeds -----
@pytest.mark.parametrize(
    ("flag", "value"), [("--seed", -1), ("--seed", 2**31), ("--seed", 10**20), ("--eval-seed", -4)]
)
def test_a_seed_outside_31_bits_is_refused_naming_value_and_rule(flag: str, value: int) -> None:
    name = flag.removeprefix("--").replace("-", "_")
    with pytest.raises(ConfigError, match=rf"^{name}={value} is outside 0\.\.2147483647 \(2\*\*31-1\).*non-negative"):
        config_from_args([*SCENARIO, flag, str(value)])


def test_the_seed_range_bounds_are_accepted() -> None:
    assert config_from_args([*SCENARIO, "--seed", "0"]).seed == 0
    assert config_from_args([*SCENARIO, "--seed", str(2**31 - 1), "--eval-seed", "0"]).seed == 2**31 - 1


def test_a_negative_seed_on_the_command_line_is_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["train", *SCENARIO, "--seed", "-1", "--no-progress", "--run-dir", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: seed=-1 is outside 0..2147483647")
    assert "Traceback" not in err
    assert not (tmp_path / "run").exists()


# ----- counts and intervals -----
@pytest.mark.parametrize(
    ("flag", "value"),
    [
        ("--budget-steps", -5),
        ("--budget-steps", 0),
        ("--num-worlds", 0),
        ("--num-worlds", -2),
        ("--eval-episodes", 0),
        ("--eval-episodes", -1),
        ("--eval-interval-steps", 0),
        ("--log-interval-steps", -3),
        ("--checkpoint-interval-steps", 0),
    ],
)
def test_a_count_below_one_is_refused_saying_what_to_give(flag: str, value: int) -> None:
    name = flag.removeprefix("--").replace("-", "_")
    with pytest.raises(ConfigError, match=rf"^{name}={value} must be a positive integer; give 1 or more$"):
        config_from_args([*SCENARIO, f"{flag}={value}"])


# ----- env keyword arguments -----
def test_unknown_env_kwargs_of_a_skirmish_scenario_are_named_with_the_allowed_ones() -> None:
    refusal = (
        r"env_kwargs keys \['agent_types', 'bogus'\] are not keyword arguments of the skirmish scenario "
        r"'1s1z_vs_1z'; it takes only \['strict'\]"
    )
    with pytest.raises(EnvAdapterError, match=refusal):
        make_env("1s1z_vs_1z", 2, {"bogus": 1, "agent_types": {}, "strict": True})
    assert make_env("1s1z_vs_1z", 2, {"strict": True}).strict is True  # type: ignore[attr-defined]


def test_unknown_env_kwargs_on_the_command_line_are_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main(
        [
            "train",
            *SCENARIO,
            "--env-kwargs",
            '{"stric": true}',
            "--budget-steps",
            "50",
            "--num-worlds",
            "2",
            "--eval-episodes",
            "2",
            "--no-progress",
            "--run-dir",
            str(tmp_path / "run"),
        ]
    )
    assert code == 2
    err = capsys.readouterr().err
    assert "env_kwargs keys ['stric'] are not keyword arguments" in err
    assert "Traceback" not in err


def test_a_key_a_pettingzoo_factory_does_not_take_is_named_as_going_to_the_factory() -> None:
    refusal = (
        r"--env-kwargs key 'max_cyclez' goes to the factory 'mpe2\.simple_speaker_listener_v4:parallel_env' "
        r"as max_cyclez=\.\.\., and the factory does not take it .*unexpected keyword argument"
    )
    with pytest.raises(EnvAdapterError, match=refusal):
        make_env("mpe2.simple_speaker_listener_v4:parallel_env", 2, {"max_cyclez": 5})


@pytest.mark.parametrize("builds", ["worlds", "team_env"])
def test_a_key_a_batched_factory_does_not_take_is_named_with_the_factory_keywords(builds: str) -> None:
    refusal = (
        r"--env-kwargs key 'episode_limt' goes to the factory .*does not take it .*keyword arguments "
        r"\(num_worlds, episode_limit, win_streak\)"
    )
    with pytest.raises(EnvAdapterError, match=refusal):
        make_env("tests.helpers.toy_env:ToyTeamEnv", 2, {"builds": builds, "episode_limt": 4})


def test_a_team_env_factory_without_num_worlds_is_refused() -> None:
    with pytest.raises(EnvAdapterError, match=r"with builds='team_env' is called as factory\(num_worlds=B"):
        make_env("mpe2.simple_speaker_listener_v4:parallel_env", 2, {"builds": "team_env"})


def test_a_type_error_inside_the_factory_is_not_blamed_on_the_user() -> None:
    def factory(**kwargs: Any) -> None:
        def inner() -> None:
            pass

        inner(**kwargs, size=3)  # type: ignore[call-arg]  # a bug of the factory, no key of the user

    with pytest.raises(TypeError, match=r"unexpected keyword argument 'size'"):
        call_factory(factory, "pkg:factory", {})


def test_the_adapter_keys_are_the_adapters_keyword_arguments() -> None:
    parameters = inspect.signature(PettingZooBatch).parameters
    assert set(ADAPTER_KEYS) == set(parameters) - {"factory_path", "kwargs", "num_worlds"}


# ----- a finished run -----
def _config(run_dir: Path, budget: int) -> TrainConfig:
    config = TrainConfig(
        scenario="toy",
        budget_steps=budget,
        run_dir=str(run_dir),
        num_worlds=4,
        eval_interval_steps=200,
        eval_episodes=2,
        checkpoint_interval_steps=200,
        progress=False,
    )
    config.learner.batch_size = 4
    config.forward_model.pretrain_episodes = 4
    config.forward_model.pretrain_updates = 1
    return config


def _toy(num_worlds: int) -> ToyTeamEnv:
    return ToyTeamEnv(num_worlds, episode_limit=4)


def _hashes(run_dir: Path) -> dict[str, str]:
    return {
        str(p.relative_to(run_dir)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(run_dir.rglob("*"))
        if p.is_file()
    }


def test_training_a_finished_run_again_touches_no_file_and_extending_still_trains(tmp_path: Path) -> None:
    run = tmp_path / "run"
    first = train(_config(run, budget=300), env_factory=_toy)
    before = _hashes(run)
    again = train(_config(run, budget=300), env_factory=_toy)
    assert _hashes(run) == before
    assert again.already_finished
    assert not first.already_finished
    assert (again.env_steps, again.final_eval.as_dict()) == (first.env_steps, first.final_eval.as_dict())
    smaller = train(_config(run, budget=100), env_factory=_toy)  # a budget the run already passed: finished too
    assert smaller.already_finished
    assert _hashes(run) == before
    extended = train(_config(run, budget=first.env_steps + 200), env_factory=_toy)
    assert not extended.already_finished
    assert extended.resumed_from == first.env_steps
    assert extended.env_steps >= first.env_steps + 200
    assert json.loads((run / "final_eval.json").read_text())["env_steps"] == extended.env_steps


def test_a_run_cut_after_its_last_checkpoint_but_before_final_eval_is_completed(tmp_path: Path) -> None:
    run = tmp_path / "run"
    first = train(_config(run, budget=300), env_factory=_toy)
    (run / "final_eval.json").unlink()  # as if killed between the last checkpoint and final_eval.json
    completed = train(_config(run, budget=300), env_factory=_toy)
    assert not completed.already_finished
    assert json.loads((run / "final_eval.json").read_text())["resumed_from"] == first.env_steps
