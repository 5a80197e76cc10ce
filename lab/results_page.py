"""The results page (``docs/RESULTS.md``): generated from a comparison's output folder, never edited by hand.

It states the commands that produced it, the budgets and why they were chosen, the main table (median and IQR over
seeds at the fixed budget), learning curves, ablations, zero-shot transfer, the representation plot, a per-scenario
verdict computed by a fixed rule, the runs that failed or were not run, and the hand-written reading (a Markdown file
next to the grid, quoted verbatim).
"""

from __future__ import annotations

import csv
import json
import math
import os
import platform
import shutil
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from lab.aggregate import GridResults, Reach, Summary, reach_summary, stability, summarise
from lab.campaign import campaign_status, format_status
from lab.claims import judge_claims
from lab.grid import GridSpec, Job, RunSpec, ScenarioSpec, SectionSpec, Variant, grid_runs
from lab.plots import plot_section
from lab.verdict import verdict
from stsr_train.running.collapse import COLLAPSE_HIGH, COLLAPSE_LOW

__all__ = ["write_results_page"]


def _fmt_steps(steps: int | None) -> str:
    if steps is None:
        return "-"
    if steps >= 1_000_000 and steps % 100_000 == 0:
        return f"{steps / 1e6:g}M"
    if steps >= 1000 and steps % 1000 == 0:
        return f"{steps // 1000}k"
    return str(steps)


def _fmt_s(seconds: float) -> str:
    minutes = seconds / 60
    return f"{minutes:.1f} min" if minutes < 120 else f"{minutes / 60:.1f} h"


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "| " + " | ".join("---" for _ in header) + " |"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return lines


def _section_table(results: GridResults, section: SectionSpec, metric: str | None) -> list[str]:
    header = ["scenario", *(v.name for v in section.variants)]
    rows = []
    for scenario in section.scenarios:
        spec = results.grid.scenarios[scenario]
        m = metric if metric is not None else spec.metric
        cells = [f"{scenario} ({'win %' if m == 'win_rate' else 'return'})"]
        for variant in section.variants:
            s = results.summary(scenario, variant, m, section.budget_steps)
            cells.append(f"{s.fmt(percent=m == 'win_rate')}" + (f" n={s.n}" if s.n else ""))
        rows.append(cells)
    return _table(header, rows)


def _provisional(results: GridResults, summaries: Sequence[Summary]) -> str:
    """A note when some line has fewer seeds in than the grid runs: the IQR rule is not a verdict on one seed."""
    seeds = len(results.grid.seeds)
    counts = [s.n for s in summaries]
    if not counts or max(counts) == 0 or min(counts) == seeds:
        return ""
    return f" (provisional: {min(counts)} of {seeds} seeds in for some line)"


def _verdicts(results: GridResults, section: SectionSpec, reference: Variant) -> list[str]:
    """Per scenario: the reference against the best other line, on the headline metric and on return."""
    lines = []
    for scenario in section.scenarios:
        spec = results.grid.scenarios[scenario]
        metrics = [spec.metric] + (["return"] if spec.metric == "win_rate" else [])
        parts = []
        for m in metrics:
            others = {
                v.name: results.summary(scenario, v, m, section.budget_steps)
                for v in section.variants
                if v != reference
            }
            label = "win rate" if m == "win_rate" else "return"
            own = results.summary(scenario, reference, m, section.budget_steps)
            note = _provisional(results, [own, *others.values()])
            parts.append(f"{label}: {verdict(own, others)}{note}")
        lines.append(f"- **{scenario}**: {reference.name} " + "; ".join(parts))
    return lines


