"""Simulator speed: the batched core (B=256) against the same core stepped one world at a time, and the ParallelEnv.

    python bench/bench_sim.py            # writes bench/results/sim.json

Random valid actions on 3s5z_vs_3s6z. "full" timings include what a training rollout reads every step
(observations, masks, state); "step+masks" only what a random player needs. Done worlds are reset as a batch.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

import sim_node
from sim_node.core import SkirmishCore
from sim_node.heuristic import RandomPolicy


def _core_rate(scenario: str, num_worlds: int, steps: int, full: bool) -> float:
    core = SkirmishCore(scenario, num_worlds)
    policy = RandomPolicy(0)
    episode = 0
    core.reset(list(range(num_worlds)))
    start = time.perf_counter()
    for _ in range(steps):
        masks = core.action_masks()
        if full:
            core.observations()
            core.state()
        core.step(policy({}, masks))
        if core.done.all():
            episode += 1
            core.reset(list(range(episode * num_worlds, (episode + 1) * num_worlds)))
    return num_worlds * steps / (time.perf_counter() - start)


def _parallel_env_rate(scenario: str, steps: int) -> float:
    env = sim_node.parallel_env(scenario=scenario)
    rng = np.random.default_rng(0)
    _, infos = env.reset(seed=0)
    start = time.perf_counter()
    for i in range(steps):
        actions = {a: int(rng.choice(np.flatnonzero(infos[a]["action_mask"]))) for a in env.agents}
        _, _, _, _, infos = env.step(actions)
        if not env.agents:
            _, infos = env.reset(seed=i + 1)
    return steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--scenario", default="3s5z_vs_3s6z")
    parser.add_argument("--worlds", type=int, default=256)
    parser.add_argument("--steps", type=int, default=400, help="batched steps per measurement")
    parser.add_argument("--out", type=Path, default=Path("bench/results/sim.json"))
    options = parser.parse_args()
    B = options.worlds
    batched_full = _core_rate(options.scenario, B, options.steps, full=True)
    batched_step = _core_rate(options.scenario, B, options.steps, full=False)
    # baseline: the same core with one world, stepped as many world-steps (what a per-env loop would do)
    single_full = _core_rate(options.scenario, 1, options.steps * 4, full=True)
    single_step = _core_rate(options.scenario, 1, options.steps * 4, full=False)
    parallel_env = _parallel_env_rate(options.scenario, options.steps * 4)
    results = {
        "scenario": options.scenario,
        "num_worlds": B,
        "batched_world_steps_per_s_full": round(batched_full),
        "batched_world_steps_per_s_step_and_masks": round(batched_step),
        "baseline_one_world_core_steps_per_s_full": round(single_full),
        "baseline_one_world_core_steps_per_s_step_and_masks": round(single_step),
        "speedup_batched_vs_one_world_full": round(batched_full / single_full, 1),
        "parallel_env_steps_per_s": round(parallel_env),
        "reference_jax_smax_batched_256_steps_per_s": 12600,
        "targets": {"batched_world_steps_per_s": 150000, "parallel_env_steps_per_s": 5000},
        "machine": f"{platform.processor() or platform.machine()}, python {platform.python_version()}, "
        f"numpy {np.__version__}, one process",
        "load_average_1min_at_end": round(os.getloadavg()[0], 2),
        "command": "python bench/bench_sim.py",
    }
    options.out.parent.mkdir(parents=True, exist_ok=True)
    options.out.write_text(json.dumps(results, indent=2) + "\n")
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
