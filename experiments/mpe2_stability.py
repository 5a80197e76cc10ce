"""Do STSR and QMIX stay stable on mpe2 tasks whose agent types differ in size? Issue 11's before/after evidence.

    python experiments/mpe2_stability.py           # about 2 h on 2 cores; writes mpe2_stability_results.json
    python experiments/mpe2_stability.py --report  # only rebuild the table from the committed runs
    python experiments/mpe2_stability.py --smoke   # tiny budget, one seed, one task: checks the script works

Declared 2026-12-15 20:20 UTC, before any run of it:

Settings. STSR and QMIX at the config defaults on two mpe2 tasks (max_cycles=25) whose agents are of types with
different observation and action sizes, through the PettingZoo adapter with its defaults (types from the name
prefixes, reward="auto"): simple_world_comm_v3 (leadadversary 34/20, adversary 34/5, agent 28/5; individual rewards,
summed into the team reward) and simple_speaker_listener_v4 (speaker 3/3, listener 11/5; one shared team reward);
seeds 0, 1, 2; 100k env steps; greedy evaluation of 32 episodes (seeds 1000000 + k) every 10k steps and at the end.
Variant "new" is the code as committed; variant "old" switches off reward scaling, observation and state
normalisation and the relative intrinsic coefficients (`normalization.scale_reward/observations/state`,
`intrinsic.relative_to_reward`), which is the learner before issue 11 up to floating-point rounding. Random play: the
same 32 evaluation episodes with uniformly random allowed actions, measured by this script (numpy seed 0).

Pass rule (fixed before the runs), for the "new" variant, on every task, method and seed: (1) the final greedy test
return is at least random play's mean return on the same episodes; (2) after the trainer's Q-check warm-up
(`learner.q_check_after_steps`, 50k env steps) no logged update has mean |Q_tot| and the batch's mean |observed
discounted return| more than 10x apart (max `q_return_ratio` of metrics.csv <= 10, kept in checks.json). The "old"
rows are reported beside it and decide nothing.

Results outlive the machine: each finished run's compact artefacts (config.json, eval.csv, final_eval.json,
experiment.json, checks.json, a metrics summary, COMPLETE.json with the code commit) are committed under
experiments/mpe2_stability/runs/<task>/<method>/<variant>/seed<k>/ as it finishes
(`lab.committed_runs`); a job whose COMPLETE.json is committed is done on any clone. Jobs run
"new" first, then "old".

Status: all 24 runs done 2026-12-16; the rule passes (docs/TRAINING.md, "Reward and input scale").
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

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from lab.committed_runs import COPIED, experiment_parser, is_complete, run_script_jobs, training_jobs  # noqa: E402

RUNS = ROOT / "runs" / "mpe2_stability"
ARTEFACTS = ROOT / "experiments" / "mpe2_stability" / "runs"
RESULTS = ROOT / "experiments" / "mpe2_stability_results.json"
TASKS = {
    "simple_world_comm": "mpe2.simple_world_comm_v3:parallel_env",
    "simple_speaker_listener": "mpe2.simple_speaker_listener_v4:parallel_env",
}
ENV_KWARGS = {"max_cycles": 25}
METHODS = ("stsr", "qmix")
VARIANTS = ("new", "old")
SEEDS = (0, 1, 2)
BUDGET = 100_000
EVAL_INTERVAL = 10_000
EVAL_EPISODES = 32
EVAL_SEED = 1_000_000
Q_RATIO = 10.0
FILES = (*COPIED, "checks.json")


@dataclasses.dataclass(frozen=True)
class Job:
    task: str
    method: str
    variant: str
    seed: int

    def run_dir(self, root: Path) -> Path:
        return root / self.task / self.method / self.variant / f"seed{self.seed}"


def q_checks(metrics_csv: Path, after_steps: int) -> dict[str, float | int | None]:
    """The largest logged Q/return ratio after the warm-up, and how many logged updates exceeded the rule."""
    with metrics_csv.open(newline="") as f:
        rows = [r for r in csv.DictReader(f) if r.get("q_return_ratio") and float(r["env_step"]) >= after_steps]
    ratios = [float(r["q_return_ratio"]) for r in rows]
    return {
        "after_env_steps": after_steps,
        "rows": len(ratios),
        "max_q_return_ratio": max(ratios) if ratios else None,  # None: no update after the warm-up was logged
        "rows_over_rule": sum(r > Q_RATIO for r in ratios),
    }


def train_one(job: Job, root: Path, budget: int, eval_interval: int) -> None:
    """One run in this process (resumes from its checkpoints when it was interrupted)."""
    from stsr_train.config import TrainConfig  # noqa: PLC0415 - torch only for a run, not for --report
    from stsr_train.running.trainer import train  # noqa: PLC0415 - torch only for a run, not for --report

    config = TrainConfig(
        scenario=TASKS[job.task],
        env_kwargs=dict(ENV_KWARGS),
        method=job.method,  # type: ignore[arg-type]
        seed=job.seed,
        budget_steps=budget,
        eval_interval_steps=eval_interval,
        eval_episodes=EVAL_EPISODES,
        eval_seed=EVAL_SEED,
        torch_threads=1,
        progress=False,
        run_dir=str(job.run_dir(root)),  # type: ignore[arg-type]
    )
    if job.variant == "old":
        config.normalization.scale_reward = False
        config.normalization.observations = False
        config.normalization.state = False
        config.intrinsic.relative_to_reward = False
    out = job.run_dir(root)
    out.mkdir(parents=True, exist_ok=True)
    (out / "experiment.json").write_text(json.dumps(dataclasses.asdict(job)) + "\n")
    train(config.validate())
    checks = q_checks(out / "metrics.csv", config.learner.q_check_after_steps)
    (out / "checks.json").write_text(json.dumps(checks, indent=1) + "\n")


def train_task(job: dict[str, object], root: str, budget: int, eval_interval: int) -> None:
    """`train_one` of a job given as data: what the lab's worker process calls (``lab.tasks``)."""
    train_one(Job(**job), Path(root), budget, eval_interval)  # type: ignore[arg-type,unused-ignore]