def _ablation_verdicts(results: GridResults, section: SectionSpec, reference: Variant) -> list[str]:
    """Per scenario and switch: the full method against the ablated one by the same IQR rule, on the headline
    metric and on return."""
    lines = []
    for scenario in section.scenarios:
        spec = results.grid.scenarios[scenario]
        for m in [spec.metric] + (["return"] if spec.metric == "win_rate" else []):
            full = results.summary(scenario, reference, m, section.budget_steps)
            parts = []
            for variant in section.variants:
                if variant == reference:
                    continue
                ablated = results.summary(scenario, variant, m, section.budget_steps)
                word = verdict(full, {variant.name: ablated})
                parts.append(f"{variant.ablation}: {'no data' if word == 'no data' else word.split(' ', 1)[0]}")
            label = "win rate" if m == "win_rate" else "return"
            summaries = [results.summary(scenario, v, m, section.budget_steps) for v in section.variants]
            note = _provisional(results, summaries)
            lines.append(f"- **{scenario}**, {label}: full {reference.name} against " + ", ".join(parts) + note)
    return lines


REACH_THRESHOLDS = (0.5, 0.8)
"""Test win rates whose first crossing the page times (env steps and wall-clock minutes)."""


def _reach_cell(r: Reach, budget: int) -> str:
    if r.runs == 0:
        return "not run"

    def steps(v: float) -> str:
        return ">=" + _fmt_steps(budget) if v >= budget else _fmt_steps(int(round(v, -3) if v >= 1000 else v))

    s, m = r.steps, r.minutes
    minutes = f"{m.median:.0f} [{m.q25:.0f}, {m.q75:.0f}] min" if m.n else "- min"
    return f"{steps(s.median)} [{steps(s.q25)}, {steps(s.q75)}]; {minutes}; {r.reached}/{r.runs}"


def _win_rate_lines(results: GridResults, section: SectionSpec) -> Iterator[tuple[ScenarioSpec, int, Variant]]:
    """(scenario, its budget in this table, line) for every line of the table on a map scored by win rate."""
    for scenario in section.scenarios:
        spec = results.grid.scenarios[scenario]
        if spec.metric == "win_rate":
            for variant in section.variants:
                yield spec, section.budget(spec), variant


def _reach_table(results: GridResults, section: SectionSpec) -> list[str]:
    header = ["scenario", "line", *(f"to {100 * t:.0f} % win rate" for t in REACH_THRESHOLDS)]
    rows = []
    for spec, budget, variant in _win_rate_lines(results, section):
        curves = results.seed_curves(spec.name, variant)
        cells = [_reach_cell(reach_summary(curves, "win_rate", t, budget), budget) for t in REACH_THRESHOLDS]
        rows.append([spec.name, variant.name, *cells])
    return _table(header, rows)


STABILITY_WINDOW = 5
"""Evaluations (the last ones up to the budget) whose mean the stability table shows beside the final one."""
DROP_HIGH, DROP_LOW = COLLAPSE_HIGH, COLLAPSE_LOW
"""A run *dropped* when it evaluated below ``DROP_LOW`` after having reached ``DROP_HIGH`` test wins: the trainer's
collapse rule (stsr_train.running.collapse), which warns and flags the same evaluations."""


def _stability_table(results: GridResults, section: SectionSpec) -> list[str]:
    """Per line: the final score, the mean of the last evaluations, the best, and which runs dropped (and at what
    step) after reaching a high score. Descriptive: the verdict rule reads the final evaluation only."""
    header = [
        "scenario",
        "line",
        "final win %",
        f"mean of the last {STABILITY_WINDOW} evaluations, win %",
        "best win %",
        f"runs that fell below {100 * DROP_LOW:.0f} % after reaching {100 * DROP_HIGH:.0f} %",
    ]
    rows = []
    for spec, budget, variant in _win_rate_lines(results, section):
        per_seed = []
        for seed in results.grid.seeds:
            curve = results.curves.get(RunSpec(spec, variant, seed).run_id)
            st = (
                None
                if curve is None
                else stability(curve, "win_rate", budget, window=STABILITY_WINDOW, high=DROP_HIGH, low=DROP_LOW)
            )
            if st is not None:
                per_seed.append((seed, st))
        if not per_seed:
            rows.append([spec.name, variant.name, "not run", "not run", "not run", "-"])
            continue
        drops = [
            f"seed {seed} from {_fmt_steps(round(st.drop[0], -3))} (lowest {100 * st.drop[1]:.0f} %"
            + ("; recovered)" if st.recovered else "; not recovered by the budget)")
            for seed, st in per_seed
            if st.drop is not None
        ]
        rows.append(
            [
                spec.name,
                variant.name,
                summarise([st.final for _, st in per_seed]).fmt(percent=True),
                summarise([st.last_mean for _, st in per_seed]).fmt(percent=True),
                summarise([st.best for _, st in per_seed]).fmt(percent=True),
                f"{len(drops)}/{len(per_seed)}" + (": " + ", ".join(drops) if drops else ""),
            ]
        )
    return _table(header, rows)


