"""Replay buffer memory and sampling time on MMM2 episodes: the compact buffer against the floor and the padded one.

    python bench/bench_buffer.py          # about 3-5 minutes on 2 cores; writes bench/results/buffer.json

1. Episodes: `--episodes` MMM2 episodes played by the simulator with uniformly random available actions (the
   pretraining policy of STSR), 16 worlds per rollout: real episode lengths of that policy.
2. Bytes. The compact `EpisodeBuffer` holding them (`nbytes`: its arrays and per-episode scalars) against
   - the floor: the played steps' arrays at the smallest exact dtypes, nothing padded and nothing twice, computed
     here from the team spec and the lengths alone: float32 obs and state and bool avail at L+1 rows, actions in the
     smallest unsigned type of the type's action count and float32 reward at L rows, 6 bytes of scalars (length,
     terminated, won) per episode (target: compact <= 1.1x the floor);
   - the padded buffer of commit 87e2762 (tests/helpers/padded_buffer.py) holding the same episodes.
3. 5000 episodes: the GB of a 5000-episode buffer, extrapolated linearly from the measured bytes per episode (the
   padded layout's bytes per episode do not depend on the length; the compact one's do), and, with the same formula,
   at the mean greedy episode length of the committed paper_2m MMM2 runs (trained policies play longer episodes).
   Then measured: the process's RSS grows by what a compact buffer of 5000 episodes takes after 10000 inserts (the
   recorded episodes in cycles, so that evicted rows are handed back as in a long run), against its `nbytes`.
4. Sampling: batches of 32 from both buffers holding the same 1000 episodes, drawn with the same RNG seed, timed in
   alternation, first one then the other first (`--samples` pairs, median of the per-pair ratio compact / padded;
   target: <= 1.0, not slower), and
   one QMIX learner update on such a batch (torch's default threads), for scale.
5. RSS of a run: a short real MMM2 QMIX training run (`--run-steps` env steps, the defaults otherwise, replay
   snapshots in the checkpoints on), once with each buffer, each in its own process: its RSS at each checkpoint (the
   buffer then holds every episode of the run so far) and its peak (numba compiling the simulator at start-up).

The load average is recorded before and after: figures of a shared machine are comparable only under similar load.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from stsr_ros.contract import TeamSpec  # noqa: E402
from stsr_train.config import TrainConfig  # noqa: E402
from stsr_train.envs import make_env  # noqa: E402
from stsr_train.method.learner import Learner  # noqa: E402
from stsr_train.method.replay_buffer import EpisodeArrays, EpisodeBuffer  # noqa: E402
from stsr_train.running.rollout import run_episodes  # noqa: E402
from tests.helpers.padded_buffer import PaddedEpisodeBuffer  # noqa: E402

SCENARIO = "MMM2"
WORLDS = 16
BATCH = 32
GB = 1e9

# one short training run in its own process; argv: run_dir, budget, layout ("compact" or "padded"). Its RSS is read
# at each checkpoint (the buffer is full of the run's episodes then); the peak (ru_maxrss) is numba's compilation of
# the simulator at start-up, the same with either buffer.
_RUN = """
import json, resource, sys
sys.path.insert(0, {root!r})
from stsr_train.config import TrainConfig
from stsr_train.running import trainer
from tests.helpers.padded_buffer import PaddedEpisodeBuffer
run_dir, budget, layout = sys.argv[1], int(sys.argv[2]), sys.argv[3]
if layout == "padded":
    trainer.EpisodeBuffer = PaddedEpisodeBuffer
at_checkpoints = []
checkpoint = trainer._checkpoint
def measured(*args, **kwargs):
    status = open("/proc/self/status").read().split("VmRSS:")[1].split()[0]
    at_checkpoints.append(round(int(status) * 1024 / 1e9, 3))
    return checkpoint(*args, **kwargs)
