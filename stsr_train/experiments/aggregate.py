"""Reading finished runs and summarising them over seeds: median and interquartile range at the fixed budget.

A run's score is the greedy evaluation the trainer makes when the run reaches the scenario's budget.
Learning curves are the evaluations of each seed put on a common step grid (the value of the latest evaluation at
each step), then summarised per step by median and IQR, as the paper's Fig. 6 and 7 draw them.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stsr_train.experiments.grid import CompareError, GridSpec, Job, RunSpec, Variant

__all__ = [
    "EVAL_FILE",
    "METRIC_COLUMNS",
    "STEP_COLUMN",
    "Curve",
    "GridResults",
    "Summary",
    "TransferResult",
    "collect",
    "read_curve",
    "summarise",
]

EVAL_FILE = "eval.csv"
"""The trainer's file of greedy evaluations in a run directory (one row per evaluation)."""
STEP_COLUMN = "env_step"
"""Column holding environment steps (summed over worlds)."""
METRIC_COLUMNS = {"win_rate": "test_win_rate", "return": "test_return"}
"""Columns of the greedy evaluations; rows that leave them empty are skipped."""


@dataclass(frozen=True)
class Curve:
    """The greedy evaluations of one run: steps and the value of each metric there."""

    steps: np.ndarray
    values: dict[str, np.ndarray]

    def at_budget(self, metric: str, budget_steps: int) -> float | None:
        """The evaluation made when the run reached ``budget_steps``, or ``None`` if it never evaluated.

        The trainer stops after the rollout that crosses the budget and evaluates there, so the first evaluation at
        or past the budget is the run's score (it overshoots by less than one rollout); a run cut short is scored by
        its last evaluation before the budget, which the page reports through ``last_eval_step``.
        """
        if not len(self.steps):
            return None
        past = np.flatnonzero(self.steps >= budget_steps)
        index = int(past[0]) if len(past) else len(self.steps) - 1
        return float(self.values[metric][index])

    def last_step(self) -> int:
        return int(self.steps[-1]) if len(self.steps) else 0


def read_curve(run_dir: Path) -> Curve:
    """Parse ``run_dir/eval.csv`` into its evaluation rows; errors name the file and the missing column."""
    path = run_dir / EVAL_FILE
    try:
        with path.open(newline="") as f:
            rows = list(csv.DictReader(f))
    except FileNotFoundError:
        raise CompareError(
            f"{str(path)!r} does not exist; the run has not finished (rerun compare to train it)"
        ) from None
    columns = set(rows[0]) if rows else set()
    needed = {STEP_COLUMN, *METRIC_COLUMNS.values()}
    if rows and not needed <= columns:
        raise CompareError(
            f"{str(path)!r} lacks column(s) {sorted(needed - columns)!r}; it has {sorted(columns)!r}. "
            "compare reads the trainer's eval.csv format"
        )
    steps: list[int] = []
    values: dict[str, list[float]] = {m: [] for m in METRIC_COLUMNS}
    for row in rows:
        cells = {m: row.get(col, "") for m, col in METRIC_COLUMNS.items()}
        if any(c in ("", None) for c in cells.values()):
            continue
        steps.append(int(float(row[STEP_COLUMN])))
        for m, c in cells.items():
            values[m].append(float(c))
    order = np.argsort(np.asarray(steps, dtype=np.int64), kind="stable")
    return Curve(
        steps=np.asarray(steps, dtype=np.int64)[order],
        values={m: np.asarray(v, dtype=np.float64)[order] for m, v in values.items()},
    )


@dataclass(frozen=True)
class Summary:
    """Median and interquartile range over seeds; ``n`` is how many seeds had a value."""

    median: float
    q25: float
    q75: float
    n: int

    def fmt(self, percent: bool) -> str:
        if self.n == 0:
            return "not run"
        if percent:
            return f"{100 * self.median:.0f} [{100 * self.q25:.0f}, {100 * self.q75:.0f}]"
        return f"{self.median:.2f} [{self.q25:.2f}, {self.q75:.2f}]"


def summarise(values: list[float]) -> Summary:
    """Median and IQR (numpy's linear interpolation between order statistics) of the finite values."""
    finite = [v for v in values if math.isfinite(v)]
    if not finite:
        return Summary(math.nan, math.nan, math.nan, 0)
    q25, median, q75 = np.percentile(np.asarray(finite), [25, 50, 75])
    return Summary(float(median), float(q25), float(q75), len(finite))


def curve_band(curves: list[Curve], metric: str, budget_steps: int, points: int = 40) -> dict[str, np.ndarray]:
    """Median and IQR across runs on a common step grid; each run holds its latest evaluation at each step."""
    grid = np.linspace(0, budget_steps, points + 1)[1:]
    stacked = []
    for c in curves:
        if not len(c.steps):
            continue
        idx = np.searchsorted(c.steps, grid, side="right") - 1
        row = np.where(idx >= 0, c.values[metric][np.clip(idx, 0, None)], np.nan)
        row[grid > c.last_step()] = np.nan
        # The final evaluation lands a little past the budget (the rollout that crosses it); the curve ends on it,
        # so that its last point is the score the tables give.
        final = c.at_budget(metric, budget_steps)
        if c.last_step() >= budget_steps and final is not None:
            row[-1] = final
        stacked.append(row)
    if not stacked:
        empty = np.full(grid.shape, np.nan)
        return {"steps": grid, "median": empty, "q25": empty, "q75": empty}
    arr = np.vstack(stacked)
    with np.errstate(all="ignore"):
        present = ~np.isnan(arr).all(axis=0)
        q = np.full((3, grid.size), np.nan)
        if present.any():
            q[:, present] = np.nanpercentile(arr[:, present], [25, 50, 75], axis=0)
    return {"steps": grid, "median": q[1], "q25": q[0], "q75": q[2]}


