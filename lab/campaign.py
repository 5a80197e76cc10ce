"""A campaign: a grid whose finished jobs keep their compact artefacts in git, so that it continues on any machine.

A run of a campaign trains in its scratch directory under ``runs/`` (git-ignored: checkpoints, replay, logs). When it
finishes, the runner stores what the results need beside the campaign file (``lab.artefacts``)::

    experiments/campaigns/<name>/runs/<scenario>/<variant>/seed<k>/
        config.json  eval.csv  final_eval.json  metrics_summary.csv  COMPLETE.json

``COMPLETE.json`` comes last and says the artefacts are whole; it records the code commit the run ran on (``git
rev-parse HEAD`` and whether the packages differed from it), the wall time and the env steps. A job is complete when
that file exists, so a fresh clone sees what is done from the committed files alone, and a run cut off mid-way
(no artefacts) is trained again from scratch. ``commit_artefacts`` commits one job's folder and nothing else.
``campaign_status`` counts done / running / left per block, with an ETA from the measured env steps/s of finished runs.
"""

from __future__ import annotations

import csv
import json
import math
import os
import socket
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lab.aggregate import read_curve
from lab.artefacts import commit
from lab.grid import CompareError, GridSpec, Job
from stsr_train.config import TrainConfig, fields_of_class, flat_config

__all__ = [
    "PER_RUN_KEYS",
    "RUNNING_FILE",
    "BlockStatus",
    "CampaignStatus",
    "campaign_status",
    "check_hyperparameters",
    "commit_artefacts",
    "eta_seconds",
    "flat_hyperparameters",
    "format_status",
    "job_estimates",
    "mark_running",
    "plan_within",
    "running_here",
    "steps_per_second",
]

RUNNING_FILE = "RUNNING.json"
"""Written into a job's scratch directory while its process runs (host and driver pid); removed when it ends."""
PER_RUN_KEYS = fields_of_class("identity")
"""Config keys that say which run it is (and where it writes), not how it learns (the identity fields of
stsr_train/config.py); the rest is declared."""


def commit_artefacts(job: Job, campaign: str) -> str:
    """Commit the job's artefact folder, and only it, as ``campaign NAME: RUN done``; what happened, in words."""
    if job.artefact_dir is None:
        raise CompareError(f"job {job.job_id!r} is not part of a campaign; there is nothing to commit")
    run_id = job.job_id.split(":", 1)[1] if job.kind == "train" else job.job_id
    return commit(job.artefact_dir, f"campaign {campaign}: {run_id} done")


# ----- who is running what -----
def mark_running(job: Job) -> Path:
    """Write ``RUNNING.json`` (this host, this driver's pid, the start time) into the job's scratch directory."""
    path = job.directory / RUNNING_FILE
    info = {"host": socket.gethostname(), "pid": os.getpid(), "started": time.strftime("%Y-%m-%dT%H:%M:%S")}
    path.write_text(json.dumps(info) + "\n")
    return path


def running_here(job: Job) -> bool:
    """Whether a live process on this host runs the job (a stale ``RUNNING.json`` of a killed driver is not)."""
    try:
        info = json.loads((job.directory / RUNNING_FILE).read_text())
        pid = int(info["pid"])
    except (FileNotFoundError, ValueError, KeyError, TypeError):
        return False
    if info.get("host") != socket.gethostname():
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def progress(run_dir: Path) -> tuple[int, float]:
    """(env step, wall seconds) of the last metrics.csv row of a run in progress ((0, 0.0) when it has none yet)."""
    try:
        with (run_dir / "metrics.csv").open(newline="") as f:
            rows = list(csv.DictReader(f))
    except FileNotFoundError:
        return 0, 0.0
    if not rows:
        return 0, 0.0
    try:
        step = int(float(rows[-1]["env_step"]))
    except (KeyError, ValueError):
        return 0, 0.0
    try:
        return step, float(rows[-1].get("wall_s") or 0.0)
    except ValueError:
        return step, 0.0


