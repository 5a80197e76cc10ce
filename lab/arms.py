"""Arms of a stability study side by side: collapsed runs / runs and final test win rates, per method and arm.

An *arm* is one setting of the learner (paper_2m's defaults, a halved lr, a larger buffer) whose committed runs live
under ``<campaign>/runs/<scenario>/<method>/seed<k>/eval.csv``. Per method and arm the page counts the runs that
collapsed (the trainer's rule, ``stsr_train.running.collapse``: a test evaluation below 20 % after one at >= 80 %) and
summarises the final test win rate (median [IQR] over seeds, ``lab.aggregate.summarise``); an arm is better or worse
than the reference on the final win rate by the verdict rule (``lab.verdict.beats``). Runs not committed yet are
listed as missing, never guessed.

    python -m lab.arms --scenario MMM2 --methods stsr qmix --seeds 0 1 2 --budget-steps 2000000 \\
        --out docs/RESULTS_STABILITY.md \\
        --arm "lr 1e-3, buffer 1000 (paper_2m)=experiments/campaigns/paper_2m/runs" \\
        --arm "lr 5e-4 (stability_lr)=experiments/campaigns/stability_lr/runs"

The first arm is the reference.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from lab.aggregate import Stability, Summary, read_curve, stability, summarise
from lab.artefacts import is_complete
from lab.grid import CompareError, run_path
from lab.verdict import beats
from stsr_train.running.collapse import COLLAPSE_HIGH, COLLAPSE_LOW

__all__ = ["Arm", "ArmRuns", "arm_runs", "main", "page"]


@dataclass(frozen=True)
class Arm:
    name: str
    runs: Path
    """The campaign's ``runs`` folder (``<scenario>/<method>/seed<k>`` below it)."""


@dataclass(frozen=True)
class ArmRuns:
    """One method's runs of one arm: each seed's stability (``None``: not committed)."""

    arm: Arm
    method: str
    per_seed: dict[int, Stability | None]

    @property
    def finished(self) -> dict[int, Stability]:
        return {seed: st for seed, st in self.per_seed.items() if st is not None}

    @property
    def collapsed(self) -> list[int]:
        return [seed for seed, st in self.finished.items() if st.drop is not None]

    @property
    def final(self) -> Summary:
        return summarise([st.final for st in self.finished.values()])


def parse_arm(text: str) -> Arm:
    name, sep, folder = text.partition("=")
    if not sep or not name.strip() or not folder.strip():
        raise CompareError(f"--arm {text!r}: give NAME=RUNS_FOLDER (the campaign's runs folder)")
    path = Path(folder.strip())
    if not path.is_dir():
        raise CompareError(f"--arm {text!r}: {str(path)!r} is not a folder")
    return Arm(name.strip(), path)


def arm_runs(arm: Arm, scenario: str, method: str, seeds: Sequence[int], budget_steps: int) -> ArmRuns:
    per_seed: dict[int, Stability | None] = {}
    for seed in seeds:
        run = run_path(arm.runs, scenario, method, seed)
        if not is_complete(run):
            per_seed[seed] = None
            continue
        per_seed[seed] = stability(read_curve(run), "win_rate", budget_steps, high=COLLAPSE_HIGH, low=COLLAPSE_LOW)
    return ArmRuns(arm, method, per_seed)


def _against(runs: ArmRuns, reference: ArmRuns) -> str:
    if runs.arm == reference.arm:
        return "reference"
    if len(runs.finished) < len(runs.per_seed) or len(reference.finished) < len(reference.per_seed):
        return "no verdict until every seed of both is committed"
    if beats(runs.final, reference.final):
        return "better (IQR above the reference's)"
    if beats(reference.final, runs.final):
        return "worse (IQR below the reference's)"
    return "tie (IQRs overlap)"


def _seed_cell(seed: int, st: Stability | None) -> str:
    if st is None:
        return f"seed {seed}: not committed"
    if st.drop is None:
        return f"seed {seed}: {100 * st.final:.0f} %"
    after = "recovered" if st.recovered else "not recovered"
    return f"seed {seed}: {100 * st.final:.0f} % (collapsed at {st.drop[0] / 1e6:.2f}M, {after})"


def page(
    arms: Sequence[Arm],
    *,
    scenario: str,
    methods: Sequence[str],
    seeds: Sequence[int],
    budget_steps: int,
    command: str,
) -> str:
    """The markdown page: one row per method and arm, then the collapse count over both methods per arm."""
    if not arms:
        raise CompareError("give at least one --arm (the first is the reference)")
    lines = [
        f"# Training stability on {scenario} at {budget_steps / 1e6:g}M env steps: the arms side by side",
        "",
        f"Generated from the committed runs by `{command}`; do not edit by hand. A run *collapsed* when a test "
        f"evaluation below {100 * COLLAPSE_LOW:.0f} % followed one at >= {100 * COLLAPSE_HIGH:.0f} % (the trainer's "
        "rule, which also warns and flags it in metrics.csv). Final: the test win rate at the budget, median [IQR] "
        f"over seeds; against the reference ({arms[0].name}) by the verdict rule (IQRs apart).",
        "",
        "| method | arm | collapsed / runs | final win % | against the reference | per seed |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    totals: dict[str, tuple[int, int]] = {}
    for method in methods:
        reference = arm_runs(arms[0], scenario, method, seeds, budget_steps)
        for arm in arms:
            runs = arm_runs(arm, scenario, method, seeds, budget_steps)
            collapsed, finished = len(runs.collapsed), len(runs.finished)
            before = totals.get(arm.name, (0, 0))
            totals[arm.name] = (before[0] + collapsed, before[1] + finished)
            cells = ", ".join(_seed_cell(seed, st) for seed, st in runs.per_seed.items())
            lines.append(
                f"| {method} | {arm.name} | {collapsed}/{finished} | {runs.final.fmt(percent=True)} | "
                f"{_against(runs, reference) if runs.final.n else 'not run'} | {cells} |"
            )
    lines += ["", "Collapsed runs over both methods: " + "; ".join(f"{n}: {c}/{r}" for n, (c, r) in totals.items())]
    lines.append("")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m lab.arms", description=__doc__.split("\n\n")[0])
    parser.add_argument("--arm", action="append", required=True, help="NAME=RUNS_FOLDER; the first is the reference")
    parser.add_argument("--scenario", required=True)
    parser.add_argument("--methods", nargs="+", required=True, help="the variants compared (stsr qmix)")
    parser.add_argument("--seeds", nargs="+", type=int, required=True, help="the seeds every arm declares (0 1 2)")
    parser.add_argument("--budget-steps", type=int, required=True)
    parser.add_argument("--out", type=Path, help="write the page here (else print it)")
    args = parser.parse_args(argv)
    if args.budget_steps <= 0:
        parser.error(f"--budget-steps {args.budget_steps}: give a positive number of env steps")
    command = "python -m lab.arms " + " ".join(
        [f'--arm "{a}"' for a in args.arm]
        + [f"--scenario {args.scenario}", "--methods " + " ".join(args.methods)]
        + ["--seeds " + " ".join(map(str, args.seeds)), f"--budget-steps {args.budget_steps}"]
        + ([f"--out {args.out}"] if args.out else [])
    )
    try:
        text = page(
            [parse_arm(a) for a in args.arm],
            scenario=args.scenario,
            methods=args.methods,
            seeds=args.seeds,
            budget_steps=args.budget_steps,
            command=command,
        )
    except CompareError as error:
        parser.exit(2, f"error: {error}\n")
    if args.out is None:
        print(text)
    else:
        args.out.write_text(text)
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
