"""Training throughput of the batched trainer against a pymarl-style loop, and the cost of one learner update.

    python bench/bench_train.py            # about 3-4 minutes on 2 cores; writes bench/results/train.json

1. End-to-end `train()` on 3s5z (STSR, the config defaults: worlds, update ratio, torch threads, forward-model
   pretraining, greedy evaluation every 20k steps and checkpoints every 50k; only the budget is the benchmark's)
   against the same harness run pymarl-style (one world, one update per episode), plus the other update ratios of
   experiments/update_ratio.py and QMIX at the defaults. Env steps are summed over worlds. Besides
   the end-to-end rate, the steady RL-phase rate is read from the run's metrics.csv (rows every 2000 env steps; the
   logging interval changes nothing else), which leaves out the fixed costs (pretraining, imports, final evaluation).
   The pymarl-style budget must exceed the pretraining episodes (64 x ~55 steps), or that run makes no update.
2. One learner update on 32 episodes of 3s5z_vs_3s6z for STSR (default threads and 2 threads) and QMIX (timed without
   the profiler: wall time and the process's CPU time over all threads, median of the repeats), and a cProfile
   breakdown of where it goes (profiled separately; cProfile adds overhead to the small calls).
3. The floor of that update (issue 11): a bare `nn.GRU(latent, hidden)` over the same rows (episodes x agents) and
   steps, forward + backward plus a no-grad forward for the target, timed in the same process on the same threads;
   each update is reported as a ratio to it (targets: QMIX <= 1.5x, STSR <= 2.0x). Beside the time ratio, the ratio
   of their arithmetic: the matrix-product FLOPs of one update and of the floor (torch.utils.flop_counter, which
   counts mm/addmm/bmm, forward and backward). At the floor's speed per FLOP the time ratio equals the FLOP ratio;
   `time_per_flop_vs_floor` (time ratio / FLOP ratio) says how far the update is from that (1.0: as efficient).
   The ratio the targets are judged on is `paired_ratio_median`: update and floor timed in alternation, 14 pairs,
   so that both halves of a pair meet the same machine. Measure on an idle machine: under load the floor's many
   small per-step products slow down more than the update's large ones, and the ratio drops.

    python bench/bench_train.py --updates-only   # parts 2-3 only, about a minute
    python bench/bench_train.py --forward-model-cost   # part 4 only, about a minute

4. The type bottleneck's cost (issue 27): STSR's update with forward_model.decoder_inputs 'leaky' (the model before
   it) and 'bottleneck' (the default), on the same batch of 32 episodes of 3s5z_vs_3s6z, timed in alternation in
   one process: the predictor's share (the Eq. 1 step with the type probe, Eqs. 2-3 over the batch, and
   type_error_ratio) and the whole update; median of the pairs' ratios new / old. Writes the `forward_model_cost`
   entry of --out and keeps the rest.
    python bench/bench_train.py --device cuda    # everything on a GPU; writes bench/results/train_cuda.json

`--device` is `TrainConfig.device` of every run and update (cpu, cuda, auto); the figures of a device other than
the CPU go to bench/results/train_<device>.json, beside the CPU ones. On a GPU, timed sections end with
torch.cuda.synchronize(), and the CPU time column is the host's share only.

The load average (os.getloadavg) is recorded before and after each measurement: on a shared machine the figures
are only comparable between runs made under similar load.
"""

from __future__ import annotations

import argparse
import cProfile
import csv
import inspect
import json
import os
import platform
import pstats
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from stsr_train.config import Device, Method, TrainConfig, resolve_device, resolve_threads  # noqa: E402
from stsr_train.envs import make_env  # noqa: E402
from stsr_train.errors import ConfigError  # noqa: E402
from stsr_train.method.forward_model import Transitions  # noqa: E402
from stsr_train.method.intrinsic import compute_intrinsic_rewards  # noqa: E402
from stsr_train.method.learner import Learner, td_lambda_targets  # noqa: E402
from stsr_train.method.mixers import QMixer  # noqa: E402
from stsr_train.method.networks import AgentNetwork  # noqa: E402
from stsr_train.method.replay_buffer import EpisodeBatch  # noqa: E402
from stsr_train.running.rollout import run_episodes  # noqa: E402
from stsr_train.running.trainer import train  # noqa: E402

