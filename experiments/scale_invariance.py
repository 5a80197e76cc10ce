"""Do training outcomes depend on the scale of the env's reward? The evidence for issue 11's reward scaling.

    python experiments/scale_invariance.py           # hours; writes experiments/scale_invariance_results.json
    python experiments/scale_invariance.py --report  # only rebuild the table from the finished runs
    python experiments/scale_invariance.py --smoke   # tiny budget, one seed, 2s3z only: checks the script works

Declared 2026-12-15 16:40 UTC, before any run of it:

Settings. STSR and QMIX, all settings at the config defaults, on our 2s3z and 3s5z, with every env reward multiplied
by 0.01, 1 and 100 (`RewardScaledEnv` below wraps the skirmish env; observations, masks and wins are untouched), seeds
0, 1, 2, 500k env steps, greedy evaluation of 32 episodes every 25k steps. Variant "new" is the code as committed
(TrainConfig.normalization and intrinsic.relative_to_reward at their defaults: reward scaling, observation and state
normalisation, intrinsic coefficients relative to the scaled reward). Variant "old" switches all four off, which is
the learner before issue 11 up to floating-point rounding (the order of the intrinsic sum, QMIX's per-type
embedding), at x0.01 and x1: the before/after rows of the same table. Two runs at a time, one torch thread each
(the two cores).

Pass rule (fixed before the runs): for each scenario and method, the "new" median final test win rate over the seeds
at x0.01 and at x100 each lies within 0.1 of the "new" x1 median. The "old" rows are reported beside it and decide
nothing. Every run is resumable: an interrupted call picks each run up from its last checkpoint (the trainer's exact
resume), and finished runs are skipped.

Results outlive the machine (added 2026-12-15 19:20 UTC, before the first full run; nothing about the runs changed):
a finished run's compact artefacts (config.json, eval.csv, final_eval.json, experiment.json, a metrics summary and
COMPLETE.json with the code commit it ran on) are copied to experiments/scale_invariance/runs/<scenario>/<method>/
<variant>-x<scale>/seed<k>/ and committed at once (only that folder); a job whose COMPLETE.json is committed is done
on any clone, and the table is built from those folders. Jobs run in this order: every "new" run first (the pass
rule needs only those), 3s5z before 2s3z, then the "old" rows.

Addition of 2026-12-15 21:10 UTC, after the first 25 runs (3s5z STSR passed; 3s5z QMIX and 2s3z STSR x0.01 failed)
and before any run of it; the pass rule and every job above are unchanged. The committed metrics show the reward
handling exact until float32 rounding of the multiplies splits the trajectories (same TD loss at 12.6k steps, apart
by 50k), so each scale is in effect another trajectory of the same seed. To measure what rounding alone does to the
final medians, a "control" variant trains exactly as "new" at reward x1.000001 (float32 1.00000095: a change of the
same kind as the x0.01 multiply, far below any scale effect), 3 seeds, both maps and methods, run after the "new"
jobs and before the "old" ones. Its distance from the "new" x1 median is reported as `rounding_spread`; it decides
nothing, it says how to read a fail.

Addition of 2026-12-16 18:10 UTC, before any run of it; the pass rule and every job above are unchanged. Scaling a
float by a power of two is exact, so at x2^-7 and x2^7 the env rewards differ from x1's only by that factor, and a
learner whose reward handling is scale-free must then train exactly as at x1: the same weights bit for bit, the same
evaluation win rates, returns times the factor (a 20k-step check on this machine found every network tensor
identical at x2^-7, x1 and x2^7; tests/unit/test_train_reward_scale_exact.py checks it in CI). Variant "pow2" trains
as "new" at x0.0078125 and x128, seed 0 only, both maps and methods, after the control and before the "old" rows;
it is reported as `pow2_identical` (each run's evaluation rows against new x1 seed 0's; the x1 runs were made on
an earlier machine, so a difference can also come from the machine's floating point) and decides nothing.

Status: declared and smoke-tested only (docs/TRAINING.md); the full runs are pending.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import sys
from pathlib import Path

import numpy as np
import numpy.typing as npt

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from lab.committed_runs import experiment_parser, is_complete, run_script_jobs, training_jobs  # noqa: E402
from stsr_ros.contract import StepOutput, TeamEnv, TeamSpec  # noqa: E402

RUNS = ROOT / "runs" / "scale_invariance"
"""Scratch directories of the runs (git-ignored: checkpoints, replay, full logs)."""
ARTEFACTS = ROOT / "experiments" / "scale_invariance" / "runs"
"""Committed compact artefacts of finished runs: what says a job is done, on any clone."""
RESULTS = ROOT / "experiments" / "scale_invariance_results.json"
SCENARIOS = ("2s3z", "3s5z")
METHODS = ("stsr", "qmix")
SCALES = (0.01, 1.0, 100.0)
CONTROL_SCALE = 1.000001
POW2_SCALES = (2.0**-7, 2.0**7)
# variant: the reward scales it runs at ("control" and "pow2" train as "new"; see the docstring's additions)
VARIANTS = {"new": SCALES, "control": (CONTROL_SCALE,), "pow2": POW2_SCALES, "old": (0.01, 1.0)}
SEEDS = (0, 1, 2)
VARIANT_SEEDS = {"pow2": (0,)}
"""Variants that run on fewer seeds than SEEDS (they decide nothing; medians need every seed)."""
BUDGET = 500_000
EVAL_INTERVAL = 25_000
TOLERANCE = 0.1


class RewardScaledEnv:
    """A TeamEnv whose rewards are the wrapped env's times `reward_scale`; everything else passes through."""

    def __init__(self, env: TeamEnv, reward_scale: float) -> None:
        self.env = env
        self.reward_scale = reward_scale
        self.spec: TeamSpec = env.spec
        self.num_worlds: int = env.num_worlds

    def reset(self, seeds: list[int]) -> None:
        self.env.reset(seeds)

    def observations(self) -> dict[str, npt.NDArray[np.float32]]:
        return self.env.observations()

    def action_masks(self) -> dict[str, npt.NDArray[np.bool_]]:
        return self.env.action_masks()

    def state(self) -> npt.NDArray[np.float32]:
        return self.env.state()

    def step(self, actions: dict[str, npt.NDArray[np.int64]]) -> StepOutput:
        out = self.env.step(actions)
        return dataclasses.replace(out, reward=(out.reward * np.float32(self.reward_scale)).astype(np.float32))


