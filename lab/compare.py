"""``python -m stsr_train compare``: run a grid of (scenario, method or ablation, seed), aggregate it, write the page.

Two ways to say what to run::

    # a grid file with fixed budgets per scenario, tables, transfer and representation jobs
    python -m stsr_train compare --grid experiments/paper_grid.json --report docs/RESULTS.md

    # an ad-hoc grid: every scenario x method x seed, one budget (or each scenario's trainer preset)
    python -m stsr_train compare --scenarios 3s5z MMM2 --methods stsr qmix --seeds 0 1 2 --budget-steps 200000

Each job (its task as data: a run's whole `TrainConfig`, see lab/tasks.py) runs in its own worker process, on a
local pool of ``os.cpu_count()`` workers or, with ``--ray ADDRESS`` (``--ray local`` for a local instance), as Ray
tasks. A run whose directory holds
``COMPLETE.json`` is never rerun, so rerunning the same command resumes a grid; an interrupted run resumes from its
own checkpoint. Runs import a copy of the project's packages frozen when the grid starts (``<out>/code/<digest>``), so
edits to the working tree during a sweep do not leak into it. Every invocation is appended to ``<out>/commands.txt``,
and the results page quotes that file.

A grid file with a ``campaign`` object (``experiments/campaigns/<name>/campaign.json``) is a campaign: each finished
job's compact artefacts are kept beside that file (``<folder>/runs/<scenario>/<variant>/seed<k>/``), completion is
read from them (so a fresh clone continues where another machine stopped), a run cut off mid-way is trained again
from scratch, and ``--commit-results`` commits each job's folder as it finishes::

    python -m stsr_train compare --grid experiments/campaigns/paper_2m/campaign.json --commit-results
    python -m stsr_train compare --grid experiments/campaigns/paper_2m/campaign.json --status
"""

from __future__ import annotations

import shlex
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from lab.aggregate import collect
from lab.campaign import (
    campaign_status,
    check_hyperparameters,
    commit_artefacts,
    format_status,
    job_estimates,
    plan_within,
)
from lab.code_snapshot import freeze_code
from lab.errors import CompareError
from lab.execution import PROJECT_ROOT, LocalBackend, RayBackend, run_jobs
from lab.grid import GridSpec, Job, expand_jobs, load_grid
from lab.grid_select import adhoc_grid, select_runs, select_sections
from lab.results_page import write_results_page
from stsr_train.cli._dataclass_args import Subcommand, invocation

__all__ = ["COMMAND", "CompareArgs"]


@dataclass
class CompareArgs:
    # what to run: a grid file, or scenarios x methods x seeds
    grid: list[Path] | None = None
    """Grid files with per-scenario budgets, e.g. experiments/paper_grid.json; several run/report together."""
    sections: list[str] | None = None
    """Only these sections of the grid file; default: all."""
    scenarios: list[str] | None = None
    """Scenario names or external envs 'package.module:factory' (an ad-hoc grid)."""
    methods: list[str] | None = None
    """Methods or ablations: stsr qmix vdn iql independent stsr-no-re ... (an ad-hoc grid)."""
    seeds: list[int] | None = None
    """Seeds of an ad-hoc grid; default: 0 1 2."""
    budget_steps: int | None = None
    """Env steps per run; without it each scenario's trainer preset budget is used (ad-hoc grids)."""
    eval_interval_steps: int | None = None
    """Steps between greedy evaluations (ad-hoc grids)."""
    eval_episodes: int | None = None
    """Greedy episodes per evaluation (ad-hoc grids)."""
    name: str = "compare"
    """Name of an ad-hoc grid."""
    # how to run
    out: Path | None = None
    """Output folder; default: runs/compare/<grid name>; with several grids, their parent."""
    workers: int | None = None
    """Local worker processes; default: os.cpu_count(), for a campaign 2 (its protocol: two runs at a time)."""
    ray: str | None = None
    """Run as Ray tasks: 'local' starts a local instance, else an address HOST:PORT."""
    job_timeout: float | None = None
    """Seconds after which one run is killed and counted as failed."""
    live_code: bool = False
    """Run the working tree's code as it is when each run starts, instead of a copy frozen at grid start."""
    only: list[str] | None = None
    """Run only the training runs whose id matches one of these shell patterns ('3s5z/*/seed1', 'MMM2/stsr/*'),
    with the transfer and representation jobs on them; the rest is left for a later invocation (a campaign's blocks
    still say what comes first)."""
    start_deadline_min: float | None = None
    """Start no job later than this many minutes after launch (over all grids); jobs not started are listed. A
    transfer or representation job whose runs have all started by then still runs once they finish."""
    finish_by_min: float | None = None
    """For a campaign: start a training run only if it is expected to end, with the transfer and representation jobs
    that follow it, within this many minutes of launch (timed by the slowest finished run of the same map and line,
    else map, method and budget, else map and method, else map, at its budget); runs that would not fit, or have no
    finished peer, are listed as not started. With --status: print what it would start."""
    run: bool = True
    """Run the jobs not complete yet; --no-run only aggregates what is complete."""
    dry_run: bool = False
    """Print the jobs and their commands, run nothing."""
    status: bool = False
    """For a campaign: print done / running / left per scope block and an ETA, run nothing."""
    commit_results: bool = False
    """For a campaign: git-commit each finished job's artefact folder (only that folder) as soon as it is stored."""
    report_every: float = 30.0
    """Seconds between progress lines."""
    # results
    report: Path | None = None
    """Write the results page here, e.g. docs/RESULTS.md."""
    reading: Path | None = None
    """Hand-written reading quoted on the page; default: <grid file stem>_reading.md."""
    invocation: tuple[str, ...] = invocation()