# ----- ETA -----
def eta_seconds(
    finished: Sequence[tuple[str, str, float, float]],
    left: Sequence[tuple[str, str, float]],
    workers: int,
    running: Sequence[tuple[str, str, float, float]] = (),
) -> float | None:
    """Seconds until the ``left`` runs are done on ``workers`` parallel workers; ``None`` before any run has a rate.

    ``finished``: (scenario, variant, env steps, wall seconds) of finished runs; ``running``: the same, so far, of
    runs in progress; ``left``: (scenario, variant, env steps still to train). Each left run goes at the steps/s
    measured on the same scenario and variant (finished runs, else running ones), else on the same scenario (the
    same order), else over every finished run, else every running one. Rates are summed steps over summed seconds,
    so long runs weigh more. A running run's rate is its early one: on maps whose episodes lengthen as the policy
    learns (fewer updates per env step), the whole run goes faster than its start.
    """
    if workers < 1:
        raise CompareError(f"workers={workers!r}; give at least 1")
    total = 0.0
    for scenario, variant, steps in left:
        rate = steps_per_second(finished, scenario, variant, running)
        if rate is None:
            return None
        total += steps / rate
    return total / workers


def steps_per_second(
    finished: Sequence[tuple[str, str, float, float]],
    scenario: str,
    variant: str,
    running: Sequence[tuple[str, str, float, float]] = (),
) -> float | None:
    """The rate a run of ``scenario`` and ``variant`` is expected to go at (the ETA's one rule, see `eta_seconds`):
    that of the finished runs of the same scenario and variant, else of the running ones, else the same over the
    scenario, else over everything; ``None`` before any run has a rate."""

    def rate(runs: Sequence[tuple[str, str, float, float]], scen: str | None, var: str | None) -> float | None:
        chosen = [f for f in runs if f[3] > 0 and scen in (None, f[0]) and var in (None, f[1])]
        seconds = sum(f[3] for f in chosen)
        return sum(f[2] for f in chosen) / seconds if seconds > 0 else None

    return (
        rate(finished, scenario, variant)
        or rate(running, scenario, variant)
        or rate(finished, scenario, None)
        or rate(running, scenario, None)
        or rate(finished, None, None)
        or rate(running, None, None)
    )


def job_estimates(jobs: Sequence[Job]) -> dict[str, float]:
    """Expected seconds of each training job not complete yet, the jobs that follow it included (its transfer and
    representation jobs run on the same machine right after it), for ``compare --finish-by-min``.

    A run is expected to take what its finished peers took to reach its budget: the wall clock of their evaluation
    at that budget (read from their eval.csv; a 1M ablation with no finished 1M peer is timed by the first half of a
    2M run, where short early episodes make steps dearer), plus their process overhead; the slowest of the finished
    runs of the same scenario and variant, else the same scenario, method and budget (another ablation of the same
    table), else the same scenario and method, else the same scenario: the same code ran 2x slower on
    some days of a shared machine, and a run cut at a session's end is lost whole. A following job takes the mean of
    the finished jobs of its kind (nothing when none has finished). A run with no finished peer has no estimate.
    """
    peers: list[tuple[Job, float, float]] = []  # (finished train job, its env steps, its job seconds)
    kind_seconds: dict[str, list[float]] = {}
    for job in jobs:
        if not job.is_complete():
            continue
        marker = _marker(job)
        steps, seconds = marker.get("env_steps"), marker.get("duration_s")
        if not isinstance(seconds, int | float) or seconds <= 0:
            continue
        if job.kind == "train" and job.run is not None and isinstance(steps, int) and steps > 0:
            peers.append((job, float(steps), float(seconds)))
        elif job.kind != "train":
            kind_seconds.setdefault(job.kind, []).append(float(seconds))

    def seconds_to(peer: tuple[Job, float, float], budget: int) -> float:
        job, steps, seconds = peer
        try:
            curve = read_curve(job.result_dir)
        except CompareError:
            curve = None
        wall_end = None if curve is None else curve.wall_at_budget(curve.last_step())
        if curve is None or wall_end is None or curve.last_step() < budget or not math.isfinite(wall_end):
            return seconds * budget / steps
        wall = curve.wall_at_budget(budget)
        if wall is None or not math.isfinite(wall):
            return seconds * budget / steps
        return wall + max(0.0, seconds - wall_end)

    estimates: dict[str, float] = {}
    for job in jobs:
        if job.kind != "train" or job.run is None or job.is_complete():
            continue
        run = job.run
        same_map = [
            (p, p[0].run) for p in peers if p[0].run is not None and p[0].run.scenario.name == run.scenario.name
        ]
        budget = run.scenario.budget_steps
        same_method = [(p, r) for p, r in same_map if r.variant.method == run.variant.method]
        chosen = (
            [p for p, r in same_map if r.variant == run.variant]
            or [p for p, r in same_method if r.scenario.budget_steps == budget]
            or [p for p, _ in same_method]
            or [p for p, _ in same_map]
        )
        if not chosen:
            continue
        train_s = max(seconds_to(p, budget) for p in chosen)
        after = [j for j in jobs if j.requires == (job.job_id,) and not j.is_complete() and j.kind in kind_seconds]
        estimates[job.job_id] = train_s + sum(sum(kind_seconds[j.kind]) / len(kind_seconds[j.kind]) for j in after)
    return estimates


