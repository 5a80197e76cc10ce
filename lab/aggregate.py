"""Reading finished runs and summarising them over seeds: median and interquartile range at the fixed budget.

A run's score is the greedy evaluation the trainer makes when the run reaches the scenario's budget.
Learning curves are the evaluations of each seed put on a common step grid (the value of the latest evaluation at
each step), then summarised per step by median and IQR, as the paper's Fig. 6 and 7 draw them.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lab.grid import CompareError, GridSpec, Job, RunSpec, Variant

__all__ = [
    "EVAL_FILE",
    "METRIC_COLUMNS",
    "STEP_COLUMN",
    "WALL_COLUMN",
    "Curve",
    "GridResults",
    "Reach",
    "Stability",
    "Summary",
    "TransferResult",
    "collect",
    "curve_band",
    "reach_summary",
    "read_curve",
    "stability",
    "summarise",
    "time_band",
]

EVAL_FILE = "eval.csv"
"""The trainer's file of greedy evaluations in a run directory (one row per evaluation)."""
STEP_COLUMN = "env_step"
"""Column holding environment steps (summed over worlds)."""
METRIC_COLUMNS = {"win_rate": "test_win_rate", "return": "test_return"}
"""Columns of the greedy evaluations; rows that leave them empty are skipped."""
WALL_COLUMN = "wall_s"
"""Seconds since the run started, at each evaluation (optional: files written before it was logged lack it)."""