def _claim_lines(results: GridResults) -> list[str]:
    """The paper's claims one by one: its words, the declared test, the numbers and the status."""
    judged = judge_claims(results)
    if not judged:
        return []
    lines = [
        "",
        "### The paper's claims",
        "",
        "Each claim and the test that decides it were declared in the grid file; the status is computed from the "
        "finished runs (`stsr_train/experiments/claims.py` defines each test). *Not tested yet*: some of its runs "
        "have not finished; *not tested*: outside what this grid runs.",
        "",
    ]
    rows = []
    for claim, judgement in judged:
        where = " on ".join(x for x in (claim.test, claim.scenario) if x)
        rows.append([f"`{claim.id}`", claim.paper, where, judgement.evidence, f"**{judgement.status}**"])
    lines += _table(["claim", "the paper says", "test", "numbers", "status"], rows)
    counts: dict[str, int] = {}
    for _, judgement in judged:
        counts[judgement.status] = counts.get(judgement.status, 0) + 1
    lines += ["", "So far: " + ", ".join(f"{n} {status}" for status, n in counts.items()) + "."]
    return lines


def _runs_csv(results: GridResults, jobs: Sequence[Job], path: Path) -> None:
    durations = results.durations_s
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(
            [
                "run_id",
                "scenario",
                "variant",
                "seed",
                "budget_steps",
                "last_eval_step",
                "test_win_rate",
                "test_return",
                "wall_s",
                "updates",
            ]
        )
        for run in grid_runs(results.grid):
            curve = results.curves.get(run.run_id)
            budget = run.scenario.budget_steps
            win = curve.at_budget("win_rate", budget) if curve is not None else None
            ret = curve.at_budget("return", budget) if curve is not None else None
            w.writerow(
                [
                    run.run_id,
                    run.scenario.name,
                    run.variant.name,
                    run.seed,
                    budget,
                    curve.last_step() if curve is not None else "",
                    "" if win is None else f"{win:.4f}",
                    "" if ret is None else f"{ret:.4f}",
                    f"{durations.get('train:' + run.run_id, math.nan):.1f}",
                    results.updates.get(run.run_id, ""),
                ]
            )


def _wall_time_lines(results: GridResults) -> list[str]:
    # one row per (scenario, budget): a campaign trains some runs of a map at a shorter budget (its ablations)
    per_scenario: dict[tuple[str, int], list[float]] = {}
    updates: dict[tuple[str, int], list[int]] = {}
    for run in grid_runs(results.grid):
        key = (run.scenario.name, run.scenario.budget_steps)
        d = results.durations_s.get(f"train:{run.run_id}")
        if d is not None:
            per_scenario.setdefault(key, []).append(d)
        if run.run_id in results.updates:
            updates.setdefault(key, []).append(results.updates[run.run_id])
    rows = []
    total = 0.0
    for (scenario, budget), ds in per_scenario.items():
        med = float(np.median(ds))
        total += sum(ds)
        made = updates.get((scenario, budget))
        rows.append(
            [
                scenario,
                _fmt_steps(budget),
                str(len(ds)),
                _fmt_s(med),
                f"{budget / med:,.0f}",
                f"{float(np.median(made)):.0f}" if made else "-",
            ]
        )
    header = ["scenario", "budget", "runs done", "median wall time per run", "env steps/s per run", "learner updates"]
    lines = _table(header, rows)
    lines.append("")
    lines.append(f"Training time summed over runs: {_fmt_s(total)} (runs share the machine's cores, one thread each).")
    scaled = 0.0
    for run in grid_runs(results.grid):
        d = results.durations_s.get(f"train:{run.run_id}")
        paper = run.scenario.paper_budget_steps
        if d is not None and paper is not None:
            scaled += d * paper / run.scenario.budget_steps
    if scaled > 0:
        workers = os.cpu_count() or 1
        lines.append(
            f"At the paper-scale budgets above, the same runs would take about {_fmt_s(scaled)} of run time, "
            f"{_fmt_s(scaled / workers)} on this {workers}-core machine (scaling each run's wall time linearly "
            "with steps, which ignores episodes growing longer as policies improve)."
        )
    return lines


