"""The trainer's own subcommands (registered in stsr_train/cli.py): train, eval, plot, represent, default run."""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from stsr_train.cli import DEFAULT_SCENARIO, config_from_args

__all__ = ["default_main", "eval_main", "plot_main", "represent_main", "train_main"]


def train_main(argv: Sequence[str]) -> int:
    from stsr_train.running.trainer import train

    config = config_from_args(argv)
    result = train(config)
    final = result.final_eval
    print(f"run directory: {result.run_dir}")
    print(f"final greedy evaluation at {result.env_steps} env steps: win rate {final.win_rate:.3f}, "
          f"return {final.mean_return:.2f} over {final.episodes} episodes "
        f"(seeds {final.seeds[0]}..{final.seeds[-1]})")  # fmt: skip
    return 0


def default_main(argv: Sequence[str]) -> int:
    """No subcommand: train STSR on the default scenario (its preset), evaluate, then export if the exporter exists."""
    from stsr_train.running.trainer import train

    config = config_from_args(["--scenario", DEFAULT_SCENARIO, "--method", "stsr", *argv])
    result = train(config)
    final = result.final_eval
    print(f"run directory: {result.run_dir}")
    print(f"test win rate {final.win_rate:.3f}, return {final.mean_return:.2f} ({final.episodes} episodes)")
    print(f"learning curve: {result.run_dir / 'learning_curve.png'}")
    try:
        export = importlib.import_module("stsr_train.robots.export")
    except ModuleNotFoundError:
        print("export skipped: stsr_train.robots.export is not installed")
        return 0
    export_run = getattr(export, "export_run", None)
    if export_run is None:
        print("export skipped: stsr_train.robots.export has no export_run(run_dir, out_dir) yet")
        return 0
    out = export_run(result.run_dir, result.run_dir / "export")
    print(f"exported policies: {out}")
    return 0


def _run_dir_arguments(parser: argparse.ArgumentParser, many: bool = False) -> None:
    parser.add_argument("run_dirs" if many else "run_dir_positional", nargs="*" if many else "?", metavar="RUN_DIR",
                        help="run directory written by `train`")  # fmt: skip
    parser.add_argument("--run-dir", dest="run_dir_flag", action="append" if many else "store", default=None,
                        help="the same as RUN_DIR, as a flag")  # fmt: skip


def _one_run_dir(args: argparse.Namespace, parser: argparse.ArgumentParser) -> Path:
    chosen = args.run_dir_flag or args.run_dir_positional
    if not chosen:
        parser.error("give RUN_DIR (or --run-dir)")
    return Path(chosen)


def eval_main(argv: Sequence[str]) -> int:
    from stsr_train.running.evaluation import evaluate_run, write_eval

    parser = argparse.ArgumentParser(prog="python -m stsr_train eval", description=(
        "Greedy evaluation of a trained run. With --scenario of a team with more units of the same types (e.g. "
        "4s5z_vs_4s6z for a 3s5z_vs_3s6z run) the type policies are copied onto the new agents: zero-shot "
        "transfer."))  # fmt: skip
    _run_dir_arguments(parser)
    parser.add_argument("--scenario", default=None, help="scenario to evaluate on (default: the run's own)")
    parser.add_argument("--episodes", type=int, default=32, help="greedy episodes (default: 32)")
    parser.add_argument("--seed", type=int, default=1_000_000, help="seed of the first episode (default: 1000000)")
    parser.add_argument("--step", type=int, default=None, help="checkpoint step (default: latest)")
    parser.add_argument(
        "--out", type=Path, default=None, help="JSON file to write (default: RUN_DIR/eval_<scenario>.json)"
    )
    args = parser.parse_args(list(argv))
    run_dir = _one_run_dir(args, parser)
    if args.episodes <= 0:
        parser.error(f"--episodes={args.episodes!r} must be positive")
    result = evaluate_run(run_dir, scenario=args.scenario, episodes=args.episodes, seed=args.seed, step=args.step)
    out = args.out or run_dir / f"eval_{str(result['scenario']).replace(':', '_').replace('/', '_')}.json"
    write_eval(result, out)
    print(json.dumps(result, indent=1))
    print(f"written: {out}", file=sys.stderr)
    return 0


def plot_main(argv: Sequence[str]) -> int:
    from stsr_train.running.run_logs import plot_learning_curves

    parser = argparse.ArgumentParser(prog="python -m stsr_train plot", description="Learning curves (test win rate "
                                     "and return against env steps) of one or more runs in one figure.")  # fmt: skip
    _run_dir_arguments(parser, many=True)
    parser.add_argument("--out", type=Path, default=None, help="PNG to write (default: learning_curves.png, or the "
                        "run's learning_curve.png for a single run)")  # fmt: skip
    parser.add_argument("--labels", nargs="*", default=None, help="one label per run (default: directory names)")
    args = parser.parse_args(list(argv))
    run_dirs = [Path(p) for p in [*(args.run_dirs or []), *(args.run_dir_flag or [])]]
    if not run_dirs:
        parser.error("give at least one RUN_DIR")
    for run_dir in run_dirs:
        if not (run_dir / "eval.csv").exists():
            parser.error(f"{str(run_dir)!r} has no eval.csv; give directories written by `train`")
    if args.labels is not None and len(args.labels) != len(run_dirs):
        parser.error(f"--labels has {len(args.labels)} labels for {len(run_dirs)} runs; give one per run")
    out = args.out or (run_dirs[0] / "learning_curve.png" if len(run_dirs) == 1 else Path("learning_curves.png"))
    print(plot_learning_curves(run_dirs, out, args.labels))
    return 0


def represent_main(argv: Sequence[str]) -> int:
    from stsr_train.experiments.represent import represent_run

    parser = argparse.ArgumentParser(prog="python -m stsr_train represent", description=(
        "Paper Fig. 8: the RL and predictor branches of the common representation of an STSR run, projected to 2D "
        "by PCA and coloured by type, with silhouette scores of the type separation."))  # fmt: skip
    _run_dir_arguments(parser)
    parser.add_argument("--out", type=Path, default=None, help="output directory (default: RUN_DIR/represent)")
    parser.add_argument("--episodes", type=int, default=8, help="greedy episodes to read representations from")
    parser.add_argument("--step", type=int, default=None, help="checkpoint step (default: latest)")
    args = parser.parse_args(list(argv))
    run_dir = _one_run_dir(args, parser)
    report = represent_run(run_dir, args.out or run_dir / "represent", episodes=args.episodes, step=args.step)
    print(json.dumps(report.__dict__, indent=1))
    return 0
