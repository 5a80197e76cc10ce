"""Comparison grids built from a command line: an ad-hoc grid (scenarios x methods x seeds) and section selection.

The command itself is ``python -m stsr_train compare`` (stsr_train/cli/compare.py).
"""

from __future__ import annotations

import fnmatch
from collections.abc import Sequence
from dataclasses import replace

from lab.grid import (
    ClaimSpec,
    CompareError,
    GridSpec,
    Job,
    ScenarioSpec,
    SectionSpec,
    parse_variant,
)
from stsr_train.config import PRESETS

__all__ = ["adhoc_grid", "select_runs", "select_sections"]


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
    campaign = grid.campaign
    if campaign is not None:
        kept = {s.name for s in sections}
        kept |= {name for name, job in (("transfer", transfer), ("represent", represent)) if job is not None}
        blocks = tuple(replace(b, sections=tuple(n for n in b.sections if n in kept)) for b in campaign.blocks)
        campaign = replace(campaign, blocks=tuple(b for b in blocks if b.sections))

    def testable(claim: ClaimSpec) -> bool:
        if claim.section is not None:
            return any(s.name == claim.section for s in sections)
        if claim.test == "transfer":
            return transfer is not None
        return represent is not None if claim.test in ("separation", "denser") else True

    claims = tuple(c for c in grid.claims if testable(c))
    return GridSpec(
        grid.name, grid.seeds, grid.scenarios, sections, transfer, represent, grid.notes, grid.source, campaign, claims
    )


def select_runs(jobs: Sequence[Job], patterns: Sequence[str]) -> list[Job]:
    """The jobs to run when only some training runs are wanted: those whose run id (``3s5z/stsr/seed1``) matches one
    of the shell-style ``patterns``, the transfer and representation jobs whose runs are all among them or complete,
    and every complete job (so that requirements resolve). Errors name a pattern that matches no run."""
    if not patterns:
        raise CompareError("--only was given no pattern; name the runs, e.g. --only '3s5z/*/seed1'")
    runs = {j.job_id: j.run.run_id for j in jobs if j.kind == "train" and j.run is not None}
    unmatched = [p for p in patterns if not any(fnmatch.fnmatchcase(r, p) for r in runs.values())]
    if unmatched:
        some = ", ".join(sorted(runs.values())[:4])
        raise CompareError(
            f"--only {unmatched!r} matches no training run of the grid; run ids look like {some}, ... "
            "(scenario/variant/seed<k>; shell wildcards allowed)"
        )
    chosen = {job_id for job_id, run_id in runs.items() if any(fnmatch.fnmatchcase(run_id, p) for p in patterns)}
    complete = {j.job_id for j in jobs if j.is_complete()}
    return [
        j
        for j in jobs
        if j.job_id in complete
        or j.job_id in chosen
        or (j.kind != "train" and j.requires and all(r in chosen or r in complete for r in j.requires))
    ]
