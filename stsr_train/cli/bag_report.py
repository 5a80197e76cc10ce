"""``python -m stsr_train bag-report``: per-episode results and action statistics of recorded bags."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from stsr_train.cli._dataclass_args import Subcommand, positional
from stsr_train.errors import StsrTrainError

__all__ = ["COMMAND", "BagReportArgs"]


@dataclass
class BagReportArgs:
    bags: list[Path] = positional(required=True)
    """rosbag2 bag directories."""
    run: Path | None = None
    """Run whose team the bags are from; default: the team of --scenario or of the bags' /episode scenario."""
    scenario: str | None = None
    """Scenario the bags must be from."""
    compare: Path | None = None
    """Run to evaluate offline on as many episodes, printed beside the bags' results."""
    best: bool = False
    """With --compare: evaluate the run's best-evaluation checkpoint (a team deployed with `export --best`)."""
    json: Path | None = None
    """Also write the report as JSON here."""
    render: Path | None = None
    """Draw one recorded episode into this PNG from the bags' /world/markers alone (the first bag)."""
    render_episode: int | None = None
    """With --render: the episode to draw (default: the first one recorded)."""
    trust_run: bool = False
    """Follow a 'package.module:factory' scenario that only the run's config.json names (importing it runs its
    code); without it such a run needs --scenario on the command line."""


def bag_report(args: BagReportArgs) -> int:
    from sim_node.core import SkirmishCore  # noqa: PLC0415 - torch only when the command runs (fast --help)
    from stsr_train.config import load_config  # noqa: PLC0415 - torch only when the command runs (fast --help)
    from stsr_train.robots.bag_report import bag_scenario, offline_evaluation, report_bags  # noqa: PLC0415 - torch only when the command runs (fast --help)
    from stsr_train.running.checkpoint import load_spec  # noqa: PLC0415 - torch only when the command runs (fast --help)

    if args.render is not None:
        from stsr_train.robots.bag_render import render_episode  # noqa: PLC0415 - matplotlib only for --render

        episode, panels = render_episode(args.bags[0], args.render, args.render_episode)
        print(f"wrote {args.render}: episode {episode} of {args.bags[0]}, {panels} frames from its markers")
    if args.best and args.compare is None:
        raise StsrTrainError("--best chooses the checkpoint --compare RUN evaluates; give --compare RUN with it")
    run = args.run or args.compare
    if run is not None:
        spec = load_spec(Path(run) / "spec.json")
        scenario = args.scenario or load_config(Path(run) / "config.json").scenario
    else:
        scenario = args.scenario or bag_scenario(args.bags[0])
        spec = SkirmishCore(scenario, num_worlds=1).spec
    report = report_bags(args.bags, spec, scenario)
    summary = report.summary()
    output: dict[str, Any] = {"bags": summary, "episodes": [vars(e) for e in report.episodes], "actions": {}}
    print(f"{'bag':40s} {'episode':>7s} {'won':>5s} {'return':>9s} {'length':>6s} {'missing':>7s}")
    for e in report.episodes:
        print(
            f"{Path(e.bag).name:40s} {e.episode_id:7d} {e.won!s:>5s} {e.episode_return:9.3f} {e.length:6d} "
            f"{e.missing_actions:7d}"
        )
    print(
        f"episodes {summary['episodes']} (+{summary['incomplete_episodes']} incomplete), win rate "
        f"{summary['win_rate']:.3f}, mean return {summary['mean_return']:.3f}, mean length "
        f"{summary['mean_length']:.1f}, missing actions {summary['missing_actions']}"
    )
    for name, counts in report.action_counts.items():
        total = max(sum(counts), 1)
        share = {a: round(c / total, 4) for a, c in zip(report.action_names[name], counts, strict=True) if c}
        output["actions"][name] = {
            "counts": dict(zip(report.action_names[name], counts, strict=True)),
            "fallbacks": report.fallbacks[name],
        }
        print(f"type {name}: {sum(counts)} actions, {report.fallbacks[name]} fallbacks; shares {share}")
    if args.compare is not None:
        offline = offline_evaluation(
            Path(args.compare), int(summary["episodes"]), trust_run=args.trust_run, best=args.best
        )
        output["offline"] = offline
        print(
            f"offline evaluation of {offline['checkpoint']}: win rate {offline['win_rate']:.3f}, mean return "
            f"{offline['mean_return']:.3f}, mean length {offline['mean_length']:.1f} ({offline['episodes']} "
            f"episodes); bags minus offline: win rate {summary['win_rate'] - offline['win_rate']:+.3f}, "
            f"return {summary['mean_return'] - offline['mean_return']:+.3f}"
        )
    if args.json is not None:
        Path(args.json).write_text(json.dumps(output, indent=1) + "\n")
    return 0


COMMAND = Subcommand(
    args=BagReportArgs,
    run=bag_report,
    description="Per-episode results and per-type action statistics of recorded rosbag2 bags, optionally beside an "
    "offline greedy evaluation of the same run.",
)
