"""Retraining the forward model from deployment bags, and writing the result as a new model version of the run.

    python -m stsr_train retrain-model --run RUN_DIR --bags BAG [BAG ...] [--scenario NAME] [--epochs 20]

1. The run's team (spec.json), config and base weights (the latest model version, else the latest checkpoint; with
   ``base="best"`` the checkpoint of the run's best evaluation) load.
2. The bags are streamed (never loaded whole) into per-agent transitions matched by agent, episode and step; each bag
   is checked first (definitions, topics, sizes, scenario), incomplete transitions are dropped and counted.
3. Episodes are split by a hash of (bag, episode id): ``holdout`` of them are never trained on.
4. The forward model (Eq. 1: encoder, the representation branch of adapters + shared layer, decoders) is fine-tuned
   on the rest for ``epochs`` passes over the bags, with the run's own loss and learning rate.
5. The held-out prediction error (Eq. 1's per-agent term, z at its mean) is measured before and after.
6. With ``representation="sync"`` the fine-tuned representation is copied into the agents' RL branch, as training
   initialises it (``Learner.initialise_from_forward_model``), so exported type policies use it.
7. The new version is written to ``model_versions/.tmp-*`` and renamed to ``model_versions/vNNNN`` once complete,
   then ``model_versions/latest.json`` points at it. It has the layout of a checkpoint directory
   (``weights.safetensors``, ``state.json``), so ``load_checkpoint`` / export take it like ``checkpoints/step_*``.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
import zlib
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
import torch

from stsr_ros.bags import BagError, TeamSteps, TransitionStats, iter_team_steps
from stsr_ros.contract import TeamSpec
from stsr_train.config import TrainConfig, load_config
from stsr_train.errors import RetrainError
from stsr_train.method.forward_model import ForwardModel, Transitions
from stsr_train.method.learner import Learner
from stsr_train.running.checkpoint import (
    BEST,
    LATEST,
    best_checkpoint,
    latest_checkpoint,
    load_checkpoint,
    load_spec,
    write_derived_checkpoint,
)
from stsr_train.running.run_dir import VERSIONS, latest_model_version

__all__ = ["RetrainConfig", "RetrainError", "RetrainResult", "retrain_model"]


@dataclass
class RetrainConfig:
    """What ``retrain-model`` does; defaults in code, one docstring per field."""

    run: Path
    """The run directory (holds config.json, spec.json, checkpoints/)."""
    bags: Sequence[Path]
    """rosbag2 bags (directories) recorded from the team."""
    scenario: str | None = None
    """The scenario the bags' /episode messages must name; default: the run's. Name a variant to retrain on it."""
    epochs: int = 20
    """Passes over the training part of the bags."""
    batch_size: int = 256
    """Team steps per update."""
    lr: float | None = None
    """Learning rate; default: the run's forward_model.lr."""
    holdout: float = 0.2
    """Fraction of episodes held out to measure the prediction error (split by a hash of bag name and episode id)."""
    shuffle_buffer: int = 8192
    """Team steps mixed before batching (the bags stream in time order)."""
    base: Literal["latest", "best"] = "latest"
    """Weights to start from: latest = the latest model version, else the latest checkpoint; best = the checkpoint
    of the run's best evaluation during training (checkpoints/best.json), for a team deployed with `export --best`."""
    representation: Literal["sync", "keep"] = "sync"
    """sync: copy the fine-tuned representation into the agents' RL branch (new policies); keep: leave the agents."""
    seed: int = 0
    """Torch and shuffling seed."""


@dataclass
class RetrainResult:
    version_dir: Path
    base: str
    train_team_steps: int
    holdout_team_steps: int
    error_before: float
    error_after: float
    stats: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["version_dir"] = str(self.version_dir)
        return out


def _load_run(run: Path, base_choice: str = "latest") -> tuple[TrainConfig, TeamSpec, Path]:
    for name in ("config.json", "spec.json"):
        if not (run / name).exists():
            raise RetrainError(f"run directory {str(run)!r} has no {name}; give a directory written by `train`")
    config = load_config(run / "config.json")
    spec = load_spec(run / "spec.json")
    if not config.uses_forward_model:
        raise RetrainError(
            f"run {str(run)!r} trained method={config.method!r}, which has no forward model to retrain; "
            f"give an STSR run"
        )
    if base_choice == "best":
        found = best_checkpoint(run / "checkpoints")
        if found is None:
            raise RetrainError(
                f"run {str(run)!r} has no best checkpoint (checkpoints/{BEST}): it was trained before the trainer "
                "kept one; retrain from the latest (--base latest)"
            )
        return config, spec, found[0]
    if base_choice != "latest":
        raise RetrainError(f"base={base_choice!r} is not allowed; choose latest or best")
    base: Path | None = latest_model_version(run) or latest_checkpoint(run / "checkpoints")
    if base is None:
        raise RetrainError(f"run {str(run)!r} has no checkpoint yet (checkpoints/{LATEST}); train it first")
    return config, spec, base


