"""Epsilon annealing and the decaying intrinsic-reward coefficients."""

from __future__ import annotations

import itertools

import pytest

from stsr_train.method.schedules import epsilon_at, intrinsic_coef_at


def test_epsilon_linear_then_constant() -> None:
    assert epsilon_at(0, 1.0, 0.05, 1000) == 1.0
    assert epsilon_at(500, 1.0, 0.05, 1000) == pytest.approx(0.525)
    assert epsilon_at(1000, 1.0, 0.05, 1000) == 0.05
    assert epsilon_at(10**9, 1.0, 0.05, 1000) == 0.05
    assert epsilon_at(0, 1.0, 0.05, 0) == 0.05


def test_intrinsic_coefficients_decay_and_stay_bounded() -> None:
    linear = [intrinsic_coef_at(s, 0.2, 1000, "linear") for s in range(0, 2000, 100)]
    assert linear[0] == 0.2
    assert linear[5] == pytest.approx(0.1)
    assert linear[-1] == 0.0
    assert all(a >= b >= 0 for a, b in itertools.pairwise(linear))
    exponential = [intrinsic_coef_at(s, 0.2, 1000, "exponential") for s in range(0, 2000, 100)]
    assert exponential[0] == 0.2
    assert intrinsic_coef_at(250, 0.2, 1000, "exponential") == pytest.approx(0.1)
    assert all(0 < b < a for a, b in itertools.pairwise(exponential))
