"""The training loop: batched rollouts, learner updates, greedy evaluation, run directory, resume.

    run = train(TrainConfig(scenario="2s3z", method="stsr"))

Order of a run: (STSR) random-action episodes into the replay buffer and forward-model pretraining, then repeat
{batched epsilon-greedy rollout of num_worlds episodes -> buffer -> updates_per_rollout learner updates}, with greedy
evaluation, metrics rows and checkpoints at their intervals. See docs/ARCHITECTURE.md for the run directory layout.
"""

from __future__ import annotations

import json
import logging
import math
import platform
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from stsr_ros.contract import TeamEnv
from stsr_train.config import (
    TrainConfig,
    fields_of_class,
    flat_config,
    load_config,
    resolve_device,
    resolve_threads,
    save_config,
)
from stsr_train.envs import make_env
from stsr_train.errors import CheckpointError, TrainingDivergedError
from stsr_train.method.learner import Learner
from stsr_train.method.replay_buffer import EpisodeBuffer
from stsr_train.method.schedules import epsilon_at
from stsr_train.running.checkpoint import (
    BestEvaluation,
    CheckpointWriter,
    best_checkpoint,
    check_checkpoint,
    checkpoint_step,
    drop_replay,
    latest_checkpoint,
    load_checkpoint,
    load_replay,
    prepare_checkpoint,
    save_spec,
    sync_best,
    write_best,
)
from stsr_train.running.collapse import COLLAPSE_HIGH, COLLAPSE_LOW, Collapse, is_collapsed
from stsr_train.running.rollout import run_episodes
from stsr_train.running.run_logs import EVAL_COLUMNS, TRAIN_COLUMNS, CsvLog, check_log, plot_learning_curves

__all__ = ["EvalResult", "TrainResult", "evaluate_learner", "train"]

log = logging.getLogger(__name__)

# fields that may differ between an interrupted run and its resume: the run-time ones (stsr_train/config.py)
_RESUMABLE_CHANGES = fields_of_class("run_time")


@dataclass
class EvalResult:
    """Greedy evaluation: one episode per seed."""

    win_rate: float
    mean_return: float
    episodes: int
    seeds: list[int]
    mean_length: float

    def as_dict(self) -> dict[str, Any]:
        return {
            "win_rate": self.win_rate,
            "mean_return": self.mean_return,
            "episodes": self.episodes,
            "seed_first": self.seeds[0],
            "seed_last": self.seeds[-1],
            "mean_length": self.mean_length,
        }


@dataclass
class TrainResult:
    run_dir: Path
    env_steps: int
    final_eval: EvalResult
    resumed_from: int | None
    already_finished: bool = False
    """The run had reached budget_steps before this call: nothing was trained and no file was written."""
    best_eval: BestEvaluation | None = None
    """The run's best greedy evaluation (checkpoints/best.json), None when it kept none."""
    collapse: Collapse | None = None
    """The run's first collapsed evaluation (stsr_train.running.collapse), None when it never collapsed."""


@dataclass
class _Progress:
    """Counters saved in every checkpoint."""

    env_step: int = 0
    episodes: int = 0
    rollouts: int = 0
    wall_s: float = 0.0
    next_eval: int = 0
    next_log: int = 0
    next_checkpoint: int = 0
    last_test_win_rate: float = float("nan")
    pretrain_loss_first: float = float("nan")
    pretrain_loss_last: float = float("nan")
    best_step: int = -1
    """Env step of the best greedy evaluation so far (checkpoints/best.json); -1: none yet."""
    best_win_rate: float = float("nan")
    best_return: float = float("nan")
    best_episodes: int = 0
    high_step: int = -1
    """Env step of the first greedy evaluation at COLLAPSE_HIGH wins or more; -1: none yet."""
    high_win_rate: float = float("nan")
    collapse_step: int = -1
    """Env step of the first evaluation below COLLAPSE_LOW after `high_step` (a collapse); -1: none."""
    collapse_win_rate: float = float("nan")
    last_eval_collapsed: bool = False
    window: dict[str, list[float]] = field(default_factory=dict)