def _code_lines(results: GridResults) -> list[str]:
    """Which frozen code snapshot(s) the jobs ran, with the git commit each was taken from."""
    used: dict[str, list[str]] = {}
    for job_id, digest in results.code.items():
        used.setdefault(digest, []).append(job_id)
    lines = []
    for digest, job_ids in sorted(used.items()):
        info_path = results.out / "code" / digest / "SNAPSHOT.json"
        info = json.loads(info_path.read_text()) if info_path.is_file() else {}
        if "git_commit" in info:
            dirty = info.get("git_dirty") == "yes"
            commits = [info["git_commit"] + ("+dirty" if dirty else "")]
        else:  # a clone without the snapshot folder: the commit each job's marker recorded
            commits = sorted({results.commits[j] for j in job_ids if j in results.commits})
        where = ", ".join(
            f"git commit `{c[:10]}`" + (" with uncommitted changes" if c.endswith("+dirty") else "") for c in commits
        )
        lines.append(f"- `{digest}`: {len(job_ids)} jobs ({where or 'no git information'})")
    if len(used) > 1:
        lines.append("- Several snapshots: the grid was resumed after the code changed; compare runs with care.")
    return lines or ["No job has completed."]


def _where_read(results: GridResults) -> str:
    campaign = results.grid.campaign
    if campaign is None:
        return f"Output folder `{results.out}`."
    folder = campaign.folder
    try:
        shown = folder.relative_to(Path.cwd())
    except ValueError:
        shown = folder
    return f"Results read from the campaign's committed artefacts in `{shown}/` (no scratch folder needed)."


def _campaign_lines(grid: GridSpec) -> list[str]:
    """For a campaign: its declaration (date, protocol, verdict rule, blocks) and how it runs and continues."""
    campaign = grid.campaign
    if campaign is None or grid.source is None:
        return []
    source = grid.source
    lines = ["", f"Campaign declared {campaign.declared or '(date not given)'}; scope in priority order:", ""]
    lines += [f"{i}. block {b.name}: {b.title} ({', '.join(b.sections)})" for i, b in enumerate(campaign.blocks, 1)]
    if campaign.evaluation:
        lines += ["", f"Evaluation: {campaign.evaluation}"]
    if campaign.verdict_rule:
        lines += ["", f"Verdict rule: {campaign.verdict_rule}"]
    lines += [
        "",
        "Each finished run's artefacts are committed beside the campaign file, and completion is read from them, so "
        "the same command continues the campaign on any clone (a run cut off mid-way is trained again from scratch):",
        "",
        "```bash",
        f"python -m stsr_train compare --grid {source} --commit-results",
        f"python -m stsr_train compare --grid {source} --status",
        "```",
    ]
    return lines


