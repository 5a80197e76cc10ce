"""The collapse rule: a greedy test evaluation below `COLLAPSE_LOW` wins after one at `COLLAPSE_HIGH` or more.

A value-decomposition learner can lose a won policy late in a run (issue 28: 5 of the 18 paper_2m main runs), and the
last checkpoint is then the collapsed policy. The trainer warns and flags the evaluations that meet this rule
(eval.csv `collapsed`, metrics.csv `test_collapsed`, final_eval.json `collapse`), and the results pages count the
runs that met it; both read it here.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

__all__ = ["COLLAPSE_HIGH", "COLLAPSE_LOW", "Collapse", "first_collapse", "is_collapsed"]

COLLAPSE_HIGH = 0.8
"""Test win rate a run must have reached before a low evaluation counts as a collapse."""
COLLAPSE_LOW = 0.2
"""Test win rate below which an evaluation after reaching `COLLAPSE_HIGH` is a collapse."""


@dataclass(frozen=True)
class Collapse:
    """The first collapsed evaluation of a run, and the first evaluation at `COLLAPSE_HIGH` or more before it."""

    env_step: int
    win_rate: float
    high_step: int
    high_win_rate: float

    def as_dict(self) -> dict[str, Any]:
        return {
            "env_step": self.env_step,
            "win_rate": self.win_rate,
            "high_step": self.high_step,
            "high_win_rate": self.high_win_rate,
            "rule": f"test win rate below {COLLAPSE_LOW} after one at >= {COLLAPSE_HIGH}",
        }


def is_collapsed(win_rate: float, *, reached_high: bool) -> bool:
    """Whether an evaluation of `win_rate` is a collapse, given whether an earlier one reached `COLLAPSE_HIGH`."""
    return reached_high and win_rate < COLLAPSE_LOW


def first_collapse(steps: Sequence[int], win_rates: Sequence[float]) -> Collapse | None:
    """The first collapse of a run's evaluations (in step order), or None when it never collapsed."""
    high: tuple[int, float] | None = None
    for step, win_rate in zip(steps, win_rates, strict=True):
        if high is not None and is_collapsed(win_rate, reached_high=True):
            return Collapse(int(step), float(win_rate), high[0], high[1])
        if high is None and win_rate >= COLLAPSE_HIGH:
            high = (int(step), float(win_rate))
    return None
