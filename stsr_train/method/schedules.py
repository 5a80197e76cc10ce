"""Schedules of the run, as pure functions of the env-step counter (so that resume needs only the counter)."""

from __future__ import annotations

import math
from typing import Literal

__all__ = ["epsilon_at", "intrinsic_coef_at"]


def epsilon_at(step: int, start: float, finish: float, anneal_steps: int) -> float:
    """Linear annealing from `start` at step 0 to `finish` at `anneal_steps`, constant after.

    >>> epsilon_at(500, 1.0, 0.0, 1000)
    0.5
    """
    if anneal_steps <= 0 or step >= anneal_steps:
        return finish
    return start + (finish - start) * step / anneal_steps


def intrinsic_coef_at(
    step: int, initial: float, decay_steps: float, schedule: Literal["linear", "exponential"]
) -> float:
    """Coefficient of an intrinsic reward (Eq. 4) after `step` env steps; it only decays, so it stays bounded.

    linear: `initial` falling to 0 at `decay_steps`. exponential: halving every `decay_steps / 4` (1/16 left there).

    >>> intrinsic_coef_at(50, 0.2, 100, "linear")
    0.1
    >>> intrinsic_coef_at(25, 0.2, 100, "exponential")
    0.1
    """
    if decay_steps <= 0:
        return 0.0
    if schedule == "linear":
        return initial * max(0.0, 1.0 - step / decay_steps)
    return initial * math.pow(0.5, step / (decay_steps / 4.0))