def _in_holdout(bag: Path, episode_id: npt.NDArray[np.uint64], fraction: float) -> npt.NDArray[np.bool_]:
    unique, inverse = np.unique(episode_id, return_inverse=True)
    held = np.array(
        [zlib.crc32(f"{bag.name}:{int(e)}".encode()) % 10_000 < fraction * 10_000 for e in unique], dtype=np.bool_
    )
    return held[inverse.reshape(-1)]


def _to_transitions(spec: TeamSpec, steps: TeamSteps) -> Transitions:
    offset = 0
    actions, active = {}, []
    for agent_type in spec.types:
        actions[agent_type.name] = torch.from_numpy(steps.actions[:, None, offset : offset + agent_type.n_agents])
        mask = steps.action_mask[agent_type.name]
        active.append(mask[..., 1:].any(-1) if agent_type.n_actions > 1 else mask[..., 0])
        offset += agent_type.n_agents
    alive = np.concatenate(active, axis=-1)
    return Transitions(
        obs={k: torch.from_numpy(v[:, None]) for k, v in steps.obs.items()},
        action_onehot={t.name: torch.nn.functional.one_hot(actions[t.name], t.n_actions).float() for t in spec.types},
        next_obs={k: torch.from_numpy(v[:, None]) for k, v in steps.next_obs.items()},
        reward=torch.from_numpy(steps.reward[:, None]),
        valid=torch.from_numpy((steps.valid & alive)[:, None]),
    )


def _concat_steps(parts: list[TeamSteps]) -> TeamSteps:
    first = parts[0]
    return TeamSteps(
        np.concatenate([p.episode_id for p in parts]),
        np.concatenate([p.step for p in parts]),
        {k: np.concatenate([p.obs[k] for p in parts]) for k in first.obs},
        {k: np.concatenate([p.action_mask[k] for p in parts]) for k in first.action_mask},
        {k: np.concatenate([p.next_obs[k] for p in parts]) for k in first.next_obs},
        np.concatenate([p.actions for p in parts]),
        np.concatenate([p.reward for p in parts]),
        np.concatenate([p.terminated for p in parts]),
        np.concatenate([p.valid for p in parts]),
    )


class _Data:
    """The bags as a stream of team steps, split into the training and held-out parts."""

    def __init__(self, config: RetrainConfig, spec: TeamSpec, scenario: str) -> None:
        self.config, self.spec, self.scenario = config, spec, scenario

    def stream(self, part: Literal["train", "holdout"], stats: TransitionStats | None = None) -> Iterator[TeamSteps]:
        try:
            for bag, steps in iter_team_steps(self.config.bags, self.spec, scenario=self.scenario, stats=stats):
                held = _in_holdout(bag, steps.episode_id, self.config.holdout)
                rows = np.flatnonzero(held if part == "holdout" else ~held)
                if len(rows):
                    yield steps.take(rows)
        except BagError as error:
            raise RetrainError(f"{error} (nothing was written to {str(self.config.run)!r})") from error

    def batches(self, rng: np.random.Generator) -> Iterator[TeamSteps]:
        """Shuffled training batches of one pass over the bags."""
        buffer: list[TeamSteps] = []
        held = 0
        size = self.config.batch_size
        for steps in self.stream("train"):
            buffer.append(steps)
            held += len(steps)
            if held >= self.config.shuffle_buffer:
                pool = _concat_steps(buffer)
                order = rng.permutation(len(pool))
                full = len(order) // size * size
                for start in range(0, full, size):
                    yield pool.take(order[start : start + size])
                buffer, held = ([pool.take(order[full:])], len(order) - full) if full < len(order) else ([], 0)
        if held:
            pool = _concat_steps(buffer)
            order = rng.permutation(len(pool))
            for start in range(0, len(order), size):
                yield pool.take(order[start : start + size])


