"""Difficulty calibration: win rates of uniform random valid actions and of the heuristic on every scenario."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sim_node.core import SkirmishCore
from sim_node.heuristic import HeuristicPolicy, Policy, RandomPolicy
from sim_node.scenarios import available_scenarios, load_scenario

__all__ = ["Calibration", "calibrate", "calibration_markdown"]


@dataclass(frozen=True)
class Calibration:
    scenario: str
    policy: str
    episodes: int
    win_rate: float
    mean_return: float
    mean_length: float


def _play(core: SkirmishCore, policy: Policy, seed: int) -> tuple[float, float, float]:
    core.reset(list(range(seed, seed + core.num_worlds)))
    total = np.zeros(core.num_worlds)
    while not core.done.all():
        total += core.step(policy(core.observations(), core.action_masks())).reward
    return float(core.won.mean()), float(total.mean()), float(core.t.mean())


def calibrate(scenarios: Sequence[str] | None = None, episodes: int = 200, seed: int = 0) -> list[Calibration]:
    """Every episode is one world of a batch of `episodes` worlds, seeded seed, seed+1, ..."""
    results = []
    for name in scenarios or available_scenarios():
        core = SkirmishCore(name, episodes)
        for label, policy in (("random", RandomPolicy(seed)), ("heuristic", HeuristicPolicy(core.layouts))):
            win, ret, length = _play(core, policy, seed)
            results.append(Calibration(name, label, episodes, win, ret, length))
    return results


def calibration_markdown(results: Sequence[Calibration], command: str) -> str:
    by_scenario: dict[str, dict[str, Calibration]] = {}
    for r in results:
        by_scenario.setdefault(r.scenario, {})[r.policy] = r
    lines = [
        "# Difficulty calibration of the skirmish scenarios",
        "",
        f"Produced by `{command}`; do not edit by hand. Each figure is over "
        f"{results[0].episodes if results else 0} episodes (one batch, seeds 0..N-1).",
        "",
        "- **random**: uniformly random valid actions (SMAC's random baseline).",
        "- **heuristic**: `sim_node.heuristic.HeuristicPolicy` — fighters focus fire on the weakest attackable enemy, "
        "else walk toward the nearest seen enemy (else the map centre); healers heal the most hurt ally in range, else "
        "stay near the nearest ally.",
        "- return: the shaped team return (max about 20 on a win); length: steps until the episode ended.",
        "",
        "| scenario | allies vs enemies | limit | random win | random return | heuristic win | heuristic return "
        "| heuristic length |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for name, pair in by_scenario.items():
        s = load_scenario(name)
        teams = (
            " + ".join(f"{e.count} {e.archetype}" for e in s.allies)
            + " vs "
            + " + ".join(f"{e.count} {e.archetype}" for e in s.enemies)
        )
        rnd, heu = pair["random"], pair["heuristic"]
        lines.append(
            f"| {name} | {teams} | {s.episode_limit} | {rnd.win_rate:.1%} | {rnd.mean_return:.1f} | "
            f"{heu.win_rate:.1%} | {heu.mean_return:.1f} | {heu.mean_length:.0f} |"
        )
    return "\n".join(lines) + "\n"
