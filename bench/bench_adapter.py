"""The PettingZoo adapter against the env's own Python loop, on an mpe2 task (simple_world_comm: 3 agent types).

    python bench/bench_adapter.py            # writes bench/results/adapter.json

"raw": the env stepped by hand with random actions, reading nothing but what step returns (the fastest a user's own
loop can be). "adapter, 1 world": `PettingZooBatch` with one world, reading everything a training rollout reads each
step (observations, masks, the mixer's state). "adapter, B worlds": the same with B instances built at once
(`builds="worlds"`). Random actions come from the same generator in all three. Rounds alternate raw and adapter so
that load from other processes hits both alike; the figures are medians over rounds, the ratio is taken per round.
Target (issue 15): adapter >= 0.9x raw for one world, and the batched path ahead of it.
"""

from __future__ import annotations

import argparse
import json
import logging
import platform
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np

from stsr_train.envs import PettingZooBatch, make_env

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


def adapter_loop(steps: int, num_worlds: int) -> float:
    kwargs: dict[str, Any] = {"max_cycles": CYCLES}
    if num_worlds > 1:
        kwargs["builds"] = "worlds"
    batch = make_env(f"{__name__}:worlds" if num_worlds > 1 else FACTORY, num_worlds, kwargs)
    assert isinstance(batch, PettingZooBatch)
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
    return rounds * num_worlds / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=2000, help="env steps per measurement")
    parser.add_argument("--rounds", type=int, default=5, help="alternating rounds")
    parser.add_argument("--worlds", type=int, default=8, help="B of the batched row")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    logging.disable(logging.WARNING)  # the adapter's one-line notice about the reward rule
    raw_loop(200)  # imports, first resets
    adapter_loop(200, 1)
    rows: dict[str, list[float]] = {"raw": [], "adapter_1": [], f"adapter_{args.worlds}": []}
    for _ in range(args.rounds):
        rows["raw"].append(raw_loop(args.steps))
        rows["adapter_1"].append(adapter_loop(args.steps, 1))
        rows[f"adapter_{args.worlds}"].append(adapter_loop(args.steps, args.worlds))
    ratio_1 = [a / r for a, r in zip(rows["adapter_1"], rows["raw"], strict=True)]
    ratio_b = [a / r for a, r in zip(rows[f"adapter_{args.worlds}"], rows["raw"], strict=True)]
    result = {
        "command": "python bench/bench_adapter.py",
        "env": FACTORY,
        "max_cycles": CYCLES,
        "steps_per_measurement": args.steps,
        "rounds": args.rounds,
        "env_steps_per_s_median": {k: round(statistics.median(v)) for k, v in rows.items()},
        "adapter_1_over_raw_median": round(statistics.median(ratio_1), 3),
        f"adapter_{args.worlds}_over_raw_median": round(statistics.median(ratio_b), 3),
        "target": "adapter_1 >= 0.9x raw; batched ahead of raw",
        "machine": f"{platform.machine()}, {platform.python_version()}",
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
