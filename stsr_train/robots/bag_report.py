"""Offline replay of deployment bags: per-episode results and per-type action statistics, optionally against an
offline evaluation of the same policy.

    python -m stsr_train replay BAG [BAG ...] [--run RUN_DIR] [--scenario NAME] [--compare RUN_DIR] [--json OUT]

Episodes come from the ``/episode`` status messages (win, return, length, missing actions); action statistics from
the action topics (how often each type chose each action, and the fallback rate). The team is the run's when
``--run``/``--compare`` is given, else the scenario's (``--scenario``, or the one the bag's /episode names).
``--compare RUN_DIR`` plays the run's greedy policy offline on as many episodes (the trainer's ``evaluate``) and
prints both side by side: a gap in win rate that the bags show is what deployment cost.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.rosbag2 import Reader

from sim_node.core import SkirmishCore
from stsr_ros.bags import BagError, TeamBag
from stsr_ros.bags.reader import classify_topics
from stsr_ros.contract import TeamSpec
from stsr_train.errors import BagReportError, StsrTrainError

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


def _bag_scenario(bag: Path) -> str:
    """The scenario named by the first /episode message of a bag."""
    from stsr_ros.bags._cdr import decode_columns
    from stsr_ros.bags.reader import _bag_typestore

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
                            str(path), episode_id, bool(episodes.won[row]), float(episodes.episode_return[row]),
                            int(episodes.length[row]), int(episodes.missing_actions[row]))  # fmt: skip
                for type_index, t in enumerate(spec.types):
                    chosen = window.actions.action[type_of_index[window.actions.agent] == type_index]
                    counts = np.bincount(chosen, minlength=t.n_actions)
                    report.action_counts[t.name] = [a + int(b) for a, b in zip(report.action_counts[t.name], counts,
                                                                                 strict=True)]  # fmt: skip
                    fallback = window.actions.fallback[type_of_index[window.actions.agent] == type_index]
                    report.fallbacks[t.name] += int(fallback.sum())
                seen.update(int(e) for e in np.unique(window.actions.episode_id))
        except BagError as error:
            raise BagReportError(str(error)) from error
        report.episodes.extend(finals[e] for e in sorted(finals))
        report.incomplete_episodes += len(seen - set(finals))
    return report


def _compare(run: Path, episodes: int) -> dict[str, Any]:
    from stsr_train.config import load_config
    from stsr_train.envs import make_env
    from stsr_train.method.learner import Learner
    from stsr_train.robots.retrain import latest_model_version
    from stsr_train.running.checkpoint import load_checkpoint, load_spec
    from stsr_train.running.trainer import evaluate

    config = load_config(run / "config.json")
    spec = load_spec(run / "spec.json")
    from stsr_train.running.checkpoint import latest_checkpoint

    base = latest_model_version(run) or latest_checkpoint(run / "checkpoints")
    if base is None:
        raise BagReportError(f"run {str(run)!r} has no checkpoint to compare with; train it first")
    learner = Learner(spec, config)
    load_checkpoint(base, learner.modules())
    env = make_env(config.scenario, num_worlds=min(max(episodes, 1), 32))
    result = evaluate(env, learner, [config.eval_seed + i for i in range(max(episodes, 1))])
    return {"checkpoint": str(base), **result.as_dict()}


def main(argv: Sequence[str] | None = None, args: Any | None = None) -> int:
    """Entry point of ``replay``."""
    from stsr_train.config import load_config
    from stsr_train.running.checkpoint import load_spec

    parser = build_parser()
    args = args or parser.parse_args(argv)
    try:
        run = args.run or args.compare
        if run is not None:
            spec = load_spec(Path(run) / "spec.json")
            scenario = args.scenario or load_config(Path(run) / "config.json").scenario
        else:
            scenario = args.scenario or _bag_scenario(args.bags[0])
            spec = SkirmishCore(scenario, num_worlds=1).spec
        report = report_bags(args.bags, spec, scenario)
        output: dict[str, Any] = {"bags": report.summary(), "episodes": [vars(e) for e in report.episodes],
                                  "actions": {}}  # fmt: skip
        print(f"{'bag':40s} {'episode':>7s} {'won':>5s} {'return':>9s} {'length':>6s} {'missing':>7s}")
        for e in report.episodes:
            print(f"{Path(e.bag).name:40s} {e.episode_id:7d} {e.won!s:>5s} {e.episode_return:9.3f} {e.length:6d} "
                  f"{e.missing_actions:7d}")  # fmt: skip
        summary = report.summary()
        print(f"episodes {summary['episodes']} (+{summary['incomplete_episodes']} incomplete), win rate "
              f"{summary['win_rate']:.3f}, mean return {summary['mean_return']:.3f}, mean length "
              f"{summary['mean_length']:.1f}, missing actions {summary['missing_actions']}")  # fmt: skip
        for name, counts in report.action_counts.items():
            total = max(sum(counts), 1)
            share = {a: round(c / total, 4) for a, c in zip(report.action_names[name], counts, strict=True) if c}
            output["actions"][name] = {"counts": dict(zip(report.action_names[name], counts, strict=True)),
                                       "fallbacks": report.fallbacks[name]}  # fmt: skip
            print(f"type {name}: {sum(counts)} actions, {report.fallbacks[name]} fallbacks; shares {share}")
        if args.compare is not None:
            offline = _compare(Path(args.compare), int(summary["episodes"]))
            output["offline"] = offline
            print(f"offline evaluation of {offline['checkpoint']}: win rate {offline['win_rate']:.3f}, mean return "
                  f"{offline['mean_return']:.3f}, mean length {offline['mean_length']:.1f} ({offline['episodes']} "
                  f"episodes); bags minus offline: win rate {summary['win_rate'] - offline['win_rate']:+.3f}, "
                  f"return {summary['mean_return'] - offline['mean_return']:+.3f}")  # fmt: skip
        if args.json is not None:
            Path(args.json).write_text(json.dumps(output, indent=1) + "\n")
    except (BagReportError, BagError, StsrTrainError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    return 0


def build_parser(parser: Any | None = None) -> Any:
    """The ``replay`` arguments (on ``parser`` when the trainer CLI registers the subcommand)."""
    parser = parser or argparse.ArgumentParser(prog="python -m stsr_train replay", description=__doc__.split("\n")[0])
    parser.add_argument("bags", type=Path, nargs="+", help="rosbag2 bag directories")
    parser.add_argument("--run", type=Path, default=None, help="run whose team the bags are from")
    parser.add_argument("--scenario", default=None, help="scenario the bags must be from")
    parser.add_argument("--compare", type=Path, default=None, help="run to evaluate offline for comparison")
    parser.add_argument("--json", type=Path, default=None, help="also write the report as JSON")
    return parser


if __name__ == "__main__":
    raise SystemExit(main())