def random_play(task: str, episodes: int = EVAL_EPISODES) -> float:
    """Mean team return of uniformly random allowed actions on the evaluation episodes (as the adapter sums it)."""
    import logging  # noqa: PLC0415 - torch only for a run, not for --report

    from stsr_train.envs import make_env  # noqa: PLC0415 - torch only for a run, not for --report

    logging.getLogger("stsr_train.envs.pettingzoo_batch").setLevel(logging.ERROR)
    env = make_env(TASKS[task], episodes, dict(ENV_KWARGS))
    rng = np.random.default_rng(0)
    env.reset([EVAL_SEED + k for k in range(episodes)])
    total = np.zeros(episodes)
    for _ in range(env.spec.episode_limit):
        actions = {
            name: np.argmax(np.where(mask, rng.random(mask.shape), -1.0), axis=-1)
            for name, mask in env.action_masks().items()
        }
        out = env.step(actions)
        total += out.reward
        if (out.terminated | out.truncated).all():
            break
    return float(total.mean())


def summarise(artefacts: Path, jobs: list[Job]) -> dict[str, object]:
    table: dict[str, dict[str, list[float]]] = {}
    for job in jobs:
        key = f"{job.task} {job.method} {job.variant}"
        row = table.setdefault(key, {"seeds": [], "final_return": [], "max_q_return_ratio": []})
        folder = job.run_dir(artefacts)
        if is_complete(folder):
            final = json.loads((folder / "final_eval.json").read_text())["final_eval"]
            checks = json.loads((folder / "checks.json").read_text())
            row["seeds"].append(job.seed)
            row["final_return"].append(float(final["mean_return"]))
            ratio = checks["max_q_return_ratio"]
            row["max_q_return_ratio"].append(math.inf if ratio is None else float(ratio))  # unchecked fails
    randoms = {task: random_play(task) for task in sorted({job.task for job in jobs})}
    verdicts = {}
    for key, row in table.items():
        task, _, variant = key.split()
        if variant != "new":
            continue
        if len(row["seeds"]) < len({job.seed for job in jobs}):
            verdicts[key] = "pending"
            continue
        above = all(r >= randoms[task] for r in row["final_return"])
        stable = all(q <= Q_RATIO for q in row["max_q_return_ratio"])
        verdicts[key] = "pass" if above and stable else f"fail (above random: {above}, Q within 10x: {stable})"
    return {
        "command": "python experiments/mpe2_stability.py",
        "budget_steps": BUDGET,
        "pass_rule": "new: every seed's final greedy return >= random play's; max q_return_ratio after warm-up <= 10",
        "random_play_return": randoms,
        "verdicts": verdicts,
        "passed": bool(verdicts) and all(v == "pass" for v in verdicts.values()),
        "table": table,
    }


def main() -> None:
    smoke = "one task, STSR and QMIX new, seed 0, 2000 env steps"
    args = experiment_parser(__doc__.split("\n\n")[0], smoke).parse_args()
    tasks, variants, seeds = tuple(TASKS), VARIANTS, SEEDS
    root, artefacts, results, budget, interval = RUNS, ARTEFACTS, RESULTS, BUDGET, EVAL_INTERVAL
    if args.smoke:
        tasks, variants, seeds, budget, interval = ("simple_speaker_listener",), ("new",), (0,), 2000, 1000
        root = ROOT / "runs" / "mpe2_stability_smoke"
        artefacts, results = root / "artefacts", root / "results.json"
    jobs = [Job(t, m, v, s) for v in variants for t in tasks for m in METHODS for s in seeds]
    if not args.report:
        os.environ.setdefault("OMP_NUM_THREADS", "1")
        runner_jobs = training_jobs(
            __file__,
            jobs,
            root=root,
            artefacts=artefacts,
            budget=budget,
            eval_interval=interval,
            files=FILES,
            done_file="checks.json",
        )
        run_script_jobs(runner_jobs, args.parallel, script=__file__, commit_root=None if args.smoke else artefacts)
    summary = summarise(artefacts, jobs)
    results.parent.mkdir(parents=True, exist_ok=True)
    results.write_text(json.dumps(summary, indent=1) + "\n")
    print(json.dumps(summary["verdicts"], indent=1), "passed" if summary["passed"] else "not passed (or pending)")
    print(f"written: {results}")


if __name__ == "__main__":
    main()