def _grid_part(results: GridResults, jobs: Sequence[Job], fig_dir: Path, rel: str) -> list[str]:
    """One grid's part of the page: budgets, tables, figures, transfer, representation, code, time, gaps."""
    grid = results.grid
    source = f" (`{grid.source}`)" if grid.source is not None else ""
    lines = [
        "",
        f"## Grid `{grid.name}`{source}",
        "",
        f"{_where_read(results)} Seeds: {len(grid.seeds)} per (scenario, variant): "
        f"{', '.join(map(str, grid.seeds))}. Budgets were fixed per scenario before any run of the grid:",
        "",
    ]
    budget_rows = [
        [s.name, s.composition, s.metric, _fmt_steps(s.budget_steps), _fmt_steps(s.paper_budget_steps), s.why or "-"]
        for s in grid.scenarios.values()
    ]
    lines += _table(["scenario", "team", "headline", "budget (env steps)", "paper-scale budget", "why"], budget_rows)
    if grid.notes:
        lines += ["", *(f"- {note}" for note in grid.notes)]
    lines += _campaign_lines(grid)
    if grid.campaign is not None:
        status = format_status(campaign_status(grid, jobs))
        lines += ["", "Progress when this page was generated (the `--status` output):", "", "```", status, "```"]
    lines += _claim_lines(results)

    for section in grid.sections:
        png = plot_section(results, section, fig_dir / f"{grid.name}_{section.name}.png")
        lines += ["", f"### {section.title}", ""]
        lines += ["Headline metric (win rate in %, or return) at the budget, median [IQR] over seeds:", ""]
        lines += _section_table(results, section, None)
        has_wins = any(grid.scenarios[s].metric == "win_rate" for s in section.scenarios)
        if has_wins:
            lines += ["", "Test return at the budget, median [IQR] over seeds:", ""]
            lines += _section_table(results, section, "return")
        reference = next((v for v in section.variants if v == Variant("stsr")), None)
        ablated = reference is not None and all(v.method == "stsr" for v in section.variants)
        if reference is not None and not ablated:
            lines += ["", "Verdict by the fixed rule (STSR against the best other line of this table):", ""]
            lines += _verdicts(results, section, reference)
        elif reference is not None:
            lines += [
                "",
                "Verdict by the fixed rule (`wins` = full STSR's IQR above the ablation's):",
                "",
            ]
            lines += _ablation_verdicts(results, section, reference)
        if has_wins:
            lines += [
                "",
                "Env steps and wall-clock minutes to the first evaluation at or above 50 % and 80 % test win rate, "
                "median [IQR] over seeds, and how many seeds got there; a seed that did not counts as the budget "
                "(a lower bound, shown as `>=`):",
                "",
            ]
            lines += _reach_table(results, section)
            lines += [
                "",
                "How steady the runs were up to the budget, median [IQR] over seeds (descriptive: the verdict above "
                "reads the final evaluation only; a single evaluation of 32 episodes swings by several points):",
                "",
            ]
            lines += _stability_table(results, section)
        lines += ["", f"![{section.title}]({rel}/{png.name})"]
        if has_wins:
            ret_png = plot_section(results, section, fig_dir / f"{grid.name}_{section.name}_return.png", "return")
            lines += ["", f"![{section.title}, test return]({rel}/{ret_png.name})"]
        wall_png = plot_section(
            results, section, fig_dir / f"{grid.name}_{section.name}_wall.png", None, against="minutes"
        )
        lines += [
            "",
            "The same runs against wall-clock minutes (each run's own clock, two runs sharing the machine at a time):",
            "",
            f"![{section.title}, against wall-clock time]({rel}/{wall_png.name})",
        ]

    if grid.transfer is not None:
        t = grid.transfer
        lines += [
            "",
            "### Zero-shot transfer (paper Fig. 9)",
            "",
            f"Each seed's `{t.source_variant.name}` policy trained on `{t.source_scenario}` is evaluated without "
            f"further training on the scenarios below ({t.episodes} greedy episodes each, seeds 10000+; type policies "
            "are copied to the extra units of each type). The first row is the source map under the same protocol.",
            "",
        ]
        rows = []
        for target in t.targets:
            found = [r for r in results.transfer if r.target == target]
            win = summarise([r.win_rate for r in found])
            ret = summarise([r.mean_return for r in found])
            rows.append([target, win.fmt(percent=True), ret.fmt(percent=False), str(win.n)])
        lines += _table(["evaluated on", "win % median [IQR]", "return median [IQR]", "seeds"], rows)

    if grid.represent is not None:
        r = grid.represent
        lines += ["", f"### Representation of `{r.variant.name}` on {r.scenario} (paper Fig. 8)", ""]
        for seed in r.seeds:
            run_id = RunSpec(grid.scenarios[r.scenario], r.variant, seed).run_id
            info = results.represent.get(run_id)
            if info is None:
                lines.append(f"- seed {seed}: not available (the job did not complete)")
                continue
            src = Path(str(info["represent_png"]))
            dst = fig_dir / f"{grid.name}_represent_{r.scenario}_seed{seed}.png"
            shutil.copyfile(src, dst)
            numbers = ", ".join(
                f"{k}={v:.3f}" if isinstance(v, float) else f"{k}={v}"
                for k, v in info.items()
                if k not in ("represent_png", "png", "run_dir") and not isinstance(v, dict | list)
            )
            lines += [f"Seed {seed}: {numbers}", "", f"![representation seed {seed}]({rel}/{dst.name})", ""]

    lines += ["", "### Code", ""]
    lines += _code_lines(results)
    lines += ["", "### Wall time", ""]
    lines += _wall_time_lines(results)

    missing = [run.run_id for run in grid_runs(grid) if run.run_id not in results.curves]
    lines += ["", "### Not run or failed", ""]
    if not missing and not results.failed:
        lines.append("Every job of the grid completed.")
    for job_id, reason in sorted(results.failed.items()):
        lines.append(f"- `{job_id}`: {reason}")
    unexplained = [m for m in missing if f"train:{m}" not in results.failed]
    if unexplained:
        lines.append(f"- not run ({len(unexplained)}): " + ", ".join(f"`{m}`" for m in unexplained))

    csv_path = fig_dir / f"{grid.name}_runs.csv"
    _runs_csv(results, jobs, csv_path)
    lines += ["", f"Per-run scores and wall times: [`{rel}/{csv_path.name}`]({rel}/{csv_path.name})."]
    return lines


