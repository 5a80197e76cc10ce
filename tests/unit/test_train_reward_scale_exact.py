"""The reward handling is scale-free exactly: an env whose rewards are multiplied by a power of two (an exact float
operation) trains bit for bit as the original. The whole-run check behind experiments/scale_invariance.py's "pow2"
rows; other factors differ from x1 by the float rounding of the multiply only."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from stsr_ros.contract import StepOutput
from stsr_train.config import TrainConfig
from stsr_train.running.run_logs import read_csv
from stsr_train.running.trainer import train
from tests.helpers.toy_env import ToyTeamEnv

pytestmark = pytest.mark.slow  # whole training runs compared bit for bit: make test-fast skips this file


class _ScaledToy(ToyTeamEnv):
    def __init__(self, num_worlds: int, scale: float) -> None:
        super().__init__(num_worlds, episode_limit=8)
        self.scale = np.float32(scale)

    def step(self, actions: dict[str, np.ndarray]) -> StepOutput:  # type: ignore[override]
        out = super().step(actions)
        return dataclasses.replace(out, reward=(out.reward * self.scale).astype(np.float32))


def _run(
    tmp_path: Path, method: str, scale: float, *, scale_reward: bool = True
) -> tuple[dict[str, torch.Tensor], list[dict[str, str]]]:
    run = tmp_path / f"{method}-x{scale:g}-{scale_reward}"
    config = TrainConfig(
        scenario="toy",
        method=method,  # type: ignore[arg-type]
        budget_steps=1200,
        run_dir=str(run),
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
    config.normalization.reward_scale_steps = 600  # the scale is frozen mid-run: both phases are covered
    config.normalization.scale_reward = scale_reward
    train(config, env_factory=lambda n: _ScaledToy(n, scale))
    latest = json.loads((run / "checkpoints" / "latest.json").read_text())["dir"]
    return load_file(str(run / "checkpoints" / latest / "weights.safetensors")), read_csv(run / "eval.csv")


@pytest.mark.parametrize(("method", "scale"), [("stsr", 2.0**7), ("stsr", 2.0**-7), ("qmix", 2.0**7)])
def test_a_power_of_two_reward_scale_trains_bit_for_bit_as_the_original(
    tmp_path: Path, method: str, scale: float
) -> None:
    weights, evals = _run(tmp_path, method, 1.0)
    scaled_weights, scaled_evals = _run(tmp_path, method, scale)
    differing = [k for k in weights if not torch.equal(weights[k], scaled_weights[k])]
    # the learner's reward scale itself is the one tensor that must differ, by exactly the factor
    assert differing == (["forward_model.reward_scale"] if method == "stsr" else [])
    if method == "stsr":
        assert (
            float(scaled_weights["forward_model.reward_scale"]) == float(weights["forward_model.reward_scale"]) * scale
        )
    assert [r["test_win_rate"] for r in scaled_evals] == [r["test_win_rate"] for r in evals]
    for got, want in zip(scaled_evals, evals, strict=True):
        assert float(got["test_return"]) == pytest.approx(float(want["test_return"]) * scale, rel=1e-5)


def test_without_reward_scaling_the_same_factor_changes_the_run(tmp_path: Path) -> None:
    """What the test above would see if the learner depended on the reward's scale."""
    weights, _ = _run(tmp_path, "qmix", 1.0, scale_reward=False)
    scaled_weights, _ = _run(tmp_path, "qmix", 2.0**7, scale_reward=False)
    assert not all(torch.equal(weights[k], scaled_weights[k]) for k in weights)