def plan_within(
    jobs: Sequence[Job], estimates_s: dict[str, float], workers: int, finish_by_s: float
) -> list[tuple[str, float, float]]:
    """(job id, expected start, expected end) in seconds from launch of the training runs ``compare --finish-by-min``
    would start, in the order it tries them: each goes to the worker free first, and is left out when it has no
    estimate or would end after ``finish_by_s``; runs in progress here are left out. A plan from estimates; the run
    itself decides on the real clock."""
    if workers < 1:
        raise CompareError(f"workers={workers!r}; give at least 1")
    free = [0.0] * workers
    plan = []
    for job in jobs:
        if job.kind != "train" or job.is_complete() or running_here(job):
            continue
        if (estimate := estimates_s.get(job.job_id)) is None:
            continue
        k = min(range(workers), key=free.__getitem__)
        if free[k] + estimate <= finish_by_s:
            plan.append((job.job_id, free[k], free[k] + estimate))
            free[k] += estimate
    return plan


@dataclass(frozen=True)
class BlockStatus:
    """Training runs of one scope block, and its post-training jobs, by state."""

    name: str
    title: str
    done: tuple[str, ...]
    running: tuple[str, ...]
    left: tuple[str, ...]


@dataclass(frozen=True)
class CampaignStatus:
    name: str
    blocks: tuple[BlockStatus, ...]
    eta_s: float | None
    workers: int
    env_steps_per_s: dict[str, float]
    """Measured env steps/s of finished runs per scenario (job duration, process start and evaluations included)."""
    running_steps_per_s: dict[str, float] = field(default_factory=dict)
    """The same for runs in progress, so far (their metrics.csv's last env step over its wall seconds)."""