def _resolve_grids(args: CompareArgs) -> list[GridSpec]:
    if args.grid:
        if args.scenarios or args.methods or args.budget_steps is not None:
            raise CompareError("give either --grid FILE or --scenarios/--methods/--budget-steps, not both")
        grids = [load_grid(path) for path in args.grid]
        if args.seeds:
            raise CompareError(f"--seeds {args.seeds!r} with --grid: a grid file fixes its own seeds")
        names = [g.name for g in grids]
        if len(set(names)) != len(names):
            raise CompareError(f"grid names {names!r} repeat; each grid needs its own name (its output folder)")
        return [select_sections(g, args.sections) if args.sections else g for g in grids]
    if not args.scenarios or not args.methods:
        raise CompareError("say what to run: --grid FILE, or --scenarios ... --methods ... [--seeds ...]")
    return [
        adhoc_grid(
            args.name,
            scenarios=args.scenarios,
            methods=args.methods,
            seeds=args.seeds or [0, 1, 2],
            budget_steps=args.budget_steps,
            eval_interval_steps=args.eval_interval_steps,
            eval_episodes=args.eval_episodes,
        )
    ]


def _command_line(argv: Sequence[str]) -> str:
    return shlex.join(["python", "-m", "stsr_train", "compare", *argv])


def _recorded_commands(out: Path) -> list[str]:
    path = out / "commands.txt"
    return path.read_text().splitlines() if path.is_file() else []


def _record_command(out: Path, argv: Sequence[str]) -> list[str]:
    """Append this invocation to ``<out>/commands.txt`` and return every distinct command so far, in order."""
    out.mkdir(parents=True, exist_ok=True)
    line = _command_line(argv)
    previous = _recorded_commands(out)
    if line not in previous:
        previous.append(line)
        (out / "commands.txt").write_text("\n".join(previous) + "\n")
    return previous


def _print_jobs(jobs: Sequence[Job]) -> None:
    for job in jobs:
        state = "complete" if job.is_complete() else "to run"
        needs = f" (after {', '.join(job.requires)})" if job.requires else ""
        print(f"{job.job_id} [{state}]{needs}\n    {job.task.describe()}")


def _out_folder(args: CompareArgs, grid: GridSpec, several: bool) -> Path:
    """``--out`` itself for one grid, ``--out/<name>`` for several; default ``runs/compare/<name>``."""
    base: Path | None = args.out
    if base is None:
        return (Path("runs") / "compare" / grid.name).resolve()
    return (base / grid.name if several else base).resolve()


CAMPAIGN_WORKERS = 2
"""A campaign runs two at a time by default, one thread each: the machine its wall-clock curves were declared on."""


def _check_campaign_flags(args: CompareArgs, grids: Sequence[GridSpec]) -> None:
    plain = [g.name for g in grids if g.campaign is None]
    if args.finish_by_min is not None and not args.finish_by_min > 0:
        raise CompareError(f"--finish-by-min {args.finish_by_min!r}: give a positive number of minutes")
    flags = (
        ("--status", args.status),
        ("--commit-results", args.commit_results),
        ("--finish-by-min", args.finish_by_min is not None),
    )
    for flag, given in flags:
        if given and plain:
            raise CompareError(
                f"{flag} applies to campaigns; grid(s) {plain!r} have no 'campaign' object "
                "(see experiments/campaigns/paper_2m/campaign.json)"
            )


def _on_done(grid: GridSpec, commit: bool) -> Callable[[Job], None] | None:
    if grid.campaign is None or not commit:
        return None

    def commit_job(job: Job) -> None:
        print(f"[compare] {job.job_id}: {commit_artefacts(job, grid.name)}", file=sys.stderr)

    return commit_job


