"""Eqs. 2-4 on hand-built inputs."""

from __future__ import annotations

import pytest
import torch

from stsr_train.method.intrinsic import NoveltyNormalizer, distinction_reward, exploration_reward


def test_exploration_reward_is_mixer_weighted_error() -> None:
    errors = torch.tensor([[[1.0, 2.0, 4.0]]])
    weights = torch.tensor([[[0.5, 0.25, 0.25]]])
    valid = torch.tensor([[[1.0, 1.0, 0.0]]])  # the third agent is dead: no novelty from it
    assert exploration_reward(errors, weights, valid).item() == pytest.approx(0.5 * 1 + 0.25 * 2)


def test_distinction_reward_rewards_own_type_predicting_better() -> None:
    # two types; agents 0,1 of type 0 and agent 2 of type 1; errors_by_type[k, ..., i] = e_i(z_k)
    agent_type = torch.tensor([0, 0, 1])
    errors_by_type = torch.tensor([[[[1.0, 3.0, 2.0]]], [[[3.0, 1.0, 6.0]]]])
    weights = torch.tensor([[[0.5, 0.25, 0.25]]])
    valid = torch.ones(1, 1, 3)
    r_d = distinction_reward(
        errors_by_type=errors_by_type, agent_type=agent_type, weights=weights, valid=valid, other_type_weight=1.0
    )
    # agent 0: own 1 other 3 -> (3-1)/(3+1) = 0.5; agent 1: own 3 other 1 -> -0.5; agent 2: own 6 other 2 -> -0.5
    expected = 0.5 * 0.5 + 0.25 * -0.5 + 0.25 * -0.5
    assert r_d.item() == pytest.approx(expected, abs=1e-5)


def test_distinction_reward_is_bounded_and_zero_for_one_type() -> None:
    errors = torch.rand(2, 4, 5, 3) * 100
    r_d = distinction_reward(
        errors_by_type=errors,
        agent_type=torch.tensor([0, 1, 1]),
        weights=torch.full((4, 5, 3), 1 / 3),
        valid=torch.ones(4, 5, 3),
        other_type_weight=2.0,
    )
    assert (r_d.abs() <= 1.0).all()
    single = distinction_reward(
        errors_by_type=errors[:1],
        agent_type=torch.zeros(3, dtype=torch.long),
        weights=torch.full((4, 5, 3), 1 / 3),
        valid=torch.ones(4, 5, 3),
        other_type_weight=1.0,
    )
    assert (single == 0).all()


def test_novelty_normaliser_bounds_and_tracks_running_mean() -> None:
    normaliser = NoveltyNormalizer(momentum=0.5, clip=3.0)
    filled = torch.ones(1, 4)
    first = normaliser(torch.tensor([[1.0, 1.0, 1.0, 9.0]]), filled)  # mean 3
    torch.testing.assert_close(first, torch.tensor([[1 / 3, 1 / 3, 1 / 3, 3.0]]), atol=1e-5, rtol=0)
    normaliser(torch.tensor([[1.0, 1.0, 1.0, 1.0]]), filled)
    assert normaliser.mean == pytest.approx(2.0)
    out = normaliser(torch.tensor([[100.0, 0.0, 0.0, 0.0]]), torch.tensor([[1.0, 1.0, 0.0, 0.0]]))
    assert out.max().item() == 3.0
    assert out[0, 2:].abs().sum() == 0