def evaluate_learner(env: TeamEnv, learner: Learner, seeds: list[int]) -> EvalResult:
    """Greedy episodes (epsilon 0), played as one batched rollout per num_worlds seeds."""
    rng = np.random.default_rng(0)  # unused by greedy play; keeps the training RNG stream untouched
    wins, returns, lengths = [], [], []
    for start in range(0, len(seeds), env.num_worlds):
        chunk = seeds[start : start + env.num_worlds]
        if len(chunk) < env.num_worlds:
            chunk = chunk + [chunk[-1]] * (env.num_worlds - len(chunk))
        result = run_episodes(env, learner.agent, chunk, 0.0, rng)
        take = min(env.num_worlds, len(seeds) - start)
        wins += result.won[:take].tolist()
        returns += result.returns[:take].tolist()
        lengths += result.lengths[:take].tolist()
    return EvalResult(float(np.mean(wins)), float(np.mean(returns)), len(seeds), list(seeds), float(np.mean(lengths)))


def train(config: TrainConfig, env_factory: Callable[[int], TeamEnv] | None = None) -> TrainResult:
    """Train (or resume) the run of `config`; returns the final greedy evaluation.

    `env_factory(num_worlds)` replaces `make_env(config.scenario, ...)` (tests use it for in-process envs).
    """
    config.validate()
    device = resolve_device(config.device)  # before anything is written: cuda without a GPU stops here
    run_dir = config.resolved_run_dir()
    checkpoints = run_dir / "checkpoints"
    resume_dir = latest_checkpoint(checkpoints) if checkpoints.exists() else None
    if resume_dir is not None:
        # a damaged checkpoint or log is named before anything of the run is rewritten
        check_checkpoint(resume_dir)
        check_log(run_dir / "metrics.csv")
        check_log(run_dir / "eval.csv")
        _check_resumable(config, run_dir)
        finished = _finished_run(config, run_dir, resume_dir)
        if finished is not None:
            return finished
    run_dir.mkdir(parents=True, exist_ok=True)
    save_config(config, run_dir / "config.json")

    torch.set_num_threads(resolve_threads(config.torch_threads))
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    if env_factory is None:
        env = make_env(config.scenario, config.num_worlds, config.env_kwargs)
        eval_env = make_env(config.scenario, min(config.eval_episodes, 64), config.env_kwargs)
    else:
        env, eval_env = env_factory(config.num_worlds), env_factory(min(config.eval_episodes, 64))
    spec = env.spec
    save_spec(spec, run_dir / "spec.json")
    learner = Learner(spec, config, device)
    buffer = EpisodeBuffer(spec, config.learner.buffer_episodes)
    progress = _Progress()
    eval_seeds = [config.eval_seed + k for k in range(config.eval_episodes)]

    resumed_from: int | None = None
    if resume_dir is not None:
        learner.enter_rl_phase()  # a checkpoint is of the RL phase: its optimiser state matches that learner's
        state, extras = load_checkpoint(resume_dir, learner.modules(), learner.optimizers())
        _restore(progress, learner, rng, state, extras)
        replay = load_replay(resume_dir)
        if replay is not None:
            try:
                buffer.load_state_tensors(replay)
            except ValueError as error:
                raise CheckpointError(f"{resume_dir}: {error}") from error
        resumed_from = progress.env_step
    if not sync_best(checkpoints, _best_so_far(progress) if progress.best_step >= 0 else None):
        log.warning(
            "%s: the best checkpoint of step %d is missing; the run keeps a new one from its next evaluation",
            checkpoints,
            progress.best_step,
        )
        progress.best_step = -1
    checkpointed_best = progress.best_step  # the best the latest complete checkpoint records: kept on disk
    train_log = CsvLog(run_dir / "metrics.csv", TRAIN_COLUMNS, resumed_from)
    eval_log = CsvLog(run_dir / "eval.csv", EVAL_COLUMNS, resumed_from)
    writer = _tensorboard(run_dir, resumed_from)

    def rollout(epsilon: float | None) -> None:
        seeds = [(config.seed + 1) * 100_000_000 + progress.episodes + b for b in range(env.num_worlds)]
        result = run_episodes(env, None if epsilon is None else learner.agent, seeds, epsilon or 0.0, rng)
        buffer.insert(result.episodes)
        # Reward scale (fixed after its warm-up) and input statistics: training rollouts only.
        scale_steps = config.normalization.reward_scale_steps
        learner.observe(result.episodes, update_reward_scale=scale_steps == 0 or progress.env_step < scale_steps)
        progress.env_step += result.env_steps
        progress.episodes += env.num_worlds
        progress.rollouts += 1
        _window(progress, "train_win_rate", float(result.won.mean()))
        _window(progress, "train_return", float(result.returns.mean()))

    started = time.perf_counter() - progress.wall_s
    bar = _progress_bar(config, progress.env_step)
    saver = CheckpointWriter()  # writes on a background thread; the next rollouts and updates go on meanwhile
    try:
        if resumed_from is None:
            # STSR: random-action data for Eq. 1, kept in the buffer so that RL reuses it (no extra samples)
            if learner.forward_model is not None:
                while progress.episodes < config.forward_model.pretrain_episodes:
                    rollout(None)
                losses = learner.pretrain_forward_model(buffer, rng)
                if losses:
                    progress.pretrain_loss_first, progress.pretrain_loss_last = losses[0], losses[-1]
                    writer.add_scalar("forward_model/pretrain_loss_first", losses[0], 0)
                    writer.add_scalar("forward_model/pretrain_loss_last", losses[-1], progress.env_step)
        else:
            # a checkpoint without a replay snapshot (checkpoint_replay off, or a finished run extended): refill one
            # batch with the current policy before updating; the run then differs from an uninterrupted one
            while len(buffer) < config.learner.batch_size:
                rollout(epsilon_at(progress.env_step, **_eps(config)))

        while progress.env_step < config.budget_steps:
            if progress.env_step >= progress.next_eval:
                result = _evaluate_and_log(
                    config,
                    eval_env,
                    learner,
                    eval_seeds,
                    progress,
                    log=eval_log,
                    writer=writer,
                    started=started,
                    bar=bar,
                )
                _keep_best(checkpoints, learner, progress, result, saver, keep=checkpointed_best)
            epsilon = epsilon_at(progress.env_step, **_eps(config))
            rollout(epsilon)
            for _ in range(config.learner.updates_per_rollout):
                if buffer.can_sample(config.learner.batch_size):
                    metrics = learner.train_step(buffer.sample(config.learner.batch_size, rng), progress.env_step)
                    for key, value in metrics.items():
                        _window(progress, key, value)
            bar.update(progress.env_step - bar.n)
            if progress.env_step >= progress.next_log:
                _log_train(progress, learner, epsilon, log=train_log, writer=writer, started=started)
            if progress.env_step >= progress.next_checkpoint:
                snapshot = buffer if config.checkpoint_replay else None
                _checkpoint(saver, run_dir, learner, progress, rng, started=started, buffer=snapshot)
                checkpointed_best = progress.best_step  # complete once saver.wait() returns (_keep_best waits)
        final = _evaluate_and_log(
            config, eval_env, learner, eval_seeds, progress, log=eval_log, writer=writer, started=started, bar=bar
        )
        _keep_best(checkpoints, learner, progress, final, saver, keep=checkpointed_best)
        _log_train(
            progress,
            learner,
            epsilon_at(progress.env_step, **_eps(config)),
            log=train_log,
            writer=writer,
            started=started,
        )
        _checkpoint(saver, run_dir, learner, progress, rng, started=started, buffer=None)
        saver.wait()
        if progress.best_step >= 0:
            sync_best(checkpoints, _best_so_far(progress))  # the final checkpoint records it: the only one left
        drop_replay(checkpoints)  # finished: the snapshots only served an exact resume of an interrupted run
    except TrainingDivergedError as error:
        saver.wait()
        last = latest_checkpoint(checkpoints) if checkpoints.exists() else None
        kept = f"the last good checkpoint is {last}" if last else "no checkpoint was written before it"
        (run_dir / "diverged.json").write_text(json.dumps({"env_step": progress.env_step, "error": str(error)}) + "\n")
        raise TrainingDivergedError(f"training stopped at env step {progress.env_step}: {error}; {kept}") from error
    finally:
        saver.wait()  # also on Ctrl-C: a checkpoint being written is completed, not left half-written
        bar.close()
        writer.close()
        for opened in (env, eval_env):  # env worker processes (env_kwargs workers) stop here, not at exit
            close = getattr(opened, "close", None)
            if callable(close):
                close()
    plot_learning_curves([run_dir], run_dir / "learning_curve.png", labels=[_label(config)])
    summary = {
        "env_steps": progress.env_step,
        "episodes": progress.episodes,
        "updates": learner.updates,
        "wall_s": round(time.perf_counter() - started, 2),
        "final_eval": final.as_dict(),
        "best_eval": _best_so_far(progress).as_dict() if progress.best_step >= 0 else None,
        "collapse": collapse.as_dict() if (collapse := _collapse_of(progress)) is not None else None,
        "pretrain_loss_first": progress.pretrain_loss_first,
        "pretrain_loss_last": progress.pretrain_loss_last,
        "resumed_from": resumed_from,
        "machine": platform.processor() or platform.machine(),
        "device": str(device),
    }
    (run_dir / "final_eval.json").write_text(json.dumps(summary, indent=1) + "\n")
    best = _best_so_far(progress) if progress.best_step >= 0 else None
    return TrainResult(run_dir, progress.env_step, final, resumed_from, best_eval=best, collapse=_collapse_of(progress))