def _marker(job: Job) -> dict[str, Any]:
    try:
        data = json.loads(job.result_marker.read_text())
    except (FileNotFoundError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def campaign_status(grid: GridSpec, jobs: Sequence[Job], workers: int = 2) -> CampaignStatus:
    """Done (artefacts stored), running (a live process here) and left, per block, and the ETA of what is left."""
    if grid.campaign is None:
        raise CompareError(f"grid {grid.name!r} is not a campaign (its file has no 'campaign' object)")
    finished: list[tuple[str, str, float, float]] = []
    in_progress: list[tuple[str, str, float, float]] = []
    left: list[tuple[str, str, float]] = []
    state: dict[str, str] = {}
    for job in jobs:
        if job.is_complete():
            state[job.job_id] = "done"
            marker = _marker(job)
            steps, seconds = marker.get("env_steps"), marker.get("duration_s")
            timed = isinstance(steps, int) and isinstance(seconds, int | float)
            if job.run is not None and job.kind == "train" and timed and steps is not None and seconds is not None:
                finished.append((job.run.scenario.name, job.run.variant.name, float(steps), float(seconds)))
            continue
        running = running_here(job)
        state[job.job_id] = "running" if running else "left"
        if job.kind == "train" and job.run is not None:
            # A running run counts what it has left; an interrupted one starts again from zero.
            step, wall_s = progress(job.directory) if running else (0, 0.0)
            remaining = job.run.scenario.budget_steps - step
            left.append((job.run.scenario.name, job.run.variant.name, float(max(0, remaining))))
            if step > 0 and wall_s > 0:
                in_progress.append((job.run.scenario.name, job.run.variant.name, float(step), wall_s))
    section_of = {s.name: s for s in grid.sections}
    claimed: set[str] = set()
    blocks = []
    for block in grid.campaign.blocks:
        ids = []
        for name in block.sections:
            if name in section_of:
                section = section_of[name]
                ids += [
                    j.job_id
                    for j in jobs
                    if j.kind == "train"
                    and j.run is not None
                    and j.run.scenario.name in section.scenarios
                    and j.run.variant in section.variants
                ]
            else:
                ids += [j.job_id for j in jobs if j.kind == name]
        ids = [i for i in dict.fromkeys(ids) if i not in claimed]
        claimed.update(ids)
        blocks.append(
            BlockStatus(
                name=block.name,
                title=block.title,
                done=tuple(i for i in ids if state[i] == "done"),
                running=tuple(i for i in ids if state[i] == "running"),
                left=tuple(i for i in ids if state[i] == "left"),
            )
        )
    return CampaignStatus(
        grid.name,
        tuple(blocks),
        eta_seconds(finished, left, workers, in_progress),
        workers,
        _per_scenario(finished),
        _per_scenario(in_progress),
    )


def _per_scenario(runs: Sequence[tuple[str, str, float, float]]) -> dict[str, float]:
    """Summed env steps over summed seconds per scenario."""
    rates: dict[str, list[tuple[float, float]]] = {}
    for scenario, _, steps, seconds in runs:
        rates.setdefault(scenario, []).append((steps, seconds))
    return {s: sum(a for a, _ in v) / sum(b for _, b in v) for s, v in rates.items() if sum(b for _, b in v) > 0}


def _hours(seconds: float) -> str:
    if seconds < 60:
        return f"{seconds:.0f} s"
    return f"{seconds / 3600:.1f} h" if seconds >= 3600 else f"{seconds / 60:.0f} min"


def format_status(status: CampaignStatus) -> str:
    """The status as lines: per block done / running / left, what runs now, the measured rates and the ETA."""
    lines = [f"campaign {status.name}"]
    for block in status.blocks:
        total = len(block.done) + len(block.running) + len(block.left)
        lines.append(
            f"  block {block.name} ({block.title}): {len(block.done)}/{total} done, "
            f"{len(block.running)} running, {len(block.left)} left"
        )
        lines += [f"    running: {job_id}" for job_id in block.running]
    done = sum(len(b.done) for b in status.blocks)
    running = sum(len(b.running) for b in status.blocks)
    left = sum(len(b.left) for b in status.blocks)
    lines.append(f"total: {done} done, {running} running, {left} left")
    for scenario, rate in sorted(status.env_steps_per_s.items()):
        lines.append(f"  measured: {scenario} {rate:,.0f} env steps/s per run")
    for scenario, rate in sorted(status.running_steps_per_s.items()):
        lines.append(f"  so far (runs in progress): {scenario} {rate:,.0f} env steps/s per run")
    if left + running == 0:
        lines.append("ETA: nothing left")
    elif status.eta_s is None:
        lines.append("ETA: unknown until a training run has logged its progress")
    else:
        lines.append(f"ETA: {_hours(status.eta_s)} on {status.workers} workers (post-training jobs not counted)")
    return "\n".join(lines)


# ----- the declared hyperparameters -----
def flat_hyperparameters(config: TrainConfig) -> dict[str, Any]:
    """The config as dotted keys (``learner.lr``), without ``PER_RUN_KEYS``: what the declaration fixes."""
    return {key: value for key, value in flat_config(config).items() if key not in PER_RUN_KEYS}


def _same(declared: Any, resolved: Any) -> bool:
    if isinstance(declared, float) or isinstance(resolved, float):
        return (
            isinstance(declared, int | float)
            and isinstance(resolved, int | float)
            and math.isclose(declared, resolved, rel_tol=1e-12)
        )
    return bool(declared == resolved)


def check_hyperparameters(grid: GridSpec, jobs: Sequence[Job]) -> None:
    """Refuse a campaign whose runs would not train with the declared hyperparameters.

    Each training job carries the configuration it will train with (``lab.grid.train_config``: the trainer's own
    reading of the grid's fields and flags). A changed trainer default, a preset or a per-scenario flag that the
    declaration does not list is named with both values.
    """
    if grid.campaign is None:
        return
    declared = grid.campaign.hyperparameters
    for job in jobs:
        if job.kind != "train" or job.config is None:
            continue
        resolved = flat_hyperparameters(job.config)
        missing = sorted(set(resolved) - set(declared))
        extra = sorted(set(declared) - set(resolved))
        if missing or extra:
            raise CompareError(
                f"campaign {grid.name!r}: the declared hyperparameters lack {missing!r} and name unknown {extra!r}; "
                "the trainer's configuration changed since the declaration. Record the change and its reason in "
                "the campaign README's change log, then update 'hyperparameters'"
            )
        for key, value in resolved.items():
            if not _same(declared[key], value):
                raise CompareError(
                    f"campaign {grid.name!r}: {job.job_id} would train with {key}={value!r}, the declaration fixes "
                    f"{declared[key]!r}. Either pass the declared value in the scenario's train_args, or record the "
                    "change and its reason in the campaign README's change log and update 'hyperparameters'"
                )
