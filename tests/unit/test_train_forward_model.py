"""The forward model of Eq. 1."""

from __future__ import annotations

import numpy as np
import torch

from stsr_train.config import ForwardModelConfig, NetworkConfig
from stsr_train.method.forward_model import ForwardModel, Transitions
from stsr_train.method.replay_buffer import EpisodeBatch
from stsr_train.running.rollout import run_episodes
from tests.helpers.toy_env import ToyTeamEnv


def _data() -> tuple[ToyTeamEnv, Transitions]:
    env = ToyTeamEnv(16, episode_limit=8)
    episodes = run_episodes(env, None, list(range(16)), 1.0, np.random.default_rng(0)).episodes
    return env, Transitions.from_batch(env.spec, EpisodeBatch.from_arrays(episodes))


def test_loss_decreases_on_a_fixed_batch() -> None:
    torch.manual_seed(0)
    env, data = _data()
    model = ForwardModel(env.spec, NetworkConfig(), ForwardModelConfig())
    optimizer = torch.optim.Adam(model.parameters(), lr=3e-3)
    first = float(model.loss(data).prediction.detach())
    for _ in range(150):
        loss = model.loss(data)
        optimizer.zero_grad()
        loss.total.backward()
        optimizer.step()
    assert float(model.loss(data).prediction.detach()) < 0.3 * first


def test_encoder_sees_only_the_type() -> None:
    env, _ = _data()
    model = ForwardModel(env.spec, NetworkConfig(), ForwardModelConfig(encoder_condition="type"))
    mu, log_var = model.encode()
    assert mu.shape == (2, 8)
    assert log_var.shape == (2, 8)
    z, kl = model.sample_z((3,))
    assert z.shape == (3, 3, 8)
    assert float(kl) >= 0
    by_agent = ForwardModel(env.spec, NetworkConfig(), ForwardModelConfig(encoder_condition="agent"))
    assert by_agent.encode()[0].shape == (3, 8)
    assert by_agent.type_latents().shape == (2, 8)


def test_predictions_have_each_types_observation_size() -> None:
    env, data = _data()
    model = ForwardModel(env.spec, NetworkConfig(), ForwardModelConfig())
    z, _ = model.sample_z(tuple(data.valid.shape[:-1]))
    next_obs, reward = model.predict(data.obs, model.context(data.obs, data.action_onehot), z)
    assert next_obs["scout"].shape == data.next_obs["scout"].shape
    assert next_obs["medic"].shape == data.next_obs["medic"].shape
    assert reward.shape == data.valid.shape
    assert model.prediction_errors(data, z).shape == data.valid.shape


def test_sample_steps_bounds_the_batch() -> None:
    _, data = _data()
    sampled = data.sample_steps(20)
    assert sampled.valid.shape == (20, 1, 3)
    assert sampled.obs["scout"].shape == (20, 1, 2, 5)