# ----- helpers of the loop -----
def _eps(config: TrainConfig) -> dict[str, Any]:
    e = config.exploration
    return {"start": e.epsilon_start, "finish": e.epsilon_finish, "anneal_steps": e.epsilon_anneal_steps}


def _label(config: TrainConfig) -> str:
    return config.method + "".join(f" {a}" for a in config.ablations)


def _window(progress: _Progress, key: str, value: float) -> None:
    progress.window.setdefault(key, []).append(value)


def _evaluate_and_log(
    config: TrainConfig,
    eval_env: TeamEnv,
    learner: Learner,
    seeds: list[int],
    progress: _Progress,
    *,
    log: CsvLog,
    writer: Any,
    started: float,
    bar: Any,
) -> EvalResult:
    result = evaluate_learner(eval_env, learner, seeds)
    progress.last_test_win_rate = result.win_rate
    progress.next_eval = progress.env_step + config.eval_interval_steps
    _watch_collapse(progress, result.win_rate)
    log.write(
        {
            "env_step": progress.env_step,
            "episodes": progress.episodes,
            "wall_s": time.perf_counter() - started,
            "test_win_rate": result.win_rate,
            "test_return": result.mean_return,
            "test_episodes": result.episodes,
            "eval_seed": config.eval_seed,
            "collapsed": int(progress.last_eval_collapsed),
        }
    )
    writer.add_scalar("test/win_rate", result.win_rate, progress.env_step)
    writer.add_scalar("test/return", result.mean_return, progress.env_step)
    bar.set_postfix(test_win=f"{result.win_rate:.2f}", test_ret=f"{result.mean_return:.2f}", refresh=False)
    return result