def write_results_page(
    grids: Sequence[tuple[GridResults, Sequence[Job]]],
    path: Path,
    commands: Sequence[str],
    reading: Path | None = None,
) -> Path:
    """Write the page for one or more grids and its figures (into ``<page dir>/results/``); return its path."""
    fig_dir = path.parent / "results"
    fig_dir.mkdir(parents=True, exist_ok=True)
    rel = os.path.relpath(fig_dir, path.parent)
    names = ", ".join(f"`{results.grid.name}`" for results, _ in grids)
    lines: list[str] = [
        "# Results",
        "",
        "Generated by `lab.results_page` on "
        f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} from "
        f"grid(s) {names}. Do not edit by hand; rerun the commands below.",
        "",
        "## Commands that produced this page",
        "",
        "```bash",
        *commands,
        "```",
        "",
        f"Machine: {os.cpu_count()} cores ({platform.machine()}, {platform.python_implementation()} "
        f"{platform.python_version()}), shared with other work while these runs ran; one torch thread per run.",
        "",
        "## Protocol",
        "",
        "- A run's score is the greedy evaluation the trainer makes when the run reaches its scenario's fixed budget; "
        "tables give the median and, in brackets, the interquartile range (25th, 75th percentile) over seeds, and `n` "
        "the number of seeds that finished.",
        "- Win rate is the share of greedy test episodes won; for environments without a win flag (mpe2) the headline "
        "is the test return (sum of the team reward over an episode). Tables give the return for every scenario too.",
        "- Verdict rule, fixed before the runs: STSR wins (loses) when its interquartile range lies entirely above "
        "(below) that of the best other line by median; otherwise the two tie within seed noise.",
    ]
    if reading is not None and reading.is_file():
        lines += ["", "## Reading", "", reading.read_text().strip()]
    for results, jobs in grids:
        lines += _grid_part(results, jobs, fig_dir, rel)
    path.write_text("\n".join(lines) + "\n")
    return path
