"""The PettingZoo adapter against the env's own Python loop, on an mpe2 task (simple_world_comm: 3 agent types).

    python bench/bench_adapter.py            # writes bench/results/adapter.json

"raw": the env stepped by hand with random actions, reading nothing but what step returns (the fastest a user's own
loop can be). "adapter, 1 world": `PettingZooBatch` with one world, reading everything a training rollout reads each
step (observations, masks, the mixer's state). "adapter, B worlds": the same with B instances built at once
(`builds="worlds"`), stepped one after another in this process. "adapter, B worlds, W workers": the B worlds split
across W env processes stepping at the same time (`workers`, stsr_train/envs/workers.py; default W = the usable
CPUs, at most B). Random actions come from the same generator in all rows. Rounds alternate raw and adapter so
that load from other processes hits both alike; the figures are medians over rounds, the ratio is taken per round.
Target (issue 15): adapter >= 0.9x raw for one world, and the batched path ahead of it. A Python env stepped world
after world cannot beat its own loop in one process (the in-process B-world row measures the adapter's overhead per
world); the batched path is ahead only where the worlds run concurrently, which is what the workers row measures.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import platform
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np

from stsr_train.envs import PettingZooBatch, make_env
from stsr_train.envs.workers import WorkerTeamEnv

RESULTS = Path(__file__).parent / "results" / "adapter.json"
FACTORY = "mpe2.simple_world_comm_v3:parallel_env"
CYCLES = 25


def worlds(num_worlds: int, **kwargs: Any) -> list[Any]:
    """`builds="worlds"` factory: B instances in one call."""
    from mpe2 import simple_world_comm_v3

    return [simple_world_comm_v3.parallel_env(**kwargs) for _ in range(num_worlds)]


def raw_loop(steps: int) -> float:
    from mpe2 import simple_world_comm_v3

    env = simple_world_comm_v3.parallel_env(max_cycles=CYCLES)
    sizes = {a: int(env.action_space(a).n) for a in env.possible_agents}
    rng = np.random.default_rng(0)
    seed = 0
    env.reset(seed=seed)
    start = time.perf_counter()
    for _ in range(steps):
        env.step({a: int(rng.integers(sizes[a])) for a in env.agents})
        if not env.agents:
            seed += 1
            env.reset(seed=seed)
    return steps / (time.perf_counter() - start)


def adapter_loop(steps: int, num_worlds: int, workers: int = 1) -> float:
    kwargs: dict[str, Any] = {"max_cycles": CYCLES}
    if workers > 1:
        kwargs["workers"] = workers  # each worker builds its worlds one by one (the factory path must import there)
    elif num_worlds > 1:
        kwargs["builds"] = "worlds"
    batch = make_env(f"{__name__}:worlds" if "builds" in kwargs else FACTORY, num_worlds, kwargs)
    assert isinstance(batch, WorkerTeamEnv if workers > 1 else PettingZooBatch)
    rng = np.random.default_rng(0)
    seed = 0
    batch.reset(list(range(num_worlds)))
    rounds = max(1, steps // num_worlds)
    start = time.perf_counter()
    for _ in range(rounds):
        batch.observations()
        batch.action_masks()
        batch.state()
        out = batch.step({t.name: rng.integers(t.n_actions, size=(num_worlds, t.n_agents)) for t in batch.spec.types})
        if (out.terminated | out.truncated).all():
            seed += num_worlds
            batch.reset(list(range(seed, seed + num_worlds)))
    rate = rounds * num_worlds / (time.perf_counter() - start)
    if isinstance(batch, WorkerTeamEnv):
        batch.close()
    return rate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=2000, help="env steps per measurement")
    parser.add_argument("--rounds", type=int, default=5, help="alternating rounds")
    parser.add_argument("--worlds", type=int, default=8, help="B of the batched row")
    parser.add_argument("--workers", type=int, default=0, help="W of the workers row (0: the usable CPUs, at most B)")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    workers = args.workers or min(len(os.sched_getaffinity(0)), args.worlds)
    batched = f"adapter_{args.worlds}"
    split = f"adapter_{args.worlds}_workers_{workers}"
    load_at_start = round(os.getloadavg()[0], 2)
    logging.disable(logging.WARNING)  # the adapter's one-line notice about the reward rule
    raw_loop(200)  # imports, first resets
    adapter_loop(200, 1)
    rows: dict[str, list[float]] = {"raw": [], "adapter_1": [], batched: [], split: []}
    for _ in range(args.rounds):
        rows["raw"].append(raw_loop(args.steps))
        rows["adapter_1"].append(adapter_loop(args.steps, 1))
        rows[batched].append(adapter_loop(args.steps, args.worlds))
        rows[split].append(adapter_loop(args.steps, args.worlds, workers))  # worker start-up not timed

    def over_raw(name: str) -> float:
        return round(statistics.median(a / r for a, r in zip(rows[name], rows["raw"], strict=True)), 3)

    result = {
        "command": "python bench/bench_adapter.py",
        "env": FACTORY,
        "max_cycles": CYCLES,
        "steps_per_measurement": args.steps,
        "rounds": args.rounds,
        "env_steps_per_s_median": {k: round(statistics.median(v)) for k, v in rows.items()},
        "adapter_1_over_raw_median": over_raw("adapter_1"),
        f"{batched}_over_raw_median": over_raw(batched),
        f"{split}_over_raw_median": over_raw(split),
        "target": "adapter_1 >= 0.9x raw; batched (with workers) ahead of raw",
        "cpus": len(os.sched_getaffinity(0)),
        "load_average_1min_at_start": load_at_start,
        "machine": f"{platform.machine()}, {platform.python_version()}",
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