def _watch_collapse(progress: _Progress, win_rate: float) -> None:
    """Apply the collapse rule to this evaluation; the first collapse of a run is logged as a warning."""
    progress.last_eval_collapsed = is_collapsed(win_rate, reached_high=progress.high_step >= 0)
    if progress.last_eval_collapsed and progress.collapse_step < 0:
        progress.collapse_step, progress.collapse_win_rate = progress.env_step, win_rate
        log.warning(
            "test win rate %.3f at env step %d after %.3f at step %d: the policy collapsed (below %.0f %% after "
            ">= %.0f %%); the latest checkpoint holds it: deploy the best evaluation's instead (`export --best`, "
            "checkpoints/best.json at step %d)",
            win_rate,
            progress.env_step,
            progress.high_win_rate,
            progress.high_step,
            100 * COLLAPSE_LOW,
            100 * COLLAPSE_HIGH,
            progress.best_step,
        )
    if progress.high_step < 0 and win_rate >= COLLAPSE_HIGH:
        progress.high_step, progress.high_win_rate = progress.env_step, win_rate


def _collapse_of(progress: _Progress) -> Collapse | None:
    if progress.collapse_step < 0:
        return None
    return Collapse(progress.collapse_step, progress.collapse_win_rate, progress.high_step, progress.high_win_rate)