@dataclass(frozen=True)
class Curve:
    """The greedy evaluations of one run: steps and the value of each metric there."""

    steps: np.ndarray
    values: dict[str, np.ndarray]
    wall_s: np.ndarray | None = None
    """Seconds since the run started at each evaluation; ``None`` when the file does not record it."""

    def budget_index(self, budget_steps: int) -> int:
        """Index of the evaluation that scores the run at ``budget_steps`` (see ``at_budget``)."""
        past = np.flatnonzero(self.steps >= budget_steps)
        return int(past[0]) if len(past) else len(self.steps) - 1

    def first_reach(self, metric: str, threshold: float, budget_steps: int) -> tuple[int, float | None] | None:
        """Env steps and wall seconds of the first evaluation, up to the one at the budget, with ``metric`` at or
        above ``threshold``; ``None`` if no such evaluation (the run did not get there within the budget)."""
        if not len(self.steps):
            return None
        last = self.budget_index(budget_steps)
        hits = np.flatnonzero(self.values[metric][: last + 1] >= threshold)
        if not len(hits):
            return None
        i = int(hits[0])
        return min(int(self.steps[i]), budget_steps), None if self.wall_s is None else float(self.wall_s[i])

    def wall_at_budget(self, budget_steps: int) -> float | None:
        """Wall seconds at the evaluation that scores the run at ``budget_steps``."""
        if self.wall_s is None or not len(self.steps):
            return None
        return float(self.wall_s[self.budget_index(budget_steps)])

    def at_budget(self, metric: str, budget_steps: int) -> float | None:
        """The evaluation made when the run reached ``budget_steps``, or ``None`` if it never evaluated.

        The trainer stops after the rollout that crosses the budget and evaluates there, so the first evaluation at
        or past the budget is the run's score (it overshoots by less than one rollout); a run cut short is scored by
        its last evaluation before the budget, which the page reports through ``last_eval_step``.
        """
        if not len(self.steps):
            return None
        return float(self.values[metric][self.budget_index(budget_steps)])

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
    walls: list[float] = []
    has_wall = WALL_COLUMN in columns
    for row in rows:
        cells = {m: row.get(col, "") for m, col in METRIC_COLUMNS.items()}
        if any(c in ("", None) for c in cells.values()):
            continue
        steps.append(int(float(row[STEP_COLUMN])))
        for m, c in cells.items():
            values[m].append(float(c))
        if has_wall:
            wall = row.get(WALL_COLUMN) or ""
            walls.append(float(wall) if wall else math.nan)
    order = np.argsort(np.asarray(steps, dtype=np.int64), kind="stable")
    return Curve(
        steps=np.asarray(steps, dtype=np.int64)[order],
        values={m: np.asarray(v, dtype=np.float64)[order] for m, v in values.items()},
        wall_s=np.asarray(walls, dtype=np.float64)[order] if has_wall else None,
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
    return {"steps": grid, **_quartiles(stacked, grid.size)}


def time_band(curves: list[Curve], metric: str, budget_steps: int, points: int = 40) -> dict[str, np.ndarray]:
    """Like ``curve_band`` against wall-clock minutes, each run up to its evaluation at the budget.

    The grid runs to the slowest run's end; a run that has ended drops out, so the right end of the band
    summarises the slower runs only. Runs without recorded wall times are left out.
    """
    timed: list[tuple[np.ndarray, np.ndarray]] = []  # (minutes, values) up to the evaluation at the budget
    for c in curves:
        if c.wall_s is None or not len(c.steps):
            continue
        last = c.budget_index(budget_steps) + 1
        timed.append((c.wall_s[:last] / 60, c.values[metric][:last]))
    ends = [float(minutes[-1]) for minutes, _ in timed if math.isfinite(minutes[-1])]
    grid = np.linspace(0, max(ends) if ends else 1.0, points + 1)[1:]
    stacked = []
    for minutes, values in timed:
        idx = np.searchsorted(minutes, grid, side="right") - 1
        row = np.where(idx >= 0, values[np.clip(idx, 0, None)], np.nan)
        end = float(minutes[-1])
        if math.isfinite(end):
            # the run's last point is its score at the budget, on the grid point nearest its end
            row[grid > end] = np.nan
            row[int(np.argmin(np.abs(grid - end)))] = values[-1]
        stacked.append(row)
    return {"minutes": grid, **_quartiles(stacked, grid.size)}


def _quartiles(rows: list[np.ndarray], size: int) -> dict[str, np.ndarray]:
    if not rows:
        empty = np.full(size, np.nan)
        return {"median": empty, "q25": empty, "q75": empty}
    arr = np.vstack(rows)
    q = np.full((3, size), np.nan)
    with np.errstate(all="ignore"):
        present = ~np.isnan(arr).all(axis=0)
        if present.any():
            q[:, present] = np.nanpercentile(arr[:, present], [25, 50, 75], axis=0)
    return {"median": q[1], "q25": q[0], "q75": q[2]}


@dataclass(frozen=True)
class Reach:
    """How soon runs reached a test score: env steps and minutes over seeds, and how many got there.

    A run that never reached it within the budget counts as the budget (and its wall time there): a lower bound,
    so a quartile at the budget reads "not reached by then"."""

    steps: Summary
    minutes: Summary
    reached: int
    runs: int


def reach_summary(curves: list[Curve], metric: str, threshold: float, budget_steps: int) -> Reach:
    """Steps and minutes to the first evaluation at or above ``threshold``, over runs (censored at the budget)."""
    steps: list[float] = []
    minutes: list[float] = []
    reached = 0
    for c in curves:
        if not len(c.steps):
            continue
        hit = c.first_reach(metric, threshold, budget_steps)
        if hit is not None:
            reached += 1
            steps.append(float(hit[0]))
            wall = hit[1]
        else:
            steps.append(float(budget_steps))
            wall = c.wall_at_budget(budget_steps)
        minutes.append(math.nan if wall is None else wall / 60)
    return Reach(summarise(steps), summarise(minutes), reached, len(steps))


@dataclass(frozen=True)
class Stability:
    """How steady one run's test score was up to its budget: descriptive, it decides nothing.

    A run that reached ``high`` and later evaluated below ``low`` *dropped*; it *recovered* when a later evaluation,
    up to the budget, was back at ``high``. Scores at one evaluation swing by several points, so the page shows
    the mean of the last few evaluations beside the single one that scores the run."""

    final: float
    last_mean: float
    """Mean of the last ``window`` evaluations up to the one at the budget (fewer if the run has fewer)."""
    window: int
    best: float
    best_step: int
    drop: tuple[int, float] | None
    """Step of the first evaluation below ``low`` after the run first reached ``high``, and the lowest value from
    there to the budget; ``None`` when it never fell that far."""
    recovered: bool


def stability(
    curve: Curve, metric: str, budget_steps: int, *, window: int = 5, high: float = 0.8, low: float = 0.2
) -> Stability | None:
    """The run's final and late-mean score, its best, and whether it dropped below ``low`` after reaching ``high``.

    ``None`` for a run without evaluations. Only evaluations up to the one that scores the run at ``budget_steps``
    count, so a 1M table read from a 2M curve sees the first half of it."""
    if not len(curve.steps):
        return None
    if window < 1 or not low < high:
        raise CompareError(f"stability needs window >= 1 and low < high; got window={window}, low={low}, high={high}")
    last = curve.budget_index(budget_steps)
    values = curve.values[metric][: last + 1]
    steps = curve.steps[: last + 1]
    best = int(np.argmax(values))
    drop: tuple[int, float] | None = None
    recovered = False
    reached = np.flatnonzero(values >= high)
    if len(reached):
        below = int(reached[0]) + np.flatnonzero(values[reached[0] :] < low)
        if len(below):
            i = int(below[0])
            drop = (int(steps[i]), float(values[i:].min()))
            recovered = bool((values[i + 1 :] >= high).any())
    return Stability(
        final=float(values[-1]),
        last_mean=float(values[-window:].mean()),
        window=min(window, len(values)),
        best=float(values[best]),
        best_step=int(steps[best]),
        drop=drop,
        recovered=recovered,
    )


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
    commits: dict[str, str] = field(default_factory=dict)
    """job_id -> the git commit its code snapshot came from (``+dirty`` with uncommitted changes), from its marker:
    a campaign's committed markers carry it to clones that lack the snapshot folder."""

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
    commits: dict[str, str] = {}
    for job in jobs:
        if not job.is_complete():
            continue
        marker = _marker(job)
        if isinstance(marker.get("duration_s"), int | float):
            durations[job.job_id] = float(marker["duration_s"])  # type: ignore[arg-type]
        code[job.job_id] = str(marker.get("code", "unrecorded"))
        if isinstance(marker.get("git_commit"), str):
            commits[job.job_id] = str(marker["git_commit"]) + ("+dirty" if marker.get("git_dirty") == "yes" else "")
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
    return GridResults(grid, out, curves, failed, transfer, represent, durations, code, updates, commits)