# (label, functions): cumulative cProfile time of exactly these functions (nested calls are inside, not added)
PARTS = (
    ("forward_model_update (Eq. 1, predictor branch, with the type probe)", (Learner._forward_model_step,)),
    ("compute_intrinsic_rewards (Eqs. 2-3)", (compute_intrinsic_rewards,)),
    ("agent network unroll (online + target)", (AgentNetwork.forward,)),
    ("QMIX mixer (online + target) and p_i^m", (QMixer.forward, QMixer.agent_weights)),
    ("td_lambda_targets", (td_lambda_targets,)),
    ("backward of the TD loss", (torch.Tensor.backward,)),
    ("optimizer step (Adam)", (torch.optim.Adam.step,)),
    ("clip_grad_norm_", (torch.nn.utils.clip_grad_norm_,)),
)


def _code_key(function: object) -> tuple[str, int, str]:
    code = inspect.unwrap(function).__code__  # type: ignore[arg-type]
    return (code.co_filename, code.co_firstlineno, code.co_name)


def _load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def _steady_rate(metrics_csv: Path) -> float | None:
    """env steps/s between the first and the last metrics row (the RL phase, after pretraining)."""
    with metrics_csv.open() as f:
        rows = list(csv.DictReader(f))
    if len(rows) < 2:
        return None
    first, last = rows[0], rows[-1]
    wall = float(last["wall_s"]) - float(first["wall_s"])
    return round((float(last["env_step"]) - float(first["env_step"])) / wall, 1) if wall > 0 else None


def _synchronize(device: torch.device) -> None:
    """Wait for the device's queued work, so that a timer read after it covers that work (a no-op on the CPU)."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def end_to_end(
    label: str, method: Method, budget: int, threads: int, device: Device = "cpu", **overrides: int
) -> dict[str, object]:
    """One `train()` of 3s5z with the config defaults (evaluation, checkpoints included) except `budget`."""
    load_before = _load()
    with tempfile.TemporaryDirectory() as tmp:
        config = TrainConfig(
            scenario="3s5z",
            method=method,
            budget_steps=budget,
            run_dir=tmp,
            progress=False,
            torch_threads=threads,
            log_interval_steps=2000,
            device=device,
        )
        for key, value in overrides.items():
            if key == "num_worlds":
                config.num_worlds = value
            else:
                setattr(config.learner, key, value)
        started = time.perf_counter()
        result = train(config)
        wall = time.perf_counter() - started
        summary = json.loads((Path(tmp) / "final_eval.json").read_text())
        steady = _steady_rate(Path(tmp) / "metrics.csv")
    return {
        "label": label,
        "method": method,
        "num_worlds": config.num_worlds,
        "updates_per_rollout": config.learner.updates_per_rollout,
        "torch_threads": resolve_threads(threads),
        "device": str(resolve_device(device)),
        "env_steps": result.env_steps,
        "updates": summary["updates"],
        "wall_s": round(wall, 2),
        "env_steps_per_s": round(result.env_steps / wall, 1),
        "rl_phase_env_steps_per_s": steady,
        "load_average_1_5_15_before": load_before,
        "load_average_1_5_15_after": _load(),
    }


def _matmul_gflop(work: object) -> float:
    """Matrix-product GFLOP of one call of `work` (forward and backward), by torch's FLOP counter."""
    with FlopCounterMode(display=False) as counter:
        work()  # type: ignore[operator]
    return round(float(counter.get_total_flops()) / 1e9, 3)


def _update_setup(method: str, threads: int, device: torch.device) -> tuple[Learner, EpisodeBatch, int]:
    """A learner of the config defaults, a batch of 32 episodes of 3s5z_vs_3s6z its statistics have seen, agents."""
    torch.set_num_threads(resolve_threads(threads))
    torch.manual_seed(0)
    env = make_env("3s5z_vs_3s6z", 32)
    config = TrainConfig(scenario="3s5z_vs_3s6z", method=method).validate()  # type: ignore[arg-type]
    learner = Learner(env.spec, config, device)
    episodes = run_episodes(env, learner.agent, list(range(32)), 0.5, np.random.default_rng(0)).episodes
    learner.observe(episodes)  # as the trainer does: the normalisers hold statistics, as in training
    batch = EpisodeBatch.from_arrays(episodes).to(device)  # the copy to the device is not part of the timed update
    return learner, batch, env.spec.n_agents


