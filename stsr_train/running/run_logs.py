"""The files of a run directory other than checkpoints: CSV metrics and learning-curve plots."""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path

from stsr_train.errors import CheckpointError

__all__ = ["EVAL_COLUMNS", "TRAIN_COLUMNS", "CsvLog", "check_log", "plot_learning_curves", "read_csv"]

TRAIN_COLUMNS = (
    "env_step",
    "episodes",
    "updates",
    "wall_s",
    "steps_per_s",
    "epsilon",
    "train_win_rate",
    "train_return",
    "td_loss",
    "grad_norm",
    "q_taken_mean",
    "target_mean",
    "reward_total_mean",
    "forward_model_loss",
    "r_e",
    "r_d",
    "coef_e",
    "coef_d",
    "reward_scale",
    "intrinsic_ratio",
    "q_tot_mean",
    "return_mean",
    "q_return_ratio",
    "q_warning",
    "type_error_ratio",
    "type_probe_accuracy",
    "type_probe_chance",
    "type_adversary_loss",
    "type_adversary_accuracy",
    "test_collapsed",
)
EVAL_COLUMNS = (
    "env_step",
    "episodes",
    "wall_s",
    "test_win_rate",
    "test_return",
    "test_episodes",
    "eval_seed",
    "collapsed",
)
"""`collapsed` (and metrics.csv's `test_collapsed`, of the latest evaluation): 1 where the evaluation meets the collapse
rule of stsr_train.running.collapse."""


class CsvLog:
    """Append-only CSV with a fixed header; on resume, rows after the checkpoint step are dropped."""

    def __init__(self, path: Path, columns: Sequence[str], resume_step: int | None) -> None:
        self.path = path
        self.columns = tuple(columns)
        if resume_step is None or not path.exists():
            with path.open("w", newline="") as f:
                csv.writer(f).writerow(self.columns)
        else:
            kept = [row for row in read_csv(path) if _row_step(row, path) <= resume_step]
            with path.open("w", newline="") as f:
                writer = csv.DictWriter(f, fieldnames=self.columns)
                writer.writeheader()
                writer.writerows(kept)

    def write(self, row: dict[str, float | int | str]) -> None:
        unknown = set(row) - set(self.columns)
        if unknown:
            raise KeyError(f"columns {sorted(unknown)!r} are not in {self.path.name}'s header {self.columns!r}")
        with self.path.open("a", newline="") as f:
            csv.DictWriter(f, fieldnames=self.columns).writerow({k: _fmt(row.get(k, "")) for k in self.columns})


def _fmt(value: float | int | str) -> str:
    if isinstance(value, float):
        return "" if math.isnan(value) else f"{value:.6g}"
    return str(value)


def _row_step(row: dict[str, str], path: Path) -> float:
    """A log row's env step; a row without one means a damaged log, refused before anything is rewritten."""
    try:
        return float(row["env_step"])
    except (KeyError, TypeError, ValueError) as error:
        raise CheckpointError(
            f"{path} has a row without a readable env_step ({dict(row)!r}); the log is damaged and resuming would "
            "rewrite it: repair or remove that row (or the file, losing its history) and resume again"
        ) from error


def check_log(path: Path) -> None:
    """Raise the CheckpointError a resume's `CsvLog` would for a damaged log (a row without env_step), before the
    resume writes anything; a missing log is fine (it is started afresh)."""
    if path.exists():
        for row in read_csv(path):
            _row_step(row, path)


def read_csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def plot_learning_curves(run_dirs: Sequence[Path], out_path: Path, labels: Sequence[str] | None = None) -> Path:
    """Test win rate and test return against env steps, one line per run (reads each run's eval.csv)."""
    import matplotlib  # noqa: PLC0415 - matplotlib only when plotting, Agg backend first

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415 - matplotlib only when plotting, Agg backend first

    fig, (ax_win, ax_return) = plt.subplots(1, 2, figsize=(11, 4))
    for index, run_dir in enumerate(run_dirs):
        rows = read_csv(run_dir / "eval.csv")
        steps = [float(r["env_step"]) for r in rows]
        label = labels[index] if labels else run_dir.name
        ax_win.plot(steps, [float(r["test_win_rate"]) for r in rows], marker=".", label=label)
        ax_return.plot(steps, [float(r["test_return"]) for r in rows], marker=".", label=label)
    ax_win.set(xlabel="env steps", ylabel="test win rate", ylim=(-0.02, 1.02), title="greedy evaluation")
    ax_return.set(xlabel="env steps", ylabel="test return", title="greedy evaluation")
    for ax in (ax_win, ax_return):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    out_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_path, dpi=110)
    plt.close(fig)
    return out_path
