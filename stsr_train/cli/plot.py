"""``python -m stsr_train plot``: learning curves of one or more runs in one figure."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from stsr_train.cli._dataclass_args import Subcommand, positional
from stsr_train.errors import StsrTrainError

__all__ = ["COMMAND", "PlotArgs"]


@dataclass
class PlotArgs:
    run_dirs: list[Path] = positional(required=True)
    """Run directories written by `train`."""
    out: Path | None = None
    """PNG to write; default: learning_curves.png, or the run's learning_curve.png for a single run."""
    labels: list[str] | None = field(default=None)
    """One label per run; default: the directory names."""


def plot(args: PlotArgs) -> int:
    from stsr_train.running.run_logs import plot_learning_curves  # noqa: PLC0415 - torch only when the command runs (fast --help)

    for run_dir in args.run_dirs:
        if not (run_dir / "eval.csv").exists():
            raise StsrTrainError(f"{str(run_dir)!r} has no eval.csv; give directories written by `train`")
    if args.labels is not None and len(args.labels) != len(args.run_dirs):
        raise StsrTrainError(f"--labels has {len(args.labels)} labels for {len(args.run_dirs)} runs; give one per run")
    default = args.run_dirs[0] / "learning_curve.png" if len(args.run_dirs) == 1 else Path("learning_curves.png")
    print(plot_learning_curves(args.run_dirs, args.out or default, args.labels))
    return 0


COMMAND = Subcommand(
    args=PlotArgs,
    run=plot,
    description="Learning curves (test win rate and return against env steps) of one or more runs in one figure.",
)