def one_update(method: str, repeats: int, threads: int, device: torch.device) -> dict[str, object]:
    learner, batch, agents = _update_setup(method, threads, device)
    load_before = _load()
    learner.train_step(batch, 0)  # warm-up
    walls, cpus = [], []
    for _ in range(repeats):
        started, cpu_started = time.perf_counter(), time.process_time()
        learner.train_step(batch, 0)
        _synchronize(device)
        walls.append(time.perf_counter() - started)
        cpus.append(time.process_time() - cpu_started)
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
        "torch_threads": resolve_threads(threads),
        "device": str(device),
        "episodes": 32,
        "max_steps": batch.max_steps,
        "agents": agents,
        "ms_per_update": round(1000 * float(np.median(walls)), 1),
        "cpu_ms_per_update": round(1000 * float(np.median(cpus)), 1),
        "matmul_gflop": _matmul_gflop(lambda: learner.train_step(batch, 0)),
        "breakdown_ms": breakdown,
        "load_average_1_5_15_before": load_before,
        "load_average_1_5_15_after": _load(),
    }


def _predictor_part(learner: Learner, batch: EpisodeBatch) -> None:
    """What the forward model costs in `Learner.train_step`: the Eq. 1 step (and the type probe), Eqs. 2-3 over
    the batch with the mixer's weights, and type_error_ratio (taken from the Eqs. 2-3 pass when r_d is computed)."""
    obs = learner.agent.normalize(batch.obs)
    data = Transitions.from_batch(learner.spec, batch, normalized_obs=obs)
    learner._forward_model_step(data)
    assert learner.forward_model is not None
    assert learner.mixer is not None
    with torch.no_grad():
        weights = learner.mixer.agent_weights(learner.state_normalizer(batch.state)[:, :-1])
    rewards = compute_intrinsic_rewards(learner.forward_model, data, weights, 1.0, True)
    learner._type_error_ratio(data, rewards)


def forward_model_cost(repeats: int, threads: int, device: torch.device) -> dict[str, object]:
    """Part 4: the leaky and the bottleneck forward model on the same batch, in alternation (see the docstring)."""
    torch.set_num_threads(resolve_threads(threads))
    env = make_env("3s5z_vs_3s6z", 32)
    agents = env.spec.n_agents
    built = {}
    for decoder_inputs in ("leaky", "bottleneck"):
        config = TrainConfig(scenario="3s5z_vs_3s6z", method="stsr")
        config.forward_model.decoder_inputs = decoder_inputs
        torch.manual_seed(0)
        built[decoder_inputs] = Learner(env.spec, config.validate(), device)
    leaky, bottleneck = built["leaky"], built["bottleneck"]
    episodes = run_episodes(env, leaky.agent, list(range(32)), 0.5, np.random.default_rng(0)).episodes
    for learner in (leaky, bottleneck):
        learner.observe(episodes)
    batch = EpisodeBatch.from_arrays(episodes).to(device)
    load_before = _load()
    timings: dict[str, dict[str, list[float]]] = {
        name: {"predictor_ms": [], "update_ms": []} for name in ("leaky", "bottleneck")
    }
    learners = {"leaky": leaky, "bottleneck": bottleneck}
    for learner in learners.values():  # warm-up
        learner.train_step(batch, 0)
        _predictor_part(learner, batch)
    for _ in range(repeats):
        for name, learner in learners.items():
            started = time.perf_counter()
            _predictor_part(learner, batch)
            _synchronize(device)
            timings[name]["predictor_ms"].append(1000 * (time.perf_counter() - started))
            started = time.perf_counter()
            learner.train_step(batch, 0)
            _synchronize(device)
            timings[name]["update_ms"].append(1000 * (time.perf_counter() - started))
    out: dict[str, object] = {
        "what": "3s5z_vs_3s6z, 32 episodes, STSR defaults but forward_model.decoder_inputs; pairs in alternation",
        "torch_threads": resolve_threads(threads),
        "device": str(device),
        "episodes": 32,
        "max_steps": batch.max_steps,
        "agents": agents,
        "pairs": repeats,
    }
    for name in learners:
        for part, values in timings[name].items():
            out[f"{name}_{part}_median"] = round(float(np.median(values)), 1)
    for part in ("predictor_ms", "update_ms"):
        ratios = [b / a for a, b in zip(timings["leaky"][part], timings["bottleneck"][part], strict=True)]
        quartiles = np.percentile(ratios, [25, 50, 75])
        out[f"{part.removesuffix('_ms')}_ratio_bottleneck_vs_leaky"] = {
            "median": round(float(quartiles[1]), 3),
            "iqr": [round(float(quartiles[0]), 3), round(float(quartiles[2]), 3)],
        }
    out["load_average_1_5_15_before"] = load_before
    out["load_average_1_5_15_after"] = _load()
    return out


