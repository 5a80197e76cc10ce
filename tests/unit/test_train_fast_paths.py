"""The optimised computations equal the straightforward formulation they replaced, on fixed batches.

`_reference_intrinsic_rewards` is the previous `compute_intrinsic_rewards`, kept verbatim as the slow reference: one
full decoder pass (`ForwardModel.prediction_errors`) per latent over every (episode, step) row of the batch.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from stsr_train.config import TrainConfig
from stsr_train.method import intrinsic
from stsr_train.method.forward_model import ForwardModel, Transitions
from stsr_train.method.intrinsic import (
    IntrinsicRewards,
    compute_intrinsic_rewards,
    distinction_reward,
    exploration_reward,
    type_error_ratio,
)
from stsr_train.method.learner import Learner
from stsr_train.method.replay_buffer import EpisodeBatch
from stsr_train.running.rollout import run_episodes
from tests.helpers.toy_env import ToyTeamEnv

_TOLERANCE = {"atol": 1e-5, "rtol": 1e-5}


@torch.no_grad()
def _reference_intrinsic_rewards(
    forward_model: ForwardModel,
    data: Transitions,
    weights: torch.Tensor,
    other_type_weight: float,
    need_distinction: bool,
) -> IntrinsicRewards:
    valid = data.valid.float()
    leading = tuple(data.valid.shape)
    by_type = forward_model.config.encoder_condition == "type"
    distinguish = need_distinction and len(forward_model.spec.types) > 1
    own_errors: torch.Tensor | None = None
    context = forward_model.context(data.obs, data.action_onehot)
    if not by_type or not distinguish:
        mu, _ = forward_model.encode()
        own_z = mu[forward_model.agent_identity].expand(*leading, -1)
        own_errors = forward_model.prediction_errors(data, own_z, context)
        if not distinguish:
            r_e = exploration_reward(own_errors, weights, valid)
            return IntrinsicRewards(r_e, torch.zeros_like(r_e))
    type_z = forward_model.type_latents()
    errors_by_type = torch.stack(
        [forward_model.prediction_errors(data, type_z[k].expand(*leading, -1), context) for k in range(len(type_z))]
    )
    if own_errors is None:
        own_index = forward_model.agent_type.view(1, 1, 1, -1).expand(1, *errors_by_type.shape[1:])
        own_errors = errors_by_type.gather(0, own_index).squeeze(0)
    r_e = exploration_reward(own_errors, weights, valid)
    r_d = distinction_reward(
        errors_by_type=errors_by_type,
        agent_type=forward_model.agent_type,
        weights=weights,
        valid=valid,
        other_type_weight=other_type_weight,
        own_errors=own_errors,
    )
    k = errors_by_type.shape[0]
    own_index = forward_model.agent_type.view(1, 1, 1, -1).expand(1, *errors_by_type.shape[1:])
    others = (errors_by_type.sum(dim=0) - errors_by_type.gather(0, own_index).squeeze(0)) / (k - 1)
    return IntrinsicRewards(r_e, r_d, type_error_ratio(own_errors, others, valid))


def _batch() -> tuple[ToyTeamEnv, EpisodeBatch]:
    """Episodes of unequal length (unplayed rows) with dead agents: every case the fast path skips or masks."""
    env = ToyTeamEnv(12, episode_limit=8, win_streak=1)
    episodes = run_episodes(env, None, list(range(12)), 1.0, np.random.default_rng(3)).episodes
    batch = EpisodeBatch.from_arrays(episodes)
    batch.filled[0, 2:] = False  # a short episode: its later rows hold no valid agent
    batch.avail["scout"][1, 3:, 0] = True  # scout 0 of episode 1 dies at step 3: only no_op is available
    batch.avail["scout"][1, 3:, 0, 1:] = False
    assert (~batch.filled).any()
    return env, batch


def _config(condition: str, decoder_inputs: str = "bottleneck") -> TrainConfig:
    config = TrainConfig(method="stsr", budget_steps=1000)
    config.learner.batch_size = 12
    config.forward_model.encoder_condition = condition  # type: ignore[assignment]
    config.forward_model.decoder_inputs = decoder_inputs  # type: ignore[assignment]
    config.forward_model.pretrain_updates = 3
    return config.validate()


@pytest.mark.parametrize("decoder_inputs", ["bottleneck", "leaky"])
@pytest.mark.parametrize("condition", ["type", "agent"])
@pytest.mark.parametrize("need_distinction", [True, False])
@pytest.mark.parametrize("rows_per_chunk", [512, 5])
def test_intrinsic_rewards_equal_the_reference(
    condition: str, need_distinction: bool, rows_per_chunk: int, decoder_inputs: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(intrinsic, "_ROWS_PER_CHUNK", rows_per_chunk)  # 5: many chunks, the last one partial
    torch.manual_seed(0)
    env, batch = _batch()
    learner = Learner(env.spec, _config(condition, decoder_inputs))
    assert learner.forward_model is not None
    assert learner.mixer is not None
    data = Transitions.from_batch(env.spec, batch)
    weights = learner.mixer.agent_weights(batch.state[:, :-1]).detach()
    fast = compute_intrinsic_rewards(learner.forward_model, data, weights, 1.5, need_distinction)
    slow = _reference_intrinsic_rewards(learner.forward_model, data, weights, 1.5, need_distinction)
    assert slow.exploration.abs().max() > 0
    torch.testing.assert_close(fast.exploration, slow.exploration, **_TOLERANCE)
    torch.testing.assert_close(fast.distinction, slow.distinction, **_TOLERANCE)
    if need_distinction:
        assert slow.distinction.abs().max() > 0
        assert fast.type_error_ratio == pytest.approx(slow.type_error_ratio, rel=1e-5)


@pytest.mark.parametrize("decoder_inputs", ["bottleneck", "leaky"])
def test_errors_for_several_latents_equal_one_pass_per_latent(decoder_inputs: str) -> None:
    torch.manual_seed(1)
    env, batch = _batch()
    learner = Learner(env.spec, _config("type", decoder_inputs))
    model = learner.forward_model
    assert model is not None
    data = Transitions.from_batch(env.spec, batch)
    latents = torch.randn(3, env.spec.n_agents, model.config.z_size)
    with torch.no_grad():
        context = model.context(data.obs, data.action_onehot)
        fast = model.prediction_errors_for_latents(data, latents, context)
        slow = torch.stack([model.prediction_errors(data, z.expand(*data.valid.shape, -1), context) for z in latents])
    torch.testing.assert_close(fast, slow, **_TOLERANCE)


@pytest.mark.parametrize("decoder_inputs", ["bottleneck", "leaky"])
def test_train_step_equals_the_reference_formulation(decoder_inputs: str, monkeypatch: pytest.MonkeyPatch) -> None:
    torch.manual_seed(2)
    env, batch = _batch()
    fast = Learner(env.spec, _config("type", decoder_inputs))
    slow = copy.deepcopy(fast)
    steps = []
    for learner, rewards in ((fast, compute_intrinsic_rewards), (slow, _reference_intrinsic_rewards)):
        monkeypatch.setattr("stsr_train.method.learner.compute_intrinsic_rewards", rewards)
        torch.manual_seed(5)  # the forward-model update samples rows and z noise
        steps.append([learner.train_step(batch, env_step=100) for _ in range(2)])
    for fast_metrics, slow_metrics in zip(*steps, strict=True):
        assert fast_metrics.keys() == slow_metrics.keys()
        for key, value in slow_metrics.items():
            assert fast_metrics[key] == pytest.approx(value, rel=1e-5, abs=1e-5), key
    for name, module in fast.modules().items():
        for (key, p_fast), p_slow in zip(
            module.state_dict().items(), slow.modules()[name].state_dict().values(), strict=True
        ):
            torch.testing.assert_close(p_fast, p_slow, **_TOLERANCE, msg=f"{name}.{key}")
