"""The type bottleneck in whole runs: resume stays exact, the leaky model is a grid line, old runs load as trained."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from stsr_ros.contract import StepOutput
from stsr_train.config import TrainConfig, load_config
from stsr_train.method.learner import Learner
from stsr_train.robots.type_policy import load_type_policies
from stsr_train.running.run_logs import read_csv
from stsr_train.running.trainer import train
from tests.helpers.toy_env import ToyTeamEnv


def _config(run_dir: Path, budget: int, *ablations: str) -> TrainConfig:
    config = TrainConfig(
        scenario="toy",
        method="stsr",
        ablations=ablations,  # type: ignore[arg-type]
        budget_steps=budget,
        run_dir=str(run_dir),
        num_worlds=8,
        eval_interval_steps=400,
        eval_episodes=8,
        checkpoint_interval_steps=600,
        log_interval_steps=200,
        progress=False,
    )
    config.learner.batch_size = 8
    config.forward_model.pretrain_episodes = 16
    config.forward_model.pretrain_updates = 5
    return config


def _toy(num_worlds: int) -> ToyTeamEnv:
    return ToyTeamEnv(num_worlds, episode_limit=8)


class _InterruptedToy(ToyTeamEnv):
    """Raises KeyboardInterrupt (as Ctrl-C would) once the runs' envs have stepped a number of times in total."""

    steps = 0
    limit = -1

    def step(self, actions: dict[str, np.ndarray]) -> StepOutput:  # type: ignore[override]
        _InterruptedToy.steps += 1
        if _InterruptedToy.steps == _InterruptedToy.limit:
            raise KeyboardInterrupt
        return super().step(actions)


def _final_weights(run: Path) -> dict[str, torch.Tensor]:
    latest = json.loads((run / "checkpoints" / "latest.json").read_text())["dir"]
    return load_file(str(run / "checkpoints" / latest / "weights.safetensors"))


@pytest.mark.parametrize("ablations", [(), ("leaky-decoder",)])
def test_an_interrupted_run_with_the_probe_resumes_bit_exactly(tmp_path: Path, ablations: tuple[str, ...]) -> None:
    _InterruptedToy.steps, _InterruptedToy.limit = 0, -1
    train(_config(tmp_path / "whole", 1600, *ablations), env_factory=lambda n: _InterruptedToy(n, episode_limit=8))
    _InterruptedToy.steps, _InterruptedToy.limit = 0, int(0.7 * _InterruptedToy.steps)
    with pytest.raises(KeyboardInterrupt):
        train(_config(tmp_path / "cut", 1600, *ablations), env_factory=lambda n: _InterruptedToy(n, episode_limit=8))
    resumed = train(_config(tmp_path / "cut", 1600, *ablations), env_factory=_toy)
    assert resumed.resumed_from is not None
    whole, cut = _final_weights(tmp_path / "whole"), _final_weights(tmp_path / "cut")
    assert any(k.startswith("type_probe.") for k in whole)  # the probe and its optimiser are saved and compared
    assert any(k.startswith("type_probe_optimizer.") for k in whole)
    assert any(k.startswith("forward_model.type_adversary.") for k in whole) == (not ablations)
    assert whole.keys() == cut.keys()
    assert all(torch.equal(whole[k], cut[k]) for k in whole), [k for k in whole if not torch.equal(whole[k], cut[k])]
    rows = read_csv(tmp_path / "cut" / "metrics.csv")
    assert all(float(r["type_error_ratio"]) > 0 for r in rows)
    assert all(0 <= float(r["type_probe_accuracy"]) <= 1 for r in rows)
    assert all(float(r["type_probe_chance"]) >= 0.5 for r in rows)  # 2 of 3 toy agents are scouts


def test_the_leaky_decoder_ablation_is_the_leaky_forward_model() -> None:
    leaky = TrainConfig(method="stsr", ablations=("leaky-decoder",)).validate()
    assert leaky.decoder_inputs == "leaky"
    assert TrainConfig().decoder_inputs == "bottleneck"
    learner = Learner(ToyTeamEnv(2).spec, leaky)
    assert learner.forward_model is not None
    assert not learner.forward_model.bottleneck
    assert "scout" in learner.forward_model.adapters


def test_a_run_written_before_the_bottleneck_loads_and_resumes_as_it_was_trained(tmp_path: Path) -> None:
    run = tmp_path / "run"
    config = _config(run, 800)
    config.forward_model.decoder_inputs = "leaky"
    config.forward_model.type_probe = False
    train(config, env_factory=_toy)
    obs = torch.randn(5, 5)
    q_before, _ = load_type_policies(run)["scout"](obs, torch.zeros(5, 4), torch.zeros(5, config.network.hidden_size))
    saved = json.loads((run / "config.json").read_text())  # strip every field issue 27 added
    for key in ("decoder_inputs", "adversary_weight", "adversary_size", "type_probe", "type_probe_lr"):
        del saved["forward_model"][key]
    (run / "config.json").write_text(json.dumps(saved))
    old = load_config(run / "config.json")
    assert (old.decoder_inputs, old.forward_model.type_probe) == ("leaky", False)
    q_after, _ = load_type_policies(run)["scout"](obs, torch.zeros(5, 4), torch.zeros(5, config.network.hidden_size))
    assert torch.equal(q_before, q_after)
    weights = load_file(
        str(
            run
            / "checkpoints"
            / json.loads((run / "checkpoints" / "latest.json").read_text())["dir"]
            / "weights.safetensors"
        )
    )
    assert not any(k.startswith("type_probe") for k in weights)
    longer = old
    longer.budget_steps = 1200
    resumed = train(longer, env_factory=_toy)  # the old run's checkpoint resumes under the new code
    assert resumed.resumed_from is not None
    assert resumed.env_steps >= 1200