@dataclasses.dataclass(frozen=True)
class Job:
    scenario: str
    method: str
    variant: str
    scale: float
    seed: int

    def run_dir(self, root: Path) -> Path:
        return root / self.scenario / self.method / f"{self.variant}-x{self.scale:.7g}" / f"seed{self.seed}"


def train_one(job: Job, root: Path, budget: int, eval_interval: int) -> None:
    """One run in this process (resumes from its checkpoints when it was interrupted)."""
    from stsr_train.config import TrainConfig  # noqa: PLC0415 - torch only for a run, not for --report
    from stsr_train.envs import make_env  # noqa: PLC0415 - torch only for a run, not for --report
    from stsr_train.running.trainer import train  # noqa: PLC0415 - torch only for a run, not for --report

    config = TrainConfig(
        scenario=job.scenario,
        method=job.method,
        seed=job.seed,
        budget_steps=budget,  # type: ignore[arg-type]
        eval_interval_steps=eval_interval,
        eval_episodes=32,
        torch_threads=1,
        progress=False,
        run_dir=str(job.run_dir(root)),
    )
    if job.variant == "old":
        config.normalization.scale_reward = False
        config.normalization.observations = False
        config.normalization.state = False
        config.intrinsic.relative_to_reward = False
    out = job.run_dir(root)
    out.mkdir(parents=True, exist_ok=True)
    (out / "experiment.json").write_text(json.dumps(dataclasses.asdict(job)) + "\n")  # the wrapper is not in config
    train(config.validate(), env_factory=lambda n: RewardScaledEnv(make_env(job.scenario, n), job.scale))


def train_task(job: dict[str, object], root: str, budget: int, eval_interval: int) -> None:
    """`train_one` of a job given as data: what the lab's worker process calls (``lab.tasks``)."""
    train_one(Job(**job), Path(root), budget, eval_interval)  # type: ignore[arg-type,unused-ignore]


def _key(scenario: str, method: str, variant: str, scale: float) -> str:
    return f"{scenario} {method} {variant} x{scale:.7g}"


def _eval_rows(run: Path) -> list[tuple[int, float, float]]:
    with (run / "eval.csv").open() as f:
        return [(int(r["env_step"]), float(r["test_win_rate"]), float(r["test_return"])) for r in csv.DictReader(f)]


def _pow2_identical(root: Path, jobs: list[Job]) -> dict[str, str]:
    """Each finished pow2 run against new x1 of its seed: identical win rates and returns times the scale?"""
    out = {}
    for job in jobs:
        if job.variant != "pow2" or not is_complete(job.run_dir(root)):
            continue
        ref = job.run_dir(root).parents[1] / "new-x1" / f"seed{job.seed}"
        name = f"{job.scenario} {job.method} x{job.scale:.7g} seed{job.seed}"
        if not is_complete(ref):
            out[name] = "pending (new x1 not complete)"
            continue
        got, want = _eval_rows(job.run_dir(root)), _eval_rows(ref)
        steps = [r[0] for r in got] == [r[0] for r in want]
        wins = [r[1] for r in got] == [r[1] for r in want]
        returns = all(
            math.isclose(g[2], w[2] * job.scale, rel_tol=1e-5, abs_tol=1e-6) for g, w in zip(got, want, strict=False)
        )
        if steps and wins and returns:
            out[name] = f"identical: {len(got)} evaluations, same win rates, returns x{job.scale:.7g}"
        else:
            first = next((g[0] for g, w in zip(got, want, strict=False) if g[:2] != w[:2]), None)
            out[name] = f"differs (env steps equal: {steps}, win rates equal: {wins}, first differing row: {first})"
    return out