def _floor_step(rows: int, steps: int, threads: int, *, input_grad: bool, device: torch.device) -> Callable[[], None]:
    """One call of the floor: forward + backward of a bare nn.GRU over (rows, steps), then a no-grad forward."""
    torch.set_num_threads(resolve_threads(threads))
    torch.manual_seed(0)
    network = TrainConfig().network
    gru = torch.nn.GRU(network.latent_size, network.hidden_size, batch_first=True).to(device)
    x = torch.randn(rows, steps, network.latent_size).to(device).requires_grad_(input_grad)

    def once() -> None:
        out, _ = gru(x)
        out.pow(2).mean().backward()
        with torch.no_grad():
            gru(x)
        _synchronize(device)

    return once


def paired_ratio(method: str, repeats: int, threads: int, device: torch.device) -> dict[str, object]:
    """update / floor timed in alternation, `repeats` pairs: each pair sees about the same machine (steal time on a
    shared VM moves single timings by +-15 %); the median of the pairs' ratios and their spread."""
    learner, batch, agents = _update_setup(method, threads, device)
    floor = _floor_step(batch.batch_size * agents, batch.max_steps + 1, threads, input_grad=False, device=device)
    learner.train_step(batch, 0)
    floor()
    ratios = []
    for _ in range(repeats):
        started = time.perf_counter()
        learner.train_step(batch, 0)
        _synchronize(device)
        update_s = time.perf_counter() - started
        started = time.perf_counter()
        floor()
        ratios.append(update_s / (time.perf_counter() - started))
    quartiles = np.percentile(ratios, [25, 50, 75])
    return {
        "pairs": repeats,
        "median": round(float(quartiles[1]), 2),
        "iqr": [round(float(quartiles[0]), 2), round(float(quartiles[2]), 2)],
    }


def gru_floor(
    rows: int, steps: int, repeats: int, threads: int, *, input_grad: bool = False, device: torch.device | None = None
) -> dict[str, object]:
    """A bare nn.GRU over (rows, steps): forward + backward, and a no-grad forward standing for the target network.

    `input_grad` also back-propagates into the GRU's input, as the agent network must (its adapters and shared layer
    are trained); the issue's floor leaves it out.
    """
    on = device if device is not None else torch.device("cpu")
    once = _floor_step(rows, steps, threads, input_grad=input_grad, device=on)
    network = TrainConfig().network
    once()  # warm-up
    walls, cpus = [], []
    for _ in range(repeats):
        started, cpu_started = time.perf_counter(), time.process_time()
        once()
        walls.append(time.perf_counter() - started)
        cpus.append(time.process_time() - cpu_started)
    gflop = _matmul_gflop(once)
    return {
        "what": f"nn.GRU({network.latent_size}, {network.hidden_size}) forward + backward + no-grad forward"
        + (", with the input's gradient" if input_grad else ""),
        "rows": rows,
        "steps": steps,
        "torch_threads": resolve_threads(threads),
        "device": str(on),
        "ms": round(1000 * float(np.median(walls)), 1),
        "cpu_ms": round(1000 * float(np.median(cpus)), 1),
        "matmul_gflop": gflop,
    }


