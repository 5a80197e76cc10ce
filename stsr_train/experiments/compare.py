"""``python -m stsr_train compare``: run a grid of (scenario, method or ablation, seed), aggregate it, write the page.

Two ways to say what to run::

    # a grid file with fixed budgets per scenario, tables, transfer and representation jobs
    python -m stsr_train compare --grid experiments/paper_grid.json --report docs/RESULTS.md

    # an ad-hoc grid: every scenario x method x seed, one budget (or each scenario's trainer preset)
    python -m stsr_train compare --scenarios 3s5z MMM2 --methods stsr qmix --seeds 0 1 2 --budget-steps 200000

Runs execute as separate ``python -m stsr_train train`` processes, on a local pool of ``os.cpu_count()`` workers or,
with ``--ray ADDRESS`` (``--ray local`` for a local instance), as Ray tasks. A run whose directory holds
``COMPLETE.json`` is never rerun, so rerunning the same command resumes a grid; an interrupted run resumes from its
own checkpoint. Runs import a copy of the project's packages frozen when the grid starts (``<out>/code/<digest>``), so
edits to the working tree during a sweep do not leak into it. Every invocation is appended to ``<out>/commands.txt``,
and the results page quotes that file.
"""

from __future__ import annotations

import argparse
import shlex
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from stsr_train.experiments.aggregate import collect
from stsr_train.experiments.code_snapshot import freeze_code
from stsr_train.experiments.execution import PROJECT_ROOT, LocalBackend, RayBackend, run_jobs
from stsr_train.experiments.grid import (
    CompareError,
    GridSpec,
    Job,
    ScenarioSpec,
    SectionSpec,
    expand_jobs,
    load_grid,
    parse_variant,
)
from stsr_train.experiments.results_page import write_results_page

__all__ = ["CompareError", "adhoc_grid", "build_parser", "main", "select_sections"]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m stsr_train compare",
        description="Run a grid of training runs (skipping complete ones), aggregate them and write a results page.",
    )
    what = p.add_argument_group("what to run (a grid file, or scenarios x methods x seeds)")
    what.add_argument(
        "--grid",
        type=Path,
        action="append",
        help="grid file with per-scenario budgets, e.g. experiments/paper_grid.json; repeat to run/report several",
    )
    what.add_argument("--sections", nargs="+", help="only these sections of the grid file (default: all)")
    what.add_argument("--scenarios", nargs="+", help="scenario names or external envs 'package.module:factory'")
    what.add_argument("--methods", nargs="+", help="methods or ablations: stsr qmix vdn iql independent stsr-no-re ...")
    what.add_argument("--seeds", nargs="+", type=int, help="seeds (default 0 1 2)")
    what.add_argument(
        "--budget-steps", type=int, help="env steps per run; without it each scenario's trainer preset budget is used"
    )
    what.add_argument("--eval-interval-steps", type=int, help="steps between greedy evaluations (ad-hoc grids)")
    what.add_argument("--eval-episodes", type=int, help="greedy episodes per evaluation (ad-hoc grids)")
    what.add_argument("--name", default="compare", help="name of an ad-hoc grid (default: compare)")
    how = p.add_argument_group("how to run")
    how.add_argument(
        "--out", type=Path, help="output folder (default: runs/compare/<grid name>); with several grids, their parent"
    )
    how.add_argument("--workers", type=int, help="local worker processes (default: os.cpu_count())")
    how.add_argument(
        "--ray", metavar="ADDRESS", help="run as Ray tasks: 'local' starts a local instance, else an address"
    )
    how.add_argument("--job-timeout", type=float, help="seconds after which one run is killed and counted as failed")
    how.add_argument(
        "--live-code",
        action="store_true",
        help="run the working tree's code as it is when each run starts, instead of a copy frozen at grid start",
    )
    how.add_argument(
        "--start-deadline-min",
        type=float,
        help="start no job later than this many minutes after launch (over all grids); jobs not started are listed",
    )
    how.add_argument("--no-run", action="store_true", help="run nothing; aggregate what is complete")
    how.add_argument("--dry-run", action="store_true", help="print the jobs and their commands, run nothing")
    how.add_argument("--report-every", type=float, default=30.0, help="seconds between progress lines (default 30)")
    out = p.add_argument_group("results")
    out.add_argument("--report", type=Path, help="write the results page here, e.g. docs/RESULTS.md")
    out.add_argument(
        "--reading", type=Path, help="hand-written reading quoted on the page (default: <grid file stem>_reading.md)"
    )
    return p


def _alias(scenario: str) -> str:
    """Folder-safe key of a scenario: ``mpe2.simple_world_comm_v3:parallel_env`` -> ``simple_world_comm_v3``."""
    if ":" not in scenario:
        return scenario
    module = scenario.split(":", 1)[0]
    return module.rsplit(".", 1)[-1]


