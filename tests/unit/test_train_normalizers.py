"""Reward scaling and input normalisation: exact statistics, scale invariance of what the learner sees, Q check."""

from __future__ import annotations

import copy
import dataclasses
import json
import logging

import numpy as np
import pytest
import torch

from stsr_train.config import METHODS, TrainConfig
from stsr_train.method.forward_model import Transitions
from stsr_train.method.learner import Learner
from stsr_train.method.normalizers import InputNormalizer, RewardScaler, discounted_returns
from stsr_train.method.replay_buffer import EpisodeArrays, EpisodeBatch, EpisodeBuffer
from stsr_train.running.rollout import run_episodes
from tests.helpers.toy_env import ToyTeamEnv

pytestmark = pytest.mark.slow  # every method trained twice: make test-fast skips this file


def _random_episodes(rng: np.random.Generator, rows: int = 16, steps: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """Rewards of mixed sign and episodes of different lengths (some cut by the limit, i.e. truncated)."""
    lengths = rng.integers(1, steps + 1, rows)
    filled = np.arange(steps)[None, :] < lengths[:, None]
    reward = np.where(filled, rng.normal(0.3, 1.0, (rows, steps)) * (rng.random((rows, steps)) < 0.4), 0.0)
    return reward.astype(np.float32), filled


def test_discounted_return_restarts_at_each_episode_and_stops_where_not_played() -> None:
    reward = np.array([[1.0, 2.0, 4.0], [8.0, 0.0, 0.0]], np.float32)
    filled = np.array([[True, True, True], [True, False, False]])
    returns = discounted_returns(reward, filled, gamma=0.5)
    np.testing.assert_array_equal(returns, [[1.0, 2.5, 5.25], [8.0, 0.0, 0.0]])


def test_reward_scale_is_the_std_of_all_returns_seen_fed_in_any_chunks() -> None:
    rng = np.random.default_rng(0)
    chunks = [_random_episodes(rng) for _ in range(5)]
    scaler = RewardScaler(gamma=0.9, enabled=True)
    for reward, filled in chunks:
        scaler.update(reward, filled)
    every_return = np.concatenate([discounted_returns(r, f, 0.9)[f] for r, f in chunks])
    assert scaler.scale == pytest.approx(float(every_return.std()), rel=1e-12)
    assert RewardScaler(gamma=0.9, enabled=False).scale == 1.0


@pytest.mark.parametrize("case", range(40))
def test_scaling_the_env_reward_by_k_leaves_the_scaled_reward_unchanged(case: int) -> None:
    """Property: for any k > 0 (1e-4..1e4, log-uniform), r*k / scale(k) equals r / scale(1) once stats exist."""
    rng = np.random.default_rng(case)
    k = float(10.0 ** rng.uniform(-4, 4)) if case > 1 else (0.01, 100.0)[case]
    base, scaled = RewardScaler(0.99, enabled=True), RewardScaler(0.99, enabled=True)
    for _ in range(3):  # warm-up: a few rollouts
        reward, filled = _random_episodes(rng)
        base.update(reward, filled)
        scaled.update(reward * k, filled)
    reward, _ = _random_episodes(rng)
    np.testing.assert_allclose((reward * k) / scaled.scale, reward / base.scale, rtol=1e-5, atol=1e-7)
    assert scaled.reward_unit == pytest.approx(base.reward_unit, rel=1e-5)


def test_reward_scaler_state_survives_json_exactly() -> None:
    rng = np.random.default_rng(1)
    scaler = RewardScaler(0.99, enabled=True)
    for _ in range(3):
        scaler.update(*_random_episodes(rng))
    restored = RewardScaler(0.99, enabled=True)
    restored.load_state(json.loads(json.dumps(scaler.state())))
    assert restored.state() == scaler.state()
    assert (restored.scale, restored.reward_unit) == (scaler.scale, scaler.reward_unit)


def test_input_normalizer_matches_numpy_over_chunks_and_is_the_identity_when_off() -> None:
    rng = np.random.default_rng(2)
    rows = [rng.normal(50.0, 7.0, (n, 3)) * [1.0, 1e-3, 1e3] for n in (5, 40, 1, 17)]
    normalizer = InputNormalizer(3, enabled=True, clip=10.0)
    for chunk in rows:
        normalizer.update(chunk)
    every = np.concatenate(rows)
    np.testing.assert_allclose(normalizer.mean64.numpy(), every.mean(axis=0), rtol=1e-12)
    np.testing.assert_allclose(normalizer.divisor.numpy(), every.std(axis=0), rtol=1e-6)
    x = torch.from_numpy(every[:4].astype(np.float32))
    expected = (x - torch.from_numpy(every.mean(axis=0)).float()) / torch.from_numpy(every.std(axis=0)).float()
    torch.testing.assert_close(normalizer(x), expected.clamp(-10, 10), rtol=1e-6, atol=1e-6)
    off = InputNormalizer(3, enabled=False)
    off.update(every)
    assert torch.equal(off(x), x)
    assert float(off.count) == 0.0


def _episodes(worlds: int = 8) -> tuple[ToyTeamEnv, EpisodeArrays]:
    env = ToyTeamEnv(worlds, episode_limit=6)
    return env, run_episodes(env, None, list(range(worlds)), 1.0, np.random.default_rng(0)).episodes


def _config(method: str) -> TrainConfig:
    config = TrainConfig(method=method, budget_steps=1000)  # type: ignore[arg-type]
    config.learner.batch_size = 8
    config.forward_model.pretrain_updates = 3
    config.learner.q_check_after_steps = 0
    return config.validate()


def _train_twice(method: str, reward_factor: float) -> tuple[Learner, list[dict[str, float]]]:
    env, episodes = _episodes()
    episodes = copy.deepcopy(episodes)
    episodes.reward *= reward_factor
    episodes.obs = {k: v * 3.0 + 100.0 for k, v in episodes.obs.items()}  # a user's sensor units
    torch.manual_seed(0)
    learner = Learner(env.spec, _config(method))
    buffer = EpisodeBuffer(env.spec, 64)
    buffer.insert(episodes)
    learner.observe(episodes)
    if learner.forward_model is not None:
        learner.pretrain_forward_model(buffer, np.random.default_rng(0))
    rng = np.random.default_rng(1)
    metrics = [learner.train_step(buffer.sample(8, rng), env_step=100) for _ in range(2)]
    return learner, metrics


@pytest.mark.parametrize("method", METHODS)
def test_every_method_learns_the_same_from_a_reward_scaled_by_a_power_of_two(method: str) -> None:
    """Scaling by 2^n is exact in floating point, so a scale-free learner's updates are bit-identical."""
    reference, reference_metrics = _train_twice(method, 1.0)
    for factor in (2.0**-7, 2.0**7):
        learner, metrics = _train_twice(method, factor)
        for name, module in reference.modules().items():
            for (key, expected), actual in zip(
                module.state_dict().items(), learner.modules()[name].state_dict().values(), strict=True
            ):
                if key == "reward_scale":  # the forward model's copy of the scale itself: scaled by the factor
                    assert torch.equal(expected * factor, actual)
                else:
                    assert torch.equal(expected, actual), (factor, name, key)
        assert metrics[-1]["td_loss"] == reference_metrics[-1]["td_loss"]
        assert metrics[-1]["reward_scale"] == reference_metrics[-1]["reward_scale"] * factor


def test_intrinsic_ratio_is_logged_and_near_the_configured_share() -> None:
    _, metrics = _train_twice("stsr", 1.0)
    ratio = metrics[-1]["intrinsic_ratio"]
    # exploration bonus ~ share 0.05 of mean |r| (r_e normalised to mean ~1), distinction bonus up to 0.02
    assert 0.0 < ratio < 0.2, ratio


def test_q_check_warns_once_after_the_warm_up(caplog: pytest.LogCaptureFixture) -> None:
    env, episodes = _episodes()
    config = _config("qmix")
    config.learner.q_check_ratio = 1.0  # any difference counts: forces the warning
    config.learner.q_check_after_steps = 50
    learner = Learner(env.spec, config)
    buffer = EpisodeBuffer(env.spec, 64)
    buffer.insert(episodes)
    learner.observe(episodes)
    rng = np.random.default_rng(1)
    with caplog.at_level(logging.WARNING, logger="stsr_train.method.learner"):
        early = learner.train_step(buffer.sample(8, rng), env_step=10)
        late = [learner.train_step(buffer.sample(8, rng), env_step=60) for _ in range(2)]
    assert early["q_warning"] == 0.0
    assert [m["q_warning"] for m in late] == [1.0, 1.0]
    warnings = [r for r in caplog.records if "off the return scale" in r.getMessage()]
    assert len(warnings) == 1
    assert late[0]["q_return_ratio"] > 1.0
    assert np.isfinite(late[0]["return_mean"])
    assert np.isfinite(late[0]["q_tot_mean"])


def test_the_forward_model_applies_the_learner_normalisers_to_raw_data() -> None:
    """Eq. 1 on raw data (buffer, bags) equals Eq. 1 of an un-normalised copy on data normalised by hand."""
    learner, _ = _train_twice("stsr", 1.0)
    model = learner.forward_model
    assert model is not None
    env, episodes = _episodes()
    episodes.obs = {k: v * 3.0 + 100.0 for k, v in episodes.obs.items()}
    raw = Transitions.from_batch(env.spec, EpisodeBatch.from_arrays(episodes))
    plain = copy.deepcopy(model)
    plain.obs_normalizers = torch.nn.ModuleDict(
        {t.name: InputNormalizer(t.obs_size, enabled=False) for t in env.spec.types}
    )
    plain.reward_scale.fill_(1.0)
    scale = float(model.reward_scale)
    assert scale != 1.0
    by_hand = dataclasses.replace(
        raw,
        obs={k: learner.agent.obs_normalizer(k)(v) for k, v in raw.obs.items()},
        next_obs={k: learner.agent.obs_normalizer(k)(v) for k, v in raw.next_obs.items()},
        reward=raw.reward / scale,
    )
    mu, _ = model.encode()
    z = mu[model.agent_identity].expand(*raw.valid.shape, -1)
    with torch.no_grad():
        torch.testing.assert_close(model.prediction_errors(raw, z), plain.prediction_errors(by_hand, z))


def test_before_any_reward_the_intrinsic_unit_is_one_minus_gamma() -> None:
    scaler = RewardScaler(0.95, enabled=True)
    assert scaler.reward_unit == pytest.approx(0.05)
    scaler.update(np.zeros((4, 6), np.float32), np.ones((4, 6), np.bool_))  # a sparse task, no success yet
    assert scaler.reward_unit == pytest.approx(0.05)
    reward = np.zeros((4, 6), np.float32)
    reward[0, 5] = 2.0
    scaler.update(reward, np.ones((4, 6), np.bool_))
    assert scaler.reward_unit == pytest.approx(2.0 / 48 / scaler.scale)