def _format_plan(jobs: Sequence[Job], only: Sequence[str] | None, workers: int, finish_by_min: float) -> str:
    """What ``--finish-by-min`` would start (of the ``--only`` runs, if given), from the estimates."""
    estimates = job_estimates(jobs)  # from every finished run, whatever --only selects
    if only is not None:
        jobs = select_runs(jobs, only)
    plan = plan_within(jobs, estimates, workers, 60 * finish_by_min)
    lines = [f"--finish-by-min {finish_by_min:g} on {workers} workers would start {len(plan)} run(s):"]
    lines += [f"  {job_id}: expected {start / 60:.0f}-{end / 60:.0f} min" for job_id, start, end in plan]
    unmeasured = [j.job_id for j in jobs if j.kind == "train" and not j.is_complete() and j.job_id not in estimates]
    if unmeasured:
        lines.append(f"  no measured speed (not started under this flag): {', '.join(unmeasured)}")
    return "\n".join(lines)


def compare(args: CompareArgs) -> int:
    args_list = list(args.invocation)
    failed = 0
    try:
        grids = _resolve_grids(args)
        _check_campaign_flags(args, grids)
        planned = [(grid, _out_folder(args, grid, len(grids) > 1)) for grid in grids]
        expanded = [(grid, out, expand_jobs(grid, out)) for grid, out in planned]
        if args.dry_run:
            for _, _, jobs in expanded:
                _print_jobs(jobs)
            return 0
        if args.status:
            for grid, _, jobs in expanded:
                n_workers = args.workers or CAMPAIGN_WORKERS
                print(format_status(campaign_status(grid, jobs, n_workers)))
                if args.finish_by_min is not None:
                    print(_format_plan(jobs, args.only, n_workers, args.finish_by_min))
            return 0
        if args.run:
            for grid, _, jobs in expanded:
                check_hyperparameters(grid, jobs)
        # <out>/commands.txt keeps the invocations that ran jobs; a report-only invocation is quoted, not recorded.
        commands: list[str] = []
        for _, out, _ in expanded:
            recorded = _record_command(out, args_list) if args.run else _recorded_commands(out)
            commands += [c for c in recorded if c not in commands]
        this = _command_line(args_list)
        if this not in commands:
            commands.append(this)
        if args.only is not None:
            if len(expanded) != 1:
                raise CompareError(f"--only {args.only!r} applies to one grid at a time; {len(expanded)} were given")
            selected = select_runs(expanded[0][2], args.only)
        if args.run:
            launched = time.monotonic()
            deadline = None if args.start_deadline_min is None else launched + 60 * args.start_deadline_min
            finish_by = None if args.finish_by_min is None else launched + 60 * args.finish_by_min
            for grid, out, jobs in expanded:
                code = None if args.live_code else freeze_code(PROJECT_ROOT, out)
                if code is not None:
                    print(f"[compare] grid {grid.name!r}: runs import the code frozen in {code.path}", file=sys.stderr)
                workers = args.workers
                if workers is None and grid.campaign is not None:
                    workers = CAMPAIGN_WORKERS
                backend = (
                    RayBackend(args.ray, num_cpus=workers, timeout_s=args.job_timeout, code=code)
                    if args.ray is not None
                    else LocalBackend(workers, timeout_s=args.job_timeout, code=code)
                )
                progress = run_jobs(
                    jobs if args.only is None else selected,
                    backend,
                    status_path=out / "grid_status.json",
                    report_every_s=args.report_every,
                    start_deadline_s=None if deadline is None else max(0.0, deadline - time.monotonic()),
                    finish_by_s=None if finish_by is None else max(0.0, finish_by - time.monotonic()),
                    estimates_s=job_estimates(jobs) if finish_by is not None else None,
                    on_done=_on_done(grid, args.commit_results),
                )
                failed += progress.counts()["failed"] + progress.counts()["skipped"]
        if args.report is not None:
            reading = args.reading
            first = grids[0].source
            if reading is None and first is not None:
                reading = first.with_name(first.stem + "_reading.md")
            collected = [(collect(grid, out, jobs), jobs) for grid, out, jobs in expanded]
            page = write_results_page(collected, args.report, commands, reading)
            print(f"[compare] wrote {page}", file=sys.stderr)
    except CompareError as exc:
        print(f"compare: error: {exc}", file=sys.stderr)
        return 2
    return 1 if failed else 0


COMMAND = Subcommand(
    args=CompareArgs,
    run=compare,
    description="Run a grid of training runs (skipping complete ones), aggregate them and write a results page.",
)