trainer._checkpoint = measured
config = TrainConfig(scenario={scenario!r}, method="qmix", budget_steps=budget, run_dir=run_dir, progress=False,
                     eval_interval_steps=budget, checkpoint_interval_steps=budget // 2, torch_threads=1)
result = trainer.train(config)
peak_gb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 / 1e9
print(json.dumps({{"env_steps": result.env_steps, "rss_gb_at_checkpoints":
                  at_checkpoints, "peak_rss_gb": round(peak_gb, 3)}}))
"""


def _rss_bytes() -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    raise RuntimeError("no VmRSS in /proc/self/status; this benchmark reads Linux's /proc")


def floor_bytes(spec: TeamSpec, lengths: npt.NDArray[np.int64]) -> int:
    """The played steps at the smallest exact dtypes (see the module doc), from the spec and lengths alone."""
    per_obs_row = sum(t.n_agents * (4 * t.obs_size + t.n_actions) for t in spec.types) + 4 * spec.state_size
    per_step = sum(t.n_agents * np.min_scalar_type(t.n_actions - 1).itemsize for t in spec.types) + 4
    return int(((lengths + 1) * per_obs_row + lengths * per_step + 6).sum())


def padded_bytes(buffer: PaddedEpisodeBuffer) -> int:
    store = buffer.storage
    arrays = [*store.obs.values(), *store.avail.values(), *store.actions.values()]
    arrays += [store.state, store.reward, store.terminated, store.filled, store.won]
    return sum(a.nbytes for a in arrays)


def record(episodes: int) -> tuple[TeamSpec, list[EpisodeArrays]]:
    env = make_env(SCENARIO, WORLDS)
    rng = np.random.default_rng(0)
    rollouts = []
    for k in range(-(-episodes // WORLDS)):
        rollouts.append(run_episodes(env, None, list(range(k * WORLDS, (k + 1) * WORLDS)), 1.0, rng).episodes)
    return env.spec, rollouts


def committed_mmm2_length() -> float | None:
    """Mean greedy episode length of the committed paper_2m MMM2 runs' final evaluations (trained policies)."""
    lengths = [
        float(json.loads(path.read_text())["final_eval"]["mean_length"])
        for path in (ROOT / "experiments/campaigns/paper_2m/runs" / SCENARIO).glob("*/*/final_eval.json")
    ]
    return statistics.mean(lengths) if lengths else None


def time_sampling(compact: EpisodeBuffer, padded: PaddedEpisodeBuffer, pairs: int) -> dict[str, Any]:
    ratios, new_s, old_s = [], [], []
    for k in range(pairs):
        timed = {}
        # alternate which goes first, so that neither always meets the caches the other left
        for name in ("compact", "padded") if k % 2 == 0 else ("padded", "compact"):
            buffer = compact if name == "compact" else padded
            start = time.perf_counter()
            buffer.sample(BATCH, np.random.default_rng(k))
            timed[name] = time.perf_counter() - start
        ratios.append(timed["compact"] / timed["padded"])
        new_s.append(timed["compact"])
        old_s.append(timed["padded"])
    return {
        "batch_size": BATCH,
        "pairs": pairs,
        "compact_ms_median": round(1e3 * statistics.median(new_s), 3),
        "padded_ms_median": round(1e3 * statistics.median(old_s), 3),
        "ratio_compact_over_padded_median": round(statistics.median(ratios), 3),
        "target": "<= 1.0 (not slower)",
    }


def update_ms(spec: TeamSpec, buffer: EpisodeBuffer, repeats: int = 5) -> float:
    """Median time of one QMIX learner update on a sampled batch: what a sample's time is a share of."""
    torch.set_num_threads(1)  # the trainer's default (TrainConfig.torch_threads)
    learner = Learner(spec, TrainConfig(scenario=SCENARIO, method="qmix"))
    times = []
    for k in range(repeats):
        batch = buffer.sample(BATCH, np.random.default_rng(k))
        start = time.perf_counter()
        learner.train_step(batch, 0)
        times.append(time.perf_counter() - start)
    return round(1e3 * statistics.median(times), 1)


def run_rss(layout: str, steps: int) -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as tmp:
        code = _RUN.format(root=str(ROOT), scenario=SCENARIO)
        out = subprocess.run(
            [sys.executable, "-c", code, str(Path(tmp) / "run"), str(steps), layout],
            check=True,
            capture_output=True,
            text=True,
            env={**os.environ, "PYTHONPATH": str(ROOT)},
        )
    figures: dict[str, Any] = json.loads(out.stdout.strip().splitlines()[-1])
    return {"layout": layout, **figures}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=256, help="random-policy MMM2 episodes to record")
    parser.add_argument("--samples", type=int, default=200, help="alternating sampling pairs")
    parser.add_argument("--run-steps", type=int, default=6000, help="env steps of each short training run")
    parser.add_argument("--out", type=Path, default=ROOT / "bench/results/buffer.json")
    args = parser.parse_args(argv)
    load_before = os.getloadavg()

    spec, rollouts = record(args.episodes)
    count = sum(r.num_episodes for r in rollouts)
    lengths = np.concatenate([r.lengths for r in rollouts])

    compact, padded = EpisodeBuffer(spec, count), PaddedEpisodeBuffer(spec, count)
    for episodes in rollouts:
        compact.insert(episodes)
        padded.insert(episodes)
    new, floor, old = compact.nbytes, floor_bytes(spec, lengths), padded_bytes(padded)
    per_new, per_old = new / count, old / count
    trained_length = committed_mmm2_length()
    del compact, padded

    # sampling on 1000-episode buffers (the default learner.buffer_episodes) of the recorded episodes, cycled
    capacity = 1000
    compact, padded = EpisodeBuffer(spec, capacity), PaddedEpisodeBuffer(spec, capacity)
    for k in range(-(-capacity // WORLDS)):  # the ring wraps once; both buffers get the same inserts
        compact.insert(rollouts[k % len(rollouts)])
        padded.insert(rollouts[k % len(rollouts)])
    sampling = time_sampling(compact, padded, args.samples)
    sampling["qmix_update_ms_median"] = update_ms(spec, compact)
    del compact, padded
    gc.collect()

    # a compact buffer of 5000 episodes, filled for real twice over (its rows go round their rings several times):
    # RSS growth against nbytes
    before = _rss_bytes()
    full = EpisodeBuffer(spec, 5000)
    inserted = 0
    while inserted < 10_000:
        for episodes in rollouts:
            full.insert(episodes)
            inserted += episodes.num_episodes
    rss_growth = _rss_bytes() - before
    full_nbytes = full.nbytes
    del full
    gc.collect()

    runs = [run_rss(layout, args.run_steps) for layout in ("compact", "padded")]
    trained = (
        {
            "mean_length": round(trained_length, 2),
            "compact_gb": round(5000 * floor_bytes(spec, np.array([round(trained_length)])) * new / floor / GB, 3),
            "padded_gb": round(5000 * per_old / GB, 3),
            "note": "5000 x the floor formula at the committed paper_2m MMM2 runs' mean greedy episode length, times "
            "the compact/floor ratio measured above",
        }
        if trained_length is not None
        else None
    )
    result = {
        "command": "python bench/bench_buffer.py" + "".join(f" {a}" for a in (argv or sys.argv[1:])),
        "machine": {
            "processor": platform.processor() or platform.machine(),
            "usable_cores": len(os.sched_getaffinity(0)),
        },
        "scenario": SCENARIO,
        "team": {t.name: {"agents": t.n_agents, "obs": t.obs_size, "actions": t.n_actions} for t in spec.types},
        "episode_limit": spec.episode_limit,
        "episodes": {
            "policy": "uniformly random available actions (the simulator's real episodes)",
            "count": count,
            "length_mean": round(float(lengths.mean()), 2),
            "length_min_max": [int(lengths.min()), int(lengths.max())],
        },
        "bytes": {
            "compact": new,
            "floor": floor,
            "padded": old,
            "compact_over_floor": round(new / floor, 4),
            "padded_over_compact": round(old / new, 2),
            "target": "compact <= 1.1x floor",
        },
        "buffer_5000_episodes": {
            "compact_gb_extrapolated": round(5000 * per_new / GB, 3),
            "padded_gb_extrapolated": round(5000 * per_old / GB, 3),
            "note": "5000 x the measured bytes per episode at the recorded (random-policy) lengths",
            "at_trained_length": trained,
            "measured_compact_nbytes_gb": round(full_nbytes / GB, 3),
            "measured_rss_growth_gb": round(rss_growth / GB, 3),
            "rss_growth_over_nbytes": round(rss_growth / full_nbytes, 3),
        },
        "sampling": sampling,
        "run_rss": {
            "what": f"RSS at the checkpoints (half way, end) and peak RSS of a {args.run_steps}-step MMM2 QMIX train() "
            "run (defaults, 1000-episode buffer, torch_threads 1), one process per buffer",
            "runs": runs,
        },
        "load_average_1_5_15_before": [round(x, 2) for x in load_before],
        "load_average_1_5_15_after": [round(x, 2) for x in os.getloadavg()],
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