def _best_so_far(progress: _Progress) -> BestEvaluation:
    return BestEvaluation(progress.best_step, progress.best_win_rate, progress.best_return, progress.best_episodes)


def _keep_best(
    checkpoints: Path,
    learner: Learner,
    progress: _Progress,
    result: EvalResult,
    saver: CheckpointWriter,
    *,
    keep: int,
) -> None:
    """Write the networks as the best checkpoint when this evaluation beats every earlier one of the run.

    A long run can end below its best (a value-decomposition learner can collapse late and recover, or not:
    docs/RESULTS_2M.md); `export --best` then deploys the policy of the best evaluation instead of the last one.
    ``keep``: the best of the last checkpoint submitted, kept on disk once that checkpoint is complete.
    """
    evaluation = BestEvaluation(progress.env_step, result.win_rate, result.mean_return, result.episodes)
    if not all(math.isfinite(value) for value in evaluation.key()):
        return  # an env whose return is NaN: no evaluation is comparable, none is kept as the best
    if progress.best_step >= 0 and evaluation.key() <= _best_so_far(progress).key():
        return
    saver.wait()  # the last checkpoint submitted is complete: its best (``keep``) is the one a resume goes back to
    write_best(checkpoints, learner.modules(), evaluation, keep=keep if keep >= 0 else None)
    progress.best_step, progress.best_episodes = evaluation.env_step, evaluation.episodes
    progress.best_win_rate, progress.best_return = evaluation.win_rate, evaluation.mean_return


def _log_train(
    progress: _Progress, learner: Learner, epsilon: float, *, log: CsvLog, writer: Any, started: float
) -> None:
    wall = time.perf_counter() - started
    row: dict[str, float | int | str] = {
        "env_step": progress.env_step,
        "episodes": progress.episodes,
        "updates": learner.updates,
        "wall_s": wall,
        "steps_per_s": progress.env_step / max(wall, 1e-9),
        "epsilon": epsilon,
        "test_collapsed": int(progress.last_eval_collapsed),
    }
    for key, values in progress.window.items():
        row[key] = float(np.mean(values))
        writer.add_scalar(f"train/{key}", row[key], progress.env_step)
    writer.add_scalar("train/epsilon", epsilon, progress.env_step)
    log.write(row)
    progress.window = {}
    progress.next_log = progress.env_step + learner.config.log_interval_steps


def _checkpoint(
    saver: CheckpointWriter,
    run_dir: Path,
    learner: Learner,
    progress: _Progress,
    rng: np.random.Generator,
    *,
    started: float,
    buffer: EpisodeBuffer | None,
) -> None:
    progress.wall_s = time.perf_counter() - started
    progress.next_checkpoint = progress.env_step + learner.config.checkpoint_interval_steps
    state = {
        "progress": {k: v for k, v in progress.__dict__.items() if k != "window"},
        **learner.state(),
        "numpy_rng": rng.bit_generator.state,
    }
    prepared = prepare_checkpoint(
        run_dir / "checkpoints",
        progress.env_step,
        learner.modules(),
        learner.optimizers(),
        state,
        extra_tensors={"torch_rng": torch.get_rng_state()},
        replay=buffer.state_tensors() if buffer is not None else None,
    )
    saver.submit(prepared)