def adhoc_grid(
    name: str,
    *,
    scenarios: Sequence[str],
    methods: Sequence[str],
    seeds: Sequence[int],
    budget_steps: int | None,
    eval_interval_steps: int | None = None,
    eval_episodes: int | None = None,
) -> GridSpec:
    """Every scenario x method x seed as one section; budgets from ``budget_steps`` or the trainer's presets."""
    from stsr_train.config import PRESETS

    specs: dict[str, ScenarioSpec] = {}
    for scenario in scenarios:
        budget = budget_steps
        if budget is None:
            preset = PRESETS.get(scenario, {})
            if "budget_steps" not in preset:
                raise CompareError(
                    f"scenario {scenario!r} has no preset budget (presets with one: "
                    f"{sorted(k for k, v in PRESETS.items() if 'budget_steps' in v)!r}); give --budget-steps"
                )
            budget = int(preset["budget_steps"])
        key = _alias(scenario)
        specs[key] = ScenarioSpec(
            name=key,
            budget_steps=budget,
            composition="unstated",
            env=scenario if ":" in scenario else None,
            metric="return" if ":" in scenario else "win_rate",
            eval_interval_steps=eval_interval_steps,
            eval_episodes=eval_episodes,
        )
    section = SectionSpec("main", "Comparison", tuple(specs), tuple(parse_variant(m) for m in methods))
    return GridSpec(name=name, seeds=tuple(seeds), scenarios=specs, sections=(section,))


def select_sections(grid: GridSpec, names: Sequence[str]) -> GridSpec:
    """The grid restricted to some sections; transfer/represent stay only if their source run is still trained."""
    known = [s.name for s in grid.sections]
    unknown = [n for n in names if n not in known]
    if unknown:
        raise CompareError(f"sections {unknown!r} are not in grid {grid.name!r}; its sections are {known!r}")
    sections = tuple(s for s in grid.sections if s.name in names)

    def trained(scenario: str, variant_name: str) -> bool:
        return any(scenario in s.scenarios and any(v.name == variant_name for v in s.variants) for s in sections)

    transfer = grid.transfer
    if transfer is not None and not trained(transfer.source_scenario, transfer.source_variant.name):
        transfer = None
    represent = grid.represent
    if represent is not None and not trained(represent.scenario, represent.variant.name):
        represent = None
    return GridSpec(grid.name, grid.seeds, grid.scenarios, sections, transfer, represent, grid.notes, grid.source)


def _resolve_grids(args: argparse.Namespace) -> list[GridSpec]:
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
        print(f"{job.job_id} [{state}]{needs}\n    {shlex.join(job.argv)}")


def _out_folder(args: argparse.Namespace, grid: GridSpec, several: bool) -> Path:
    """``--out`` itself for one grid, ``--out/<name>`` for several; default ``runs/compare/<name>``."""
    base: Path | None = args.out
    if base is None:
        return (Path("runs") / "compare" / grid.name).resolve()
    return (base / grid.name if several else base).resolve()


def main(argv: Sequence[str] | None = None) -> int:
    args_list = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(args_list)
    failed = 0
    try:
        grids = _resolve_grids(args)
        planned = [(grid, _out_folder(args, grid, len(grids) > 1)) for grid in grids]
        expanded = [(grid, out, expand_jobs(grid, out)) for grid, out in planned]
        if args.dry_run:
            for _, _, jobs in expanded:
                _print_jobs(jobs)
            return 0
        # <out>/commands.txt keeps the invocations that ran jobs; a report-only invocation is quoted, not recorded.
        commands: list[str] = []
        for _, out, _ in expanded:
            recorded = _record_command(out, args_list) if not args.no_run else _recorded_commands(out)
            commands += [c for c in recorded if c not in commands]
        this = _command_line(args_list)
        if this not in commands:
            commands.append(this)
        if not args.no_run:
            deadline = None if args.start_deadline_min is None else time.monotonic() + 60 * args.start_deadline_min
            for grid, out, jobs in expanded:
                code = None if args.live_code else freeze_code(PROJECT_ROOT, out)
                if code is not None:
                    print(f"[compare] grid {grid.name!r}: runs import the code frozen in {code.path}", file=sys.stderr)
                backend = (
                    RayBackend(args.ray, num_cpus=args.workers, timeout_s=args.job_timeout, code=code)
                    if args.ray is not None
                    else LocalBackend(args.workers, timeout_s=args.job_timeout, code=code)
                )
                progress = run_jobs(
                    jobs,
                    backend,
                    status_path=out / "grid_status.json",
                    report_every_s=args.report_every,
                    start_deadline_s=None if deadline is None else max(0.0, deadline - time.monotonic()),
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


if __name__ == "__main__":
    raise SystemExit(main())
