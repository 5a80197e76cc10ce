"""Simulator speed: the batched core (B=256) against the same core stepped one world at a time, and the ParallelEnv.

    python bench/bench_sim.py            # writes bench/results/sim.json

Random valid actions on 3s5z_vs_3s6z. "full" timings include what a training rollout reads every step
(observations, masks, state); "step_and_masks" only what a random player needs. Done worlds are reset as a batch.
Each figure is given as wall-clock and as CPU time of this process (the machines are shared: CPU time is what one
core delivers when it is not taken by others). The JIT compiles (or loads its cache) before timing starts.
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


def _timed(run: object, work: int) -> dict[str, float]:
    wall, cpu = time.perf_counter(), time.process_time()
    run()  # type: ignore[operator]
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    return {"wall": round(work / wall), "cpu": round(work / cpu)}


def _core(scenario: str, num_worlds: int, steps: int, full: bool) -> dict[str, float]:
    core = SkirmishCore(scenario, num_worlds)
    policy = RandomPolicy(0)
    episode = [0]

    def run(n: int) -> None:
        core.reset(list(range(num_worlds)))
        for _ in range(n):
            masks = core.action_masks()
            if full:
                core.observations()
                core.state()
            core.step(policy({}, masks))
            if core.done.all():
                episode[0] += 1
                core.reset(list(range(episode[0] * num_worlds, (episode[0] + 1) * num_worlds)))

    run(5)  # compile / load the kernels
    return _timed(lambda: run(steps), num_worlds * steps)


def _parallel_env(scenario: str, steps: int) -> dict[str, float]:
    env = sim_node.parallel_env(scenario=scenario)
    rng = np.random.default_rng(0)

    def run(n: int) -> None:
        _, infos = env.reset(seed=0)
        for i in range(n):
            actions = {}
            for agent in env.agents:
                valid = np.flatnonzero(infos[agent]["action_mask"])
                actions[agent] = int(valid[int(rng.integers(len(valid)))])
            _, _, _, _, infos = env.step(actions)
            if not env.agents:
                _, infos = env.reset(seed=i + 1)

    run(5)
    return _timed(lambda: run(steps), steps)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--scenario", default="3s5z_vs_3s6z")
    parser.add_argument("--worlds", type=int, default=256)
    parser.add_argument("--steps", type=int, default=400, help="batched steps per measurement")
    parser.add_argument("--out", type=Path, default=Path("bench/results/sim.json"))
    options = parser.parse_args()
    B, steps = options.worlds, options.steps
    batched_full = _core(options.scenario, B, steps, full=True)
    batched_step = _core(options.scenario, B, steps, full=False)
    # baseline: the same core with one world (what stepping B envs one by one gives per world-step)
    single_full = _core(options.scenario, 1, steps * 10, full=True)
    parallel_env = _parallel_env(options.scenario, steps * 10)
    results = {
        "scenario": options.scenario,
        "num_worlds": B,
        "batched_world_steps_per_s_full": batched_full,
        "batched_world_steps_per_s_step_and_masks": batched_step,
        "baseline_one_world_core_steps_per_s_full": single_full,
        "speedup_batched_vs_one_world_full_cpu": round(batched_full["cpu"] / single_full["cpu"], 1),
        "parallel_env_steps_per_s": parallel_env,
        "reference_jax_smax_batched_256_steps_per_s": 12600,
        "targets": {"batched_world_steps_per_s": 150000, "parallel_env_steps_per_s": 5000},
        "machine": f"{platform.machine()}, {os.cpu_count()} cpus, python {platform.python_version()}, "
        f"numpy {np.__version__}, one process",
        "load_average_1min_at_end": round(os.getloadavg()[0], 2),
        "command": "python bench/bench_sim.py",
    }
    options.out.parent.mkdir(parents=True, exist_ok=True)
    options.out.write_text(json.dumps(results, indent=2) + "\n")
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