def _restore(
    progress: _Progress,
    learner: Learner,
    rng: np.random.Generator,
    state: dict[str, Any],
    extras: dict[str, torch.Tensor],
) -> None:
    for key, value in state["progress"].items():
        setattr(progress, key, value)
    progress.window = {}
    learner.load_state(state)
    rng.bit_generator.state = state["numpy_rng"]
    torch.set_rng_state(extras["torch_rng"])


def _check_resumable(config: TrainConfig, run_dir: Path) -> None:
    saved_path = run_dir / "config.json"
    if not saved_path.exists():
        raise CheckpointError(f"{run_dir} has checkpoints but no config.json; it cannot be resumed safely")
    saved, wanted = flat_config(load_config(saved_path)), flat_config(config)
    differing = sorted(k for k in wanted if wanted[k] != saved.get(k) and k not in _RESUMABLE_CHANGES)
    if differing:
        k = differing[0]
        raise CheckpointError(
            f"run directory {run_dir} was trained with {k}={saved.get(k)!r}, now {k}={wanted[k]!r}"
            f" (differing: {differing!r}); resume with the same config or choose another --run-dir"
        )


def _finished_run(config: TrainConfig, run_dir: Path, resume_dir: Path) -> TrainResult | None:
    """The result of a run that already reached `config.budget_steps`, read from its files; None if it has not.

    Finished means final_eval.json was written for the latest checkpoint's step (a run interrupted after its last
    checkpoint but before final_eval.json, or one being extended, has a later checkpoint than final_eval.json says)
    and that step reaches the budget. Re-running it would train one more batch and overwrite its results.
    """
    final_path = run_dir / "final_eval.json"
    if not final_path.exists():
        return None
    try:
        summary = json.loads(final_path.read_text())
        step = checkpoint_step(resume_dir)
        env_steps, final = int(summary["env_steps"]), summary["final_eval"]
        seeds = list(range(int(final["seed_first"]), int(final["seed_last"]) + 1))
        result = EvalResult(
            float(final["win_rate"]),
            float(final["mean_return"]),
            int(final["episodes"]),
            seeds,
            float(final["mean_length"]),
        )
    except (ValueError, KeyError, TypeError) as error:
        raise CheckpointError(
            f"{final_path} or {resume_dir / 'state.json'} cannot be read ({error!r}); the run "
            "directory is damaged: delete final_eval.json to resume from the latest checkpoint"
        ) from error
    if env_steps != step or env_steps < config.budget_steps:
        return None
    resumed = summary.get("resumed_from")
    found = best_checkpoint(run_dir / "checkpoints")
    collapse = summary.get("collapse")  # absent from runs finished before the trainer applied the rule
    return TrainResult(
        run_dir,
        env_steps,
        result,
        resumed if isinstance(resumed, int) else None,
        already_finished=True,
        best_eval=found[1] if found is not None else None,
        collapse=(
            Collapse(
                int(collapse["env_step"]),
                float(collapse["win_rate"]),
                int(collapse["high_step"]),
                float(collapse["high_win_rate"]),
            )
            if isinstance(collapse, dict)
            else None
        ),
    )


def _tensorboard(run_dir: Path, resumed_from: int | None) -> Any:
    from torch.utils.tensorboard import SummaryWriter  # noqa: PLC0415 - tensorboard and tqdm only when the run logs to them

    return SummaryWriter(str(run_dir / "tb"), purge_step=resumed_from)


def _progress_bar(config: TrainConfig, initial: int) -> Any:
    from tqdm import tqdm  # noqa: PLC0415 - tensorboard and tqdm only when the run logs to them

    return tqdm(
        total=config.budget_steps,
        initial=initial,
        unit="step",
        unit_scale=True,
        disable=not config.progress,
        dynamic_ncols=True,
        smoothing=0.1,
        desc=_label(config),
    )
