"""Training throughput of the batched trainer against a pymarl-style loop, and the cost of one learner update.

    python bench/bench_train.py            # about 3-4 minutes on 2 cores; writes bench/results/train.json

1. End-to-end `train()` on 3s5z (STSR, default settings: 16 worlds, 2 updates per rollout, forward-model pretraining
   and greedy evaluation included) against the same harness run pymarl-style (one world, one update per episode),
   plus a throughput-oriented setting (32 worlds, one update per rollout). Env steps are summed over worlds.
2. One learner update on 32 episodes of 3s5z_vs_3s6z for STSR and QMIX (timed without the profiler), and a
   cProfile breakdown of where it goes (profiled separately; cProfile adds overhead to the small calls).
"""

from __future__ import annotations

import argparse
import cProfile
import inspect
import json
import platform
import pstats
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from stsr_train.buffer import EpisodeBatch  # noqa: E402
from stsr_train.config import TrainConfig  # noqa: E402
from stsr_train.env_factory import build_env  # noqa: E402
from stsr_train.intrinsic import compute_intrinsic_rewards  # noqa: E402
from stsr_train.learner import Learner, td_lambda_targets  # noqa: E402
from stsr_train.mixers import QMixer  # noqa: E402
from stsr_train.networks import AgentNetwork  # noqa: E402
from stsr_train.rollout import run_episodes  # noqa: E402
from stsr_train.trainer import train  # noqa: E402

# (label, functions): cumulative cProfile time of exactly these functions (nested calls are inside, not added)
PARTS = (
    ("forward_model_update (Eq. 1, predictor branch)", (Learner.forward_model_update,)),
    ("compute_intrinsic_rewards (Eqs. 2-3)", (compute_intrinsic_rewards,)),
    ("agent network unroll (online + target)", (AgentNetwork.forward,)),
    ("QMIX mixer (online + target) and p_i^m", (QMixer.forward, QMixer.agent_weights)),
    ("td_lambda_targets", (td_lambda_targets,)),
    ("backward of the TD loss", (torch.Tensor.backward,)),
    ("optimizer step (Adam)", (torch.optim.Adam.step,)),
    ("clip_grad_norm_", (torch.nn.utils.clip_grad_norm_,)),
)


def _code_key(function: object) -> tuple[str, int, str]:
    code = inspect.unwrap(function).__code__  # type: ignore[arg-type, attr-defined]
    return (code.co_filename, code.co_firstlineno, code.co_name)


def end_to_end(label: str, method: str, budget: int, **overrides: int) -> dict[str, object]:
    with tempfile.TemporaryDirectory() as tmp:
        config = TrainConfig(scenario="3s5z", method=method, budget_steps=budget, run_dir=tmp, progress=False,  # type: ignore[arg-type]
                             eval_interval_steps=10**9, checkpoint_interval_steps=10**9, eval_episodes=8)  # fmt: skip
        for key, value in overrides.items():
            if key == "num_worlds":
                config.num_worlds = value
            else:
                setattr(config.learner, key, value)
        started = time.perf_counter()
        result = train(config)
        wall = time.perf_counter() - started
        summary = json.loads((Path(tmp) / "final_eval.json").read_text())
    return {
        "label": label,
        "method": method,
        "num_worlds": config.num_worlds,
        "updates_per_rollout": config.learner.updates_per_rollout,
        "env_steps": result.env_steps,
        "updates": summary["updates"],
        "wall_s": round(wall, 2),
        "env_steps_per_s": round(result.env_steps / wall, 1),
    }


def one_update(method: str, repeats: int) -> dict[str, object]:
    torch.manual_seed(0)
    env = build_env("3s5z_vs_3s6z", 32)
    config = TrainConfig(scenario="3s5z_vs_3s6z", method=method).validate()  # type: ignore[arg-type]
    learner = Learner(env.spec, config)
    episodes = run_episodes(env, learner.agent, list(range(32)), 0.5, np.random.default_rng(0)).episodes
    batch = EpisodeBatch.from_arrays(episodes)
    learner.train_step(batch, 0)  # warm-up
    started = time.perf_counter()
    for _ in range(repeats):
        learner.train_step(batch, 0)
    per_update = (time.perf_counter() - started) / repeats
    profiler = cProfile.Profile()
    profiler.enable()
    for _ in range(repeats):
        learner.train_step(batch, 0)
    profiler.disable()
    stats = pstats.Stats(profiler)
    breakdown = {}
    for label, functions in PARTS:
        keys = {_code_key(f) for f in functions}
        total = sum(entry[3] for key, entry in stats.stats.items() if key in keys)  # type: ignore[attr-defined]
        breakdown[label] = round(1000 * total / repeats, 2)
    return {
        "method": method,
        "episodes": 32,
        "max_steps": batch.max_steps,
        "agents": env.spec.n_agents,
        "ms_per_update": round(1000 * per_update, 1),
        "breakdown_ms": breakdown,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--budget", type=int, default=120_000, help="env steps of the batched runs")
    parser.add_argument("--baseline-budget", type=int, default=4_000, help="env steps of the pymarl-style run")
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "train.json")
    args = parser.parse_args()
    torch.set_num_threads(1)
    runs = [
        end_to_end(
            "pymarl-style: 1 world, 1 update per episode",
            "stsr",
            args.baseline_budget,
            num_worlds=1,
            updates_per_rollout=1,
        ),
        end_to_end("batched, default settings", "stsr", args.budget),
        end_to_end(
            "batched, throughput settings (32 worlds, 1 update per rollout)",
            "stsr",
            args.budget,
            num_worlds=32,
            updates_per_rollout=1,
        ),
        end_to_end("batched, default settings", "qmix", args.budget),
    ]
    baseline = float(runs[0]["env_steps_per_s"])  # type: ignore[arg-type]
    for run in runs:
        run["ratio_vs_pymarl_style"] = round(float(run["env_steps_per_s"]) / baseline, 2)  # type: ignore[arg-type]
    updates = [one_update("stsr", 5), one_update("qmix", 5)]
    result = {
        "command": "python bench/bench_train.py",
        "machine": {
            "processor": platform.processor() or platform.machine(),
            "torch_threads": 1,
            "torch": torch.__version__,
        },
        "end_to_end_3s5z": runs,
        "update_3s5z_vs_3s6z": updates,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    for run in runs:
        print(
            f"{run['method']:5s} {run['label']:66s} {run['env_steps_per_s']:>9} steps/s"
            f"  x{run['ratio_vs_pymarl_style']}"
        )
    for update in updates:
        print(f"update {update['method']}: {update['ms_per_update']} ms for 32 episodes x {update['max_steps']} steps "
              f"x {update['agents']} agents; {update['breakdown_ms']}")  # fmt: skip
    print(f"written: {args.out}")


if __name__ == "__main__":
    main()