def update_ratios(repeats: int, threads: int, device: torch.device) -> dict[str, object]:
    """Parts 2-3: each update, then the GRU floor of its shape (rows, steps + 1) and threads, and their ratio.

    The floor is measured right after its update, so that both see about the same machine load; the CPU-time ratio
    is reported beside the wall-time one (on a shared machine it is the steadier of the two).
    """
    updates, floors = [], []
    for method, update_threads in (("stsr", threads), ("stsr", 2), ("qmix", threads)):
        update = one_update(method, repeats, update_threads, device)
        rows = int(update["episodes"]) * int(update["agents"])  # type: ignore[call-overload]
        steps = int(update["max_steps"]) + 1  # type: ignore[call-overload]
        floor = gru_floor(rows, steps, repeats, update_threads, device=device)
        update["gru_floor_ms"], update["gru_floor_cpu_ms"] = floor["ms"], floor["cpu_ms"]
        with_input_grad = gru_floor(rows, steps, repeats, update_threads, input_grad=True, device=device)
        update["gru_floor_with_input_grad_cpu_ms"] = with_input_grad["cpu_ms"]
        update["ratio_vs_gru_floor"] = round(float(update["ms_per_update"]) / float(floor["ms"]), 2)  # type: ignore[arg-type]
        update["gru_floor_matmul_gflop"] = floor["matmul_gflop"]
        update["flop_ratio_vs_gru_floor"] = round(
            float(update["matmul_gflop"]) / float(floor["matmul_gflop"]),  # type: ignore[arg-type]
            2,
        )
        update["cpu_ratio_vs_gru_floor"] = round(
            float(update["cpu_ms_per_update"]) / float(floor["cpu_ms"]),  # type: ignore[arg-type]
            2,
        )
        update["paired_ratio_vs_gru_floor"] = paired_ratio(method, 2 * repeats, update_threads, device)
        updates.append(update)
        floors.append(floor)
    targets = {"qmix": 1.5, "stsr": 2.0}
    rows_out = [
        {
            "method": u["method"],
            "torch_threads": u["torch_threads"],
            "ms_per_update": u["ms_per_update"],
            "gru_floor_ms": u["gru_floor_ms"],
            "ratio_vs_gru_floor": u["ratio_vs_gru_floor"],
            "cpu_ratio_vs_gru_floor": u["cpu_ratio_vs_gru_floor"],
            # update and floor in alternation: the figure the target is judged on
            "paired_ratio_median": paired["median"],  # type: ignore[index]
            "paired_ratio_iqr": paired["iqr"],  # type: ignore[index]
            # the time ratio at the floor's speed per FLOP; a target below it needs less arithmetic, not faster code
            "flop_ratio_vs_gru_floor": u["flop_ratio_vs_gru_floor"],
            "time_per_flop_vs_floor": round(
                float(paired["median"]) / float(u["flop_ratio_vs_gru_floor"]),  # type: ignore[index, arg-type]
                2,
            ),
            # the issue's targets are for one thread; a 2-thread floor swings with the other processes' load
            "target_ratio": targets[str(u["method"])] if u["torch_threads"] == 1 else None,
            "meets_target": float(paired["median"]) <= targets[str(u["method"])]  # type: ignore[index]
            if u["torch_threads"] == 1
            else None,
        }
        for u in updates
        for paired in [u["paired_ratio_vs_gru_floor"]]
    ]
    return {"updates": updates, "gru_floor": floors, "ratios": rows_out}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--budget", type=int, default=120_000, help="env steps of the batched runs")
    parser.add_argument(
        "--baseline-budget",
        type=int,
        default=12_000,
        help="env steps of the pymarl-style run (pretraining alone takes ~3.5k of them)",
    )
    parser.add_argument(
        "--threads",
        type=int,
        default=TrainConfig().torch_threads,
        help="torch threads of every run (default: the config default; 0: automatic)",
    )
    parser.add_argument(
        "--device",
        choices=("cpu", "cuda", "auto"),
        default="cpu",
        help="TrainConfig.device of every run and update (default: cpu)",
    )
    parser.add_argument(
        "--out", type=Path, default=None, help="default: bench/results/train.json on the CPU, else train_<device>.json"
    )
    parser.add_argument(
        "--updates-only",
        action="store_true",
        help="only parts 2-3 (updates, GRU floor, ratios); keeps the rest of --out",
    )
    parser.add_argument(
        "--forward-model-cost",
        action="store_true",
        help="only part 4 (leaky vs bottleneck forward model, same batch); keeps the rest of --out",
    )
    parser.add_argument("--repeats", type=int, default=7, help="timed repeats of each update and of the floor")
    args = parser.parse_args()
    try:
        device = resolve_device(args.device)
    except ConfigError as error:  # cuda without a GPU: say what to do, no traceback
        parser.error(str(error))
    if args.out is None:
        name = "train.json" if device.type == "cpu" else f"train_{device.type}.json"
        args.out = ROOT / "bench" / "results" / name
    if args.forward_model_cost:
        previous = json.loads(args.out.read_text()) if args.out.exists() else {}
        cost = forward_model_cost(2 * args.repeats, args.threads, device)
        cost["command"] = " ".join(["python bench/bench_train.py", *sys.argv[1:]])
        previous["forward_model_cost"] = cost
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(previous, indent=1) + "\n")
        print(json.dumps(cost, indent=1))
        print(f"written: {args.out}")
        return
    if args.updates_only:
        previous = json.loads(args.out.read_text()) if args.out.exists() else {}
        measured = update_ratios(args.repeats, args.threads, device)
        previous.update(
            update_3s5z_vs_3s6z=measured["updates"],
            gru_floor_3s5z_vs_3s6z=measured["gru_floor"],
            update_vs_gru_floor=measured["ratios"],
            update_command=" ".join(["python bench/bench_train.py", *sys.argv[1:]]),
        )
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(previous, indent=1) + "\n")
        _print_updates(measured)
        print(f"written: {args.out}")
        return
    defaults = TrainConfig()
    default_setting = (defaults.num_worlds, defaults.learner.updates_per_rollout)
    runs = [
        end_to_end(
            "pymarl-style: 1 world, 1 update per episode",
            "stsr",
            args.baseline_budget,
            args.threads,
            args.device,
            num_worlds=1,
            updates_per_rollout=1,
        ),
        end_to_end(
            f"batched, default settings ({default_setting[0]} worlds, {default_setting[1]} update(s) per rollout)",
            "stsr",
            args.budget,
            args.threads,
            args.device,
        ),
    ]
    others = (
        (16, 2, "one update per 8 episodes, the default before experiments/update_ratio.py"),
        (32, 1, "one update per 32 episodes"),
    )
    for worlds, per_rollout, why in others:
        if (worlds, per_rollout) != default_setting:
            label = f"batched, {worlds} worlds, {per_rollout} update(s) per rollout: {why}"
            runs.append(
                end_to_end(
                    label,
                    "stsr",
                    args.budget,
                    args.threads,
                    args.device,
                    num_worlds=worlds,
                    updates_per_rollout=per_rollout,
                )
            )
    two_threads = "batched, default settings but 2 torch threads (an idle machine only)"
    runs.append(end_to_end(two_threads, "stsr", args.budget, 2, args.device))
    runs.append(end_to_end("batched, default settings", "qmix", args.budget, args.threads, args.device))
    baseline = float(runs[0]["env_steps_per_s"])  # type: ignore[arg-type]
    baseline_rl = runs[0]["rl_phase_env_steps_per_s"]
    for run in runs:
        run["ratio_vs_pymarl_style"] = round(float(run["env_steps_per_s"]) / baseline, 2)  # type: ignore[arg-type]
        rl = run["rl_phase_env_steps_per_s"]
        run["rl_phase_ratio_vs_pymarl_style"] = (
            round(float(rl) / float(baseline_rl), 2) if rl and baseline_rl else None  # type: ignore[arg-type]
        )
    measured = update_ratios(args.repeats, args.threads, device)
    result = {
        "command": " ".join(["python bench/bench_train.py", *sys.argv[1:]]),
        "machine": {
            "processor": platform.processor() or platform.machine(),
            "usable_cores": resolve_threads(0) if "OMP_NUM_THREADS" not in os.environ else os.cpu_count(),
            "torch_threads": resolve_threads(args.threads),
            "torch": torch.__version__,
            "device": str(device),
            "gpu": torch.cuda.get_device_name(device) if device.type == "cuda" else None,
        },
        "end_to_end_3s5z": runs,
        "update_3s5z_vs_3s6z": measured["updates"],
        "gru_floor_3s5z_vs_3s6z": measured["gru_floor"],
        "update_vs_gru_floor": measured["ratios"],
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    for run in runs:
        print(
            f"{run['method']:5s} {run['label']:100s} {run['env_steps_per_s']:>9} steps/s"
            f"  x{run['ratio_vs_pymarl_style']}  (RL phase {run['rl_phase_env_steps_per_s']} steps/s)"
        )
    _print_updates(measured)
    print(f"written: {args.out}")


def _print_updates(measured: dict[str, object]) -> None:
    for update in measured["updates"]:  # type: ignore[attr-defined]
        print(
            f"update {update['method']} ({update['torch_threads']} threads): {update['ms_per_update']} ms "
            f"({update['cpu_ms_per_update']} ms CPU) for 32 episodes x {update['max_steps']} steps x "
            f"{update['agents']} agents, x{update['ratio_vs_gru_floor']} the GRU floor "
            f"({update['gru_floor_ms']} ms; CPU x{update['cpu_ratio_vs_gru_floor']}; matmul FLOPs "
            f"x{update['flop_ratio_vs_gru_floor']} the floor's; in alternation "
            f"x{update['paired_ratio_vs_gru_floor']['median']}); "
            f"{update['breakdown_ms']}"
        )


if __name__ == "__main__":
    main()