@dataclass(frozen=True)
class TransferResult:
    """One zero-shot evaluation of a trained run on a larger scenario."""

    run: RunSpec
    target: str
    win_rate: float
    mean_return: float
    episodes: int


@dataclass
class GridResults:
    """Everything the results page needs, read from an output folder."""

    grid: GridSpec
    out: Path
    curves: dict[str, Curve]
    """run_id -> curve, for runs that completed."""
    failed: dict[str, str]
    """job_id -> reason, for jobs that ran and failed (from the grid status file)."""
    transfer: list[TransferResult]
    represent: dict[str, dict[str, object]]
    """run_id -> the represent job's JSON (separation numbers) and its PNG path under ``represent_png``."""
    durations_s: dict[str, float]
    """job_id -> wall seconds of the job, from its completion marker."""
    code: dict[str, str]
    """job_id -> digest of the frozen code the job ran (``working tree`` for live code), from its marker."""
    updates: dict[str, int]
    """run_id -> learner updates the run made (the trainer's final_eval.json), where recorded."""

    def score(self, run: RunSpec) -> float | None:
        curve = self.curves.get(run.run_id)
        if curve is None:
            return None
        return curve.at_budget(run.scenario.metric, run.scenario.budget_steps)

    def summary(
        self, scenario: str, variant: Variant, metric: str | None = None, budget_steps: int | None = None
    ) -> Summary:
        """Over seeds, at ``budget_steps`` (default: the scenario's budget; a section may score earlier)."""
        spec = self.grid.scenarios[scenario]
        m = metric if metric is not None else spec.metric
        budget = budget_steps if budget_steps is not None else spec.budget_steps
        values = []
        for seed in self.grid.seeds:
            curve = self.curves.get(RunSpec(spec, variant, seed).run_id)
            if curve is not None:
                v = curve.at_budget(m, budget)
                if v is not None:
                    values.append(v)
        return summarise(values)

    def seed_curves(self, scenario: str, variant: Variant) -> list[Curve]:
        spec = self.grid.scenarios[scenario]
        return [
            c for seed in self.grid.seeds if (c := self.curves.get(RunSpec(spec, variant, seed).run_id)) is not None
        ]


def _marker(job: Job) -> dict[str, object]:
    try:
        data = json.loads(job.result_marker.read_text())
    except (FileNotFoundError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def collect(grid: GridSpec, out: Path, jobs: list[Job]) -> GridResults:
    """Read every completed job of ``grid``; incomplete ones are simply absent.

    A job's results are read where ``Job.result_dir`` says: its directory under ``out``, or, in a campaign, its
    committed artefact folder (so a fresh clone without ``runs/`` still has every finished run).
    """
    curves: dict[str, Curve] = {}
    updates: dict[str, int] = {}
    for job in jobs:
        if job.kind != "train" or job.run is None or not job.is_complete():
            continue
        curves[job.run.run_id] = read_curve(job.result_dir)
        summary_path = job.result_dir / "final_eval.json"
        if summary_path.is_file():
            made = json.loads(summary_path.read_text()).get("updates")
            if isinstance(made, int):
                updates[job.run.run_id] = made
    failed: dict[str, str] = {}
    status_path = out / "grid_status.json"
    if status_path.is_file():
        status = json.loads(status_path.read_text())
        for job_id, result in status.get("results", {}).items():
            if result.get("status") in ("failed", "skipped"):
                failed[job_id] = str(result.get("message", ""))
    transfer: list[TransferResult] = []
    represent: dict[str, dict[str, object]] = {}
    durations: dict[str, float] = {}
    code: dict[str, str] = {}
    for job in jobs:
        if not job.is_complete():
            continue
        marker = _marker(job)
        if isinstance(marker.get("duration_s"), int | float):
            durations[job.job_id] = float(marker["duration_s"])  # type: ignore[arg-type]
        code[job.job_id] = str(marker.get("code", "unrecorded"))
        failed.pop(job.job_id, None)
        if job.kind == "transfer" and job.run is not None:
            data = json.loads(job.result_path(job.outputs[0]).read_text())
            transfer.append(
                TransferResult(
                    run=job.run,
                    target=job.meta["target"],
                    win_rate=float(data["win_rate"]),
                    mean_return=float(data["mean_return"]),
                    episodes=int(data["episodes"]),
                )
            )
        elif job.kind == "represent" and job.run is not None:
            info: dict[str, object] = json.loads(job.result_path(job.outputs[1]).read_text())
            info["represent_png"] = str(job.result_path(job.outputs[0]))
            represent[job.run.run_id] = info
    return GridResults(grid, out, curves, failed, transfer, represent, durations, code, updates)
