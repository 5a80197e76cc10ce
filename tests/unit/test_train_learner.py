"""TD(lambda) targets, the training step of every method, and the STSR ablation switches."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from stsr_train.config import METHODS, TrainConfig
from stsr_train.errors import TrainingDivergedError
from stsr_train.method.learner import Learner, observed_returns, td_lambda_targets
from stsr_train.method.replay_buffer import EpisodeBatch, EpisodeBuffer
from stsr_train.running.rollout import run_episodes
from tests.helpers.toy_env import ToyTeamEnv


def test_one_step_targets_bootstrap_on_truncation_not_on_termination() -> None:
    reward = torch.tensor([[1.0, 2.0, 0.0]]).unsqueeze(-1)
    next_values = torch.tensor([[10.0, 20.0, 30.0]]).unsqueeze(-1)
    filled = torch.tensor([[1.0, 1.0, 0.0]]).unsqueeze(-1)
    terminated = torch.tensor([[0.0, 1.0, 0.0]]).unsqueeze(-1)
    out = td_lambda_targets(
        reward=reward, terminated=terminated, filled=filled, next_values=next_values, gamma=0.5, td_lambda=0.0
    )
    assert out[0, 0, 0].item() == pytest.approx(1 + 0.5 * 10)
    assert out[0, 1, 0].item() == pytest.approx(2.0)  # terminated: no bootstrap
    truncated = td_lambda_targets(
        reward=reward,
        terminated=torch.zeros_like(terminated),
        filled=filled,
        next_values=next_values,
        gamma=0.5,
        td_lambda=0.0,
    )
    assert truncated[0, 1, 0].item() == pytest.approx(2 + 0.5 * 20)  # cut by the time limit: bootstrap from s_T


def test_lambda_returns_match_the_recursion() -> None:
    gamma, lam = 0.9, 0.6
    reward = torch.tensor([[1.0, 0.5, 2.0]]).unsqueeze(-1)
    values = torch.tensor([[3.0, 4.0, 5.0]]).unsqueeze(-1)  # V(s_1), V(s_2), V(s_3)
    filled = torch.ones(1, 3, 1)
    out = td_lambda_targets(
        reward=reward, terminated=torch.zeros(1, 3, 1), filled=filled, next_values=values, gamma=gamma, td_lambda=lam
    )
    g2 = 2.0 + gamma * 5.0
    g1 = 0.5 + gamma * ((1 - lam) * 4.0 + lam * g2)
    g0 = 1.0 + gamma * ((1 - lam) * 3.0 + lam * g1)
    torch.testing.assert_close(out[0, :, 0], torch.tensor([g0, g1, g2]))


def _targets_step_by_step(
    reward: torch.Tensor,
    terminated: torch.Tensor,
    filled: torch.Tensor,
    values: torch.Tensor,
    *,
    gamma: float,
    lam: float,
) -> torch.Tensor:
    """The definition, one step at a time in float64 (the reference for the vectorised targets)."""
    steps = reward.shape[1]
    out = torch.zeros(values.shape, dtype=torch.float64)
    following = values[:, -1].double()
    for t in reversed(range(steps)):
        value = values[:, t].double()
        if t == steps - 1:
            bootstrap = value
        else:
            bootstrap = (1 - lam) * value + lam * torch.where(filled[:, t + 1].bool(), following, value)
        following = reward[:, t].double() + gamma * (1 - terminated[:, t].double()) * bootstrap
        out[:, t] = following
    return out


@pytest.mark.parametrize("lam", [0.0, 0.6, 1.0])
def test_targets_match_the_step_by_step_definition_on_ragged_episodes(lam: float) -> None:
    rng = np.random.default_rng(3)
    rows, steps, width = 16, 40, 3
    lengths = rng.integers(1, steps + 1, rows)
    filled = torch.tensor(np.arange(steps)[None, :] < lengths[:, None]).unsqueeze(-1)
    ends = rng.random(rows) < 0.5  # half the episodes terminate at their last step, the others are truncated
    terminated = torch.zeros(rows, steps, 1)
    terminated[np.arange(rows)[ends], lengths[ends] - 1] = 1.0
    reward = torch.tensor(rng.normal(size=(rows, steps, 1)), dtype=torch.float32) * filled
    values = torch.tensor(rng.normal(size=(rows, steps, width)), dtype=torch.float32)
    out = td_lambda_targets(
        reward=reward, terminated=terminated, filled=filled, next_values=values, gamma=0.95, td_lambda=lam
    )
    expected = _targets_step_by_step(reward, terminated, filled, values, gamma=0.95, lam=lam)
    played = filled.expand_as(out)
    torch.testing.assert_close(out[played].double(), expected[played], rtol=1e-5, atol=1e-5)


def _batch(worlds: int = 8) -> tuple[ToyTeamEnv, EpisodeBuffer]:
    env = ToyTeamEnv(worlds, episode_limit=6)
    buffer = EpisodeBuffer(env.spec, 64)
    buffer.insert(run_episodes(env, None, list(range(worlds)), 1.0, np.random.default_rng(0)).episodes)
    return env, buffer


def _config(method: str, *ablations: str) -> TrainConfig:
    config = TrainConfig(method=method, ablations=ablations, budget_steps=1000)  # type: ignore[arg-type]
    config.learner.batch_size = 8
    config.forward_model.pretrain_updates = 3
    return config.validate()


def test_observed_returns_add_the_time_limit_tail_at_the_episode_reward_rate() -> None:
    """The Q check's reference: Monte Carlo to a terminal step; past a time limit, the tail at the episode's rate."""
    gamma, r = 0.9, -0.5
    reward = torch.tensor([[r] * 5, [r] * 3 + [0.0] * 2, [r] * 4 + [0.0]]).unsqueeze(-1)
    filled = torch.tensor([[1.0] * 5, [1.0] * 3 + [0.0] * 2, [1.0] * 4 + [0.0]]).unsqueeze(-1)
    terminated = torch.zeros_like(filled)
    terminated[2, 3] = 1.0  # episode 2 ends in a terminal state at its 4th step; 0 and 1 hit the time limit
    observed = observed_returns(reward=reward, terminated=terminated, filled=filled, gamma=gamma)
    # a constant reward continued forever is worth r / (1 - gamma) from every step of a truncated episode
    assert torch.allclose(observed[0, :, 0], torch.full((5,), r / (1 - gamma)))
    assert torch.allclose(observed[1, :3, 0], torch.full((3,), r / (1 - gamma)))
    monte_carlo = [sum(r * gamma**k for k in range(4 - t)) for t in range(4)]
    assert torch.allclose(observed[2, :4, 0], torch.tensor(monte_carlo))
    # gamma = 1 has no finite tail: plain Monte Carlo to the last played step
    undiscounted = observed_returns(reward=reward, terminated=terminated, filled=filled, gamma=1.0)
    assert torch.allclose(undiscounted[1, :3, 0], torch.tensor([3 * r, 2 * r, r]))


@pytest.mark.parametrize("method", METHODS)
def test_train_step_changes_parameters_for_every_method(method: str) -> None:
    torch.manual_seed(0)
    env, buffer = _batch()
    learner = Learner(env.spec, _config(method))
    if learner.forward_model is not None:
        learner.pretrain_forward_model(buffer, np.random.default_rng(0))
    before = [p.detach().clone() for p in learner.agent.parameters()]
    metrics = learner.train_step(buffer.sample(8, np.random.default_rng(1)), env_step=0)
    assert np.isfinite(metrics["td_loss"])
    assert any(not torch.equal(b, p) for b, p in zip(before, learner.agent.parameters(), strict=True))
    assert ("r_e" in metrics) == (method == "stsr")
    assert (learner.mixer is None) == (method == "iql")


def test_intrinsic_rewards_are_skipped_once_their_coefficients_reach_zero() -> None:
    """After the linear decay (half the budget by default) the update equals one without r_e and r_d at all."""
    env, buffer = _batch()
    updated = {}
    for name, config in (("decayed", _config("stsr")), ("without", _config("stsr", "no-re", "no-rd"))):
        torch.manual_seed(0)
        learner = Learner(env.spec, config)
        learner.pretrain_forward_model(buffer, np.random.default_rng(0))
        metrics = learner.train_step(buffer.sample(8, np.random.default_rng(1)), env_step=config.budget_steps)
        assert "r_e" not in metrics
        updated[name] = [p.detach().clone() for p in learner.agent.parameters()]
    assert all(torch.equal(a, b) for a, b in zip(updated["decayed"], updated["without"], strict=True))
    torch.manual_seed(0)
    early = Learner(env.spec, _config("stsr"))
    early.pretrain_forward_model(buffer, np.random.default_rng(0))
    assert "r_e" in early.train_step(buffer.sample(8, np.random.default_rng(1)), env_step=0)


def test_representation_is_copied_into_the_rl_branch_then_diverges() -> None:
    torch.manual_seed(0)
    env, buffer = _batch()
    learner = Learner(env.spec, _config("stsr"))
    learner.pretrain_forward_model(buffer, np.random.default_rng(0))
    fm, agent = learner.forward_model, learner.agent
    assert fm is not None
    scout = fm.type_adapter_state("scout")  # the shared adapter's columns of the scout's real dimensions
    torch.testing.assert_close(agent.adapters["scout"].obs_embed.weight, scout["obs_embed.weight"])
    torch.testing.assert_close(agent.adapters["scout"].action_embed.weight, scout["action_embed.weight"])
    torch.testing.assert_close(agent.trunks["shared"].shared_layer.weight, fm.shared_layer.weight)
    learner.train_step(buffer.sample(8, np.random.default_rng(1)), env_step=0)
    assert not torch.equal(agent.trunks["shared"].shared_layer.weight, fm.shared_layer.weight)  # two branches


def test_no_repr_learning_keeps_a_random_basis() -> None:
    torch.manual_seed(0)
    env, buffer = _batch()
    learner = Learner(env.spec, _config("stsr", "no-repr-learning"))
    learner.pretrain_forward_model(buffer, np.random.default_rng(0))
    assert learner.forward_model is not None
    assert not torch.equal(
        learner.agent.trunks["shared"].shared_layer.weight, learner.forward_model.shared_layer.weight
    )


def test_no_repr_update_freezes_the_basis_and_the_predictor() -> None:
    torch.manual_seed(0)
    env, buffer = _batch()
    learner = Learner(env.spec, _config("stsr", "no-repr-update"))
    learner.pretrain_forward_model(buffer, np.random.default_rng(0))
    assert learner.forward_model is not None
    basis = [p.detach().clone() for p in learner.representation_parameters()]
    predictor = [p.detach().clone() for p in learner.forward_model.parameters()]
    metrics = learner.train_step(buffer.sample(8, np.random.default_rng(1)), env_step=0)
    assert "forward_model_loss" not in metrics
    assert all(torch.equal(b, p) for b, p in zip(basis, learner.representation_parameters(), strict=True))
    assert all(torch.equal(b, p) for b, p in zip(predictor, learner.forward_model.parameters(), strict=True))


def test_reward_ablations_switch_off_their_term() -> None:
    assert not _config("stsr", "no-re").use_exploration_reward
    assert _config("stsr", "no-re").use_distinction_reward
    assert not _config("stsr", "no-rd").use_distinction_reward
    assert _config("stsr", "no-rd").use_exploration_reward
    assert not _config("stsr", "no-hard-sharing").share_trunk
    assert _config("stsr").share_trunk
    assert not _config("qmix").uses_forward_model


def test_diverged_update_is_refused_and_not_applied() -> None:
    env, buffer = _batch()
    learner = Learner(env.spec, _config("qmix"))
    batch = buffer.sample(8, np.random.default_rng(1))
    poisoned = EpisodeBatch(
        batch.obs, batch.avail, batch.actions, batch.state, batch.reward * float("nan"), batch.terminated, batch.filled
    )
    before = [p.detach().clone() for p in learner.agent.parameters()]
    with pytest.raises(TrainingDivergedError, match=r"TD loss=nan.*the update was not applied"):
        learner.train_step(poisoned, env_step=5)
    assert all(torch.equal(b, p) for b, p in zip(before, learner.agent.parameters(), strict=True))
