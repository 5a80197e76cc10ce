"""Reports on deployment bags: per-episode results and per-type action statistics, optionally against an offline
evaluation of the same policy.

    python -m stsr_train bag-report BAG [BAG ...] [--run RUN_DIR] [--scenario NAME] [--compare RUN_DIR] [--json OUT]

Episodes come from the ``/episode`` status messages (win, return, length, missing actions); action statistics from
the action topics (how often each type chose each action, and the fallback rate). The team is the run's when
``--run``/``--compare`` is given, else the scenario's (``--scenario``, or the one the bag's /episode names).
``--compare RUN_DIR`` plays the run's greedy policy offline on as many episodes (the trainer's ``evaluate_learner``) and
prints both side by side: a gap in win rate that the bags show is what deployment cost.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.rosbag2 import Reader

from stsr_ros.bags import BagError, TeamBag
from stsr_ros.bags._cdr import decode_columns
from stsr_ros.bags.reader import _bag_typestore, classify_topics
from stsr_ros.contract import TeamSpec
from stsr_train.errors import BagReportError

__all__ = ["BagReport", "BagReportError", "report_bags"]


@dataclass
class EpisodeResult:
    bag: str
    episode_id: int
    won: bool
    episode_return: float
    length: int
    missing_actions: int


@dataclass
class BagReport:
    scenario: str
    episodes: list[EpisodeResult] = field(default_factory=list)
    action_counts: dict[str, list[int]] = field(default_factory=dict)
    action_names: dict[str, list[str]] = field(default_factory=dict)
    fallbacks: dict[str, int] = field(default_factory=dict)
    incomplete_episodes: int = 0

    def summary(self) -> dict[str, Any]:
        done = self.episodes
        return {
            "episodes": len(done),
            "win_rate": float(np.mean([e.won for e in done])) if done else float("nan"),
            "mean_return": float(np.mean([e.episode_return for e in done])) if done else float("nan"),
            "mean_length": float(np.mean([e.length for e in done])) if done else float("nan"),
            "missing_actions": int(sum(e.missing_actions for e in done)),
            "incomplete_episodes": self.incomplete_episodes,
        }


def bag_scenario(bag: Path) -> str:
    """The scenario named by the first /episode message of a bag."""
    with Reader(bag) as reader:
        topics = classify_topics(bag, reader.connections)
        if not topics.episode:
            raise BagReportError(f"bag {str(bag)!r} has no /episode topic; give --scenario or --run to name the team")
        store = _bag_typestore(bag, reader.connections)
        for connection, _, data in reader.messages(connections=list(topics.episode)):
            return str(decode_columns(store, connection.msgtype, [data], f"bag {str(bag)!r}")["scenario"][0])
    raise BagReportError(f"bag {str(bag)!r}: /episode holds no message; give --scenario or --run to name the team")


def report_bags(bags: Sequence[Path], spec: TeamSpec, scenario: str | None) -> BagReport:
    """Stream the bags and collect per-episode results and per-type action statistics."""
    report = BagReport(scenario or "")
    agent_type = {a: t.name for t in spec.types for a in t.agent_names}
    type_of_index = np.array([spec.type_names.index(agent_type[a]) for a in spec.agent_names])
    for t in spec.types:
        report.action_counts[t.name] = [0] * t.n_actions
        report.action_names[t.name] = list(t.action_names)
        report.fallbacks[t.name] = 0
    for path in bags:
        try:
            bag = TeamBag(Path(path), spec, scenario=scenario)
            finals: dict[int, EpisodeResult] = {}
            seen: set[int] = set()
            for window in bag.windows():
                episodes = window.episodes
                for row in range(len(episodes.episode_id)):
                    episode_id = int(episodes.episode_id[row])
                    seen.add(episode_id)
                    if episodes.done[row]:
                        finals[episode_id] = EpisodeResult(
                            str(path),
                            episode_id,
                            bool(episodes.won[row]),
                            float(episodes.episode_return[row]),
                            int(episodes.length[row]),
                            int(episodes.missing_actions[row]),
                        )
                for type_index, t in enumerate(spec.types):
                    chosen = window.actions.action[type_of_index[window.actions.agent] == type_index]
                    counts = np.bincount(chosen, minlength=t.n_actions)
                    report.action_counts[t.name] = [
                        a + int(b) for a, b in zip(report.action_counts[t.name], counts, strict=True)
                    ]
                    fallback = window.actions.fallback[type_of_index[window.actions.agent] == type_index]
                    report.fallbacks[t.name] += int(fallback.sum())
                seen.update(int(e) for e in np.unique(window.actions.episode_id))
        except BagError as error:
            raise BagReportError(str(error)) from error
        report.episodes.extend(finals[e] for e in sorted(finals))
        report.incomplete_episodes += len(seen - set(finals))
    return report


def offline_evaluation(run: Path, episodes: int, *, trust_run: bool = False, best: bool = False) -> dict[str, Any]:
    """The run's greedy policy (its latest model version, else checkpoint; ``best``: the checkpoint of its best
    evaluation, what `export --best` deployed) played offline on ``episodes`` episodes."""
    from stsr_train.running.evaluation import evaluate_run  # noqa: PLC0415 - torch only for the offline evaluation

    played = evaluate_run(run, episodes=max(episodes, 1), best=best, model_versions=True, trust_run=trust_run)
    fields = ("win_rate", "mean_return", "episodes", "seed_first", "seed_last", "mean_length")
    return {"checkpoint": played["checkpoint_dir"], **{key: played[key] for key in fields}}