def summarise(root: Path, jobs: list[Job], budget: int) -> dict[str, object]:
    wins: dict[str, list[float]] = {}
    returns: dict[str, list[float]] = {}
    seeds: dict[str, list[int]] = {}
    for job in jobs:
        key = _key(job.scenario, job.method, job.variant, job.scale)
        wins.setdefault(key, [])
        returns.setdefault(key, [])
        seeds.setdefault(key, [])
        final = job.run_dir(root) / "final_eval.json"  # root: the committed artefacts
        if final.exists():
            summary = json.loads(final.read_text())["final_eval"]
            wins[key].append(float(summary["win_rate"]))
            returns[key].append(float(summary["mean_return"]))
            seeds[key].append(job.seed)
    # a median only over every declared seed: a verdict on part of the seeds would be another rule
    n_seeds = len({job.seed for job in jobs})
    median = {key: float(np.median(values)) if len(values) == n_seeds else None for key, values in wins.items()}
    table = {
        key: {
            "seeds": seeds[key],
            "final_win_rate": wins[key],
            "final_return": returns[key],
            "final_win_rate_median": median[key],
        }
        for key in wins
    }
    verdicts = {}
    for scenario in sorted({job.scenario for job in jobs}):
        for method in METHODS:
            ref = median.get(_key(scenario, method, "new", 1.0))
            for scale in (0.01, 100.0):
                got = median.get(_key(scenario, method, "new", scale))
                name = f"{scenario} {method} x{scale:g}"
                if ref is None or got is None:
                    verdicts[name] = "pending"
                else:
                    verdicts[name] = "pass" if abs(got - ref) <= TOLERANCE else "fail"
    spread = {}
    for scenario in sorted({job.scenario for job in jobs}):
        for method in METHODS:
            ref = median.get(_key(scenario, method, "new", 1.0))
            got = median.get(_key(scenario, method, "control", CONTROL_SCALE))
            spread[f"{scenario} {method}"] = None if ref is None or got is None else round(abs(got - ref), 4)
    complete = [v for v in verdicts.values() if v != "pending"]
    return {
        "pow2_identical": _pow2_identical(root, jobs),
        "command": "python experiments/scale_invariance.py",
        "budget_steps": budget,
        "pass_rule": f"new median final test win rate at x0.01 and x100 within {TOLERANCE} of new x1",
        "verdicts": verdicts,
        "rounding_spread": spread,
        "passed": bool(complete) and len(complete) == len(verdicts) and all(v == "pass" for v in complete),
        "table": table,
    }


def main() -> None:
    smoke = "2s3z, seed 0, 3000 env steps, into runs/ only"
    args = experiment_parser(__doc__.split("\n\n")[0], smoke).parse_args()
    scenarios: tuple[str, ...] = SCENARIOS
    seeds: tuple[int, ...] = SEEDS
    root, budget, interval, results = RUNS, BUDGET, EVAL_INTERVAL, RESULTS
    if args.smoke:
        scenarios, seeds, budget, interval = ("2s3z",), (0,), 3000, 1500
        root = ROOT / "runs" / "scale_invariance_smoke"
        results = root / "results.json"
    jobs = [
        Job(sc, m, variant, scale, seed)
        for variant, scales in VARIANTS.items()
        for sc in reversed(scenarios)
        for m in METHODS
        for scale in scales
        for seed in seeds
        if seed in VARIANT_SEEDS.get(variant, seeds)
    ]
    artefacts = ARTEFACTS if not args.smoke else root / "artefacts"
    if not args.report:
        os.environ.setdefault("OMP_NUM_THREADS", "1")
        runner_jobs = training_jobs(
            __file__, jobs, root=root, artefacts=artefacts, budget=budget, eval_interval=interval
        )
        run_script_jobs(runner_jobs, args.parallel, script=__file__, commit_root=None if args.smoke else artefacts)
    summary = summarise(artefacts, jobs, budget)
    results.parent.mkdir(parents=True, exist_ok=True)
    results.write_text(json.dumps(summary, indent=1) + "\n")
    for key, row in summary["table"].items():  # type: ignore[attr-defined]
        print(
            f"{key:28s} seeds={row['seeds']} final win rates={row['final_win_rate']} "
            f"median={row['final_win_rate_median']}"
        )
    print(json.dumps(summary["verdicts"]), "passed" if summary["passed"] else "not passed (or pending)")
    print(f"written: {results}")


if __name__ == "__main__":
    main()