@torch.no_grad()
def _holdout_error(model: ForwardModel, spec: TeamSpec, data: _Data) -> tuple[float, int]:
    """Mean Eq. 1 prediction error per valid (agent, step) on the held-out episodes, z at its mean."""
    model.eval()
    mu, _ = model.encode()
    total, count, steps = 0.0, 0, 0
    for part in data.stream("holdout"):
        transitions = _to_transitions(spec, part)
        z = mu[model.agent_identity].expand(len(part), 1, -1, -1)
        errors = model.prediction_errors(transitions, z)
        valid = transitions.valid
        total += float(errors[valid].sum())
        count += int(valid.sum())
        steps += len(part)
    model.train()
    return (total / count if count else float("nan")), steps


def retrain_model(config: RetrainConfig) -> RetrainResult:
    """Fine-tune the run's forward model on the bags and write a new model version; see the module doc."""
    run = Path(config.run)
    if not config.bags:
        raise RetrainError("no bags given; pass --bags BAG [BAG ...]")
    if not 0.0 < config.holdout < 1.0:
        raise RetrainError(f"holdout={config.holdout!r} must lie strictly between 0 and 1")
    train_config, spec, base = _load_run(run, config.base)
    scenario = config.scenario or train_config.scenario
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    learner = Learner(spec, train_config)
    load_checkpoint(base, learner.modules())
    model = learner.forward_model
    assert model is not None  # uses_forward_model was checked

    data = _Data(config, spec, scenario)
    stats = TransitionStats()
    # The first pass checks every bag and measures the starting error; it fails before anything is trained or written.
    for _ in data.stream("train", stats):
        pass
    error_before, holdout_steps = _holdout_error(model, spec, data)
    if stats.total_transitions == 0:
        raise RetrainError(
            f"bags {[str(b) for b in config.bags]!r} hold no complete transition "
            f"(dropped: {stats.dropped!r}); record with the team's action topics"
        )
    if holdout_steps == 0:
        raise RetrainError(
            f"no episode fell into the held-out part (holdout={config.holdout}); record more episodes "
            f"or raise --holdout"
        )
    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr or train_config.forward_model.lr)
    train_steps = 0
    for epoch in range(config.epochs):
        for batch in data.batches(rng):
            loss = model.loss(_to_transitions(spec, batch))
            optimizer.zero_grad()
            loss.total.backward()  # type: ignore[no-untyped-call]
            torch.nn.utils.clip_grad_norm_(model.parameters(), train_config.learner.grad_clip)
            optimizer.step()
            if epoch == 0:
                train_steps += len(batch)
    error_after, _ = _holdout_error(model, spec, data)
    if not np.isfinite(error_after):
        raise RetrainError(f"the held-out error after retraining is {error_after!r}; lower --lr. Nothing was written")
    if config.representation == "sync":
        learner.initialise_from_forward_model()
    version_dir = _write_version(
        run,
        base,
        learner,
        {
            "base": str(base.relative_to(run)),
            "bags": [str(b) for b in config.bags],
            "scenario": scenario,
            "holdout": config.holdout,
            "epochs": config.epochs,
            "representation": config.representation,
            "error_before": error_before,
            "error_after": error_after,
            "train_team_steps": train_steps,
            "holdout_team_steps": holdout_steps,
            "transitions": stats.as_dict(),
        },
    )
    return RetrainResult(
        version_dir, str(base.relative_to(run)), train_steps, holdout_steps, error_before, error_after, stats.as_dict()
    )


def _write_version(run: Path, base: Path, learner: Learner, record: dict[str, Any]) -> Path:
    """Write the new version in a temporary directory and rename it into place; latest.json moves last."""
    versions = run / VERSIONS
    versions.mkdir(exist_ok=True)
    numbers = [int(p.name[1:]) for p in versions.glob("v[0-9]*") if p.name[1:].isdigit()]
    name = f"v{max(numbers, default=0) + 1:04d}"
    tmp = Path(tempfile.mkdtemp(prefix=f".tmp-{name}-", dir=versions))
    try:
        retrained = {k: m for k, m in learner.modules().items() if k in ("forward_model", "agent", "target_agent")}
        write_derived_checkpoint(base, tmp, retrained, {"model_version": {"name": name, **record}})
        record = {"name": name, "created": time.strftime("%Y-%m-%dT%H:%M:%S"), **record}
        (tmp / "version.json").write_text(json.dumps(record, indent=1) + "\n")
        final = versions / name
        os.rename(tmp, final)  # fails rather than overwrite if another retrain took the name meanwhile
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    pointer = versions / (LATEST + ".tmp")
    pointer.write_text(json.dumps({"version": name, "dir": name}) + "\n")
    os.replace(pointer, versions / LATEST)
    return final
