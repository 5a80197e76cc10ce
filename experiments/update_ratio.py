"""Does STSR learn as well with fewer learner updates per episode? The evidence behind the default update ratio.

    python experiments/update_ratio.py            # ~35 min on 2 cores; writes experiments/update_ratio_results.json
    python experiments/update_ratio.py --report   # only rebuild the table from the finished runs

Settings (declared before any run, 2026-12-12 09:00 UTC):

    16x2  num_worlds 16, 2 updates per rollout: one update per 8 episodes (the default until this study)
    16x1  num_worlds 16, 1 update per rollout:  one update per 16 episodes
    32x1  num_worlds 32, 1 update per rollout:  one update per 32 episodes

Each setting trains STSR (all other settings at their defaults, batch 32 episodes) on 2s3z (the default scenario of
`python -m stsr_train`) and 3s5z (the scenario of the speed target), seeds 0, 1, 2, for 500k env steps, with a greedy
evaluation of 32 episodes every 25k steps. Two runs at a time, one torch thread each (the two cores).

Follow-up (declared 2026-12-12 10:25 UTC, after the table above, before these runs; reported, decides nothing):
`--wall-matched` runs 16x1 for 1M env steps (label 16x1-1M), about the default's wall time at 500k, to compare
learning at equal wall-clock time. The intrinsic-reward decay spans half the budget, so it is twice as long there.

Decision rule (fixed before the runs): the cheapest setting becomes the default if, on both scenarios, its median final
test win rate over the seeds is at most 0.05 below the 16x2 median, and its median mean test win rate over the last
five evaluations (200k-500k) is at most 0.05 below too. Otherwise 16x2 stays. Learning per wall-clock second is
reported beside it but does not decide (the runs share the machine two at a time).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RUNS = ROOT / "runs" / "update_ratio"
RESULTS = ROOT / "experiments" / "update_ratio_results.json"
SETTINGS = {"16x2": (16, 2), "16x1": (16, 1), "32x1": (32, 1)}
WALL_MATCHED = {"16x1-1M": (16, 1, 1_000_000)}  # setting: (worlds, updates per rollout, budget)
SCENARIOS = ("2s3z", "3s5z")
SEEDS = (0, 1, 2)
BUDGET = 500_000
EVAL_INTERVAL = 25_000
TAIL_EVALS = 5


def run_dir(scenario: str, setting: str, seed: int) -> Path:
    return RUNS / scenario / setting / f"seed{seed}"


def command(scenario: str, setting: str, seed: int) -> list[str]:
    worlds, updates, budget = WALL_MATCHED[setting] if setting in WALL_MATCHED else (*SETTINGS[setting], BUDGET)
    return [
        sys.executable,
        "-m",
        "stsr_train",
        "train",
        "--scenario",
        scenario,
        "--method",
        "stsr",
        "--seed",
        str(seed),
        "--budget-steps",
        str(budget),
        "--eval-interval-steps",
        str(EVAL_INTERVAL),
        "--eval-episodes",
        "32",
        "--num-worlds",
        str(worlds),
        "--learner.updates-per-rollout",
        str(updates),
        "--torch-threads",
        "1",
        "--no-progress",
        "--run-dir",
        str(run_dir(scenario, setting, seed)),
    ]


def run_one(job: tuple[str, str, int]) -> str:
    scenario, setting, seed = job
    out = run_dir(scenario, setting, seed)
    if (out / "final_eval.json").exists():
        return f"{scenario} {setting} seed{seed}: already complete"
    out.mkdir(parents=True, exist_ok=True)
    with (out.parent / f"seed{seed}.log").open("w") as log:
        code = subprocess.call(command(scenario, setting, seed), stdout=log, stderr=subprocess.STDOUT, cwd=ROOT)
    return f"{scenario} {setting} seed{seed}: exit {code}"


def summarise() -> dict[str, object]:
    table: dict[str, dict[str, object]] = {}
    for scenario in SCENARIOS:
        for setting in [*SETTINGS, *WALL_MATCHED]:
            finals, tails, walls, curves = [], [], [], []
            for seed in SEEDS:
                out = run_dir(scenario, setting, seed)
                if not (out / "final_eval.json").exists():
                    continue
                summary = json.loads((out / "final_eval.json").read_text())
                with (out / "eval.csv").open() as f:
                    rows = list(csv.DictReader(f))
                wins = [float(r["test_win_rate"]) for r in rows]
                finals.append(summary["final_eval"]["win_rate"])
                tails.append(float(np.mean(wins[-TAIL_EVALS:])))
                walls.append(summary["wall_s"])
                curves.append(
                    [[int(r["env_step"]), float(r["test_win_rate"]), round(float(r["wall_s"]), 1)] for r in rows]
                )
            table[f"{scenario} {setting}"] = {
                "seeds": len(finals),
                "final_win_rate": finals,
                "final_win_rate_median": float(np.median(finals)) if finals else None,
                "tail_win_rate": [round(x, 3) for x in tails],
                "tail_win_rate_median": float(np.median(tails)) if tails else None,
                "wall_s": walls,
                "curves_env_step_win_rate_wall_s": curves,
            }
    # learning per wall-clock second: each setting's win rate at the last evaluation before each setting's median wall
    # time (the runs shared the machine two at a time, so these are rough)
    for scenario in SCENARIOS:
        walls = {st: table[f"{scenario} {st}"]["wall_s"] for st in [*SETTINGS, *WALL_MATCHED]}
        marks = sorted({round(float(np.median(w))) for w in walls.values() if w})  # type: ignore[arg-type]
        for setting in [*SETTINGS, *WALL_MATCHED]:
            row = table[f"{scenario} {setting}"]
            curves = row["curves_env_step_win_rate_wall_s"]
            row["win_rate_at_wall_s"] = {
                str(mark): [_last_before(curve, mark) for curve in curves]  # type: ignore[attr-defined]
                for mark in marks
            }
    return {"command": "python experiments/update_ratio.py", "budget_steps": BUDGET, "table": table}


def _last_before(curve: list[list[float]], wall: float) -> float | None:
    """Win rate of the last evaluation made at or before `wall` seconds (None if there is none)."""
    earlier = [point[1] for point in curve if point[2] <= wall]
    return earlier[-1] if earlier else None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--report", action="store_true", help="only summarise the finished runs")
    parser.add_argument("--parallel", type=int, default=2, help="runs at a time (default 2: one per core)")
    parser.add_argument("--wall-matched", action="store_true", help="run the follow-up (16x1 for 1M steps) only")
    args = parser.parse_args()
    if not args.report:
        os.environ.setdefault("OMP_NUM_THREADS", "1")
        # longest runs first so that the pool drains evenly
        settings = list(WALL_MATCHED) if args.wall_matched else list(SETTINGS)
        jobs = [(sc, st, seed) for st in settings for sc in reversed(SCENARIOS) for seed in SEEDS]
        with ThreadPoolExecutor(args.parallel) as pool:
            for line in pool.map(run_one, jobs):
                print(line, flush=True)
    RESULTS.write_text(json.dumps(summarise(), indent=1) + "\n")
    for key, row in summarise()["table"].items():  # type: ignore[attr-defined]
        print(
            f"{key:14s} seeds={row['seeds']} final={row['final_win_rate_median']} tail={row['tail_win_rate_median']}"
            f" wall={row['wall_s']}"
        )


if __name__ == "__main__":
    main()
