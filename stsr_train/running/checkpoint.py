"""Checkpoints without pickle: tensors in safetensors, everything else in JSON.

    checkpoints/step_000123456/weights.safetensors   modules ("agent.", "mixer.", ...), optimiser tensors, torch RNG
    checkpoints/step_000123456/state.json            counters, optimiser hyper-parameters, numpy RNG, normalisers
    checkpoints/step_000123456/replay.safetensors    the replay buffer (latest checkpoint of an unfinished run only)
    checkpoints/latest.json                          {"step": 123456, "dir": "step_000123456"}, written last
    checkpoints/best_000120000/                      the networks at the run's best greedy evaluation so far
    checkpoints/best.json                            that evaluation and {"dir": "best_000120000"}, written last

`latest.json` is replaced atomically after both files are complete, so an interruption mid-write leaves the previous
checkpoint as the one a resume loads; a diverged update never reaches a checkpoint. The replay snapshot makes a resumed
run continue exactly as the uninterrupted one would; it is large (episodes x steps x agents x obs), so only the latest
checkpoint keeps it and a finished run drops it (`drop_replay`).

The best checkpoint holds the modules as they were evaluated (no optimiser state: it is for playing and exporting,
not for resuming); `best.json` is replaced atomically after it is complete. The best that the latest complete
checkpoint records is kept until a later checkpoint records a newer one, so a resume (which trains again from that
checkpoint) can go back to it (`sync_best`) and best.json always names a best of the run's logged evaluations.

Tensors are written from CPU copies and read onto the CPU, whatever device trained the run (`TrainConfig.device`):
`load_state_dict` then copies them to wherever the modules live, so a run trained on a GPU resumes, evaluates and
exports on a machine without one.
"""

from __future__ import annotations

import json
import os
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from safetensors import safe_open
from safetensors.torch import load_file, save_file
from torch import nn

from stsr_ros.contract import TeamSpec
from stsr_train import typed_data
from stsr_train.errors import CheckpointError

__all__ = [
    "BestEvaluation",
    "CheckpointWriter",
    "PreparedCheckpoint",
    "best_checkpoint",
    "check_checkpoint",
    "checkpoint_step",
    "drop_replay",
    "latest_checkpoint",
    "load_checkpoint",
    "load_replay",
    "load_spec",
    "prepare_checkpoint",
    "read_json",
    "save_spec",
    "spec_from_dict",
    "spec_to_dict",
    "sync_best",
    "write_best",
    "write_checkpoint",
    "write_derived_checkpoint",
]

# module state added by issue 11 (input normalisers, the forward model's copy of the reward scale): a checkpoint
# written before it lacks these, and its config (load_config) has them switched off, i.e. the identity
_STATE_NORMALIZER = "state_normalizer"


def _added_later(key: str) -> bool:
    return key.startswith("obs_normalizers.") or key == "reward_scale"


WEIGHTS = "weights.safetensors"
STATE = "state.json"
LATEST = "latest.json"
BEST = "best.json"
REPLAY = "replay.safetensors"


@dataclass
class PreparedCheckpoint:
    """Everything one checkpoint writes, copied out of the live modules: safe to write while training goes on."""

    root: Path
    step: int
    tensors: dict[str, torch.Tensor]
    state_json: str
    replay: dict[str, torch.Tensor] | None

    @property
    def directory(self) -> Path:
        return self.root / f"step_{self.step:09d}"


def prepare_checkpoint(
    checkpoint_root: Path,
    step: int,
    modules: dict[str, nn.Module],
    optimizers: dict[str, torch.optim.Optimizer],
    state: dict[str, Any],
    *,
    extra_tensors: dict[str, torch.Tensor] | None = None,
    replay: dict[str, torch.Tensor] | None = None,
) -> PreparedCheckpoint:
    """Copy the modules, optimisers, state (and the replay snapshot, already a copy) for `write_checkpoint`."""
    tensors: dict[str, torch.Tensor] = {}
    for name, module in modules.items():
        for key, value in module.state_dict().items():
            tensors[f"{name}.{key}"] = _host_copy(value)
    optimizer_json: dict[str, Any] = {}
    for name, optimizer in optimizers.items():
        saved = optimizer.state_dict()
        scalars: dict[str, dict[str, Any]] = {}
        for index, per_param in saved["state"].items():
            for key, value in per_param.items():
                if isinstance(value, torch.Tensor):
                    tensors[f"{name}.state.{index}.{key}"] = _host_copy(value)
                else:
                    scalars.setdefault(str(index), {})[key] = value
        optimizer_json[name] = {
            "param_groups": saved["param_groups"],
            "scalars": scalars,
            "indices": sorted(int(i) for i in saved["state"]),
        }
    for key, value in (extra_tensors or {}).items():
        tensors[f"extra.{key}"] = _host_copy(value)
    state_json = json.dumps({"step": step, "state": state, "optimizers": optimizer_json}, indent=1)
    return PreparedCheckpoint(checkpoint_root, step, tensors, state_json, replay)


def _host_copy(value: torch.Tensor) -> torch.Tensor:
    """A contiguous CPU copy, detached from the live module (written while training goes on)."""
    return value.detach().to("cpu", copy=True).contiguous()


def write_checkpoint(prepared: PreparedCheckpoint) -> Path:
    """Write a prepared checkpoint and point latest.json at it (last); returns its directory.

    With a replay snapshot, the older checkpoints' snapshots are removed once latest.json names the new one.
    """
    directory = prepared.directory
    directory.mkdir(parents=True, exist_ok=True)
    save_file(prepared.tensors, str(directory / WEIGHTS))
    if prepared.replay is not None:
        save_file(prepared.replay, str(directory / REPLAY))
    (directory / STATE).write_text(prepared.state_json)
    _write_atomic(prepared.root / LATEST, json.dumps({"step": prepared.step, "dir": directory.name}) + "\n")
    if prepared.replay is not None:
        for older in prepared.root.glob(f"step_*/{REPLAY}"):
            if older.parent != directory:
                older.unlink()
    return directory


class CheckpointWriter:
    """Writes prepared checkpoints on one background thread, one at a time, while training goes on.

    A checkpoint with a replay snapshot is a few hundred MB; its write (which releases the GIL) overlaps the next
    rollouts and updates. `submit` first waits for the previous write; `wait` re-raises a failed write.
    """

    def __init__(self) -> None:
        self._thread: threading.Thread | None = None
        self._pending: PreparedCheckpoint | None = None
        self._error: BaseException | None = None

    def submit(self, prepared: PreparedCheckpoint) -> None:
        self.wait()
        self._pending = prepared
        self._thread = threading.Thread(target=self._write, args=(prepared,), name="checkpoint-writer")
        self._thread.start()

    def _write(self, prepared: PreparedCheckpoint) -> None:
        try:
            write_checkpoint(prepared)
        except BaseException as error:  # handed to the training thread by wait()
            self._error = error

    def wait(self) -> None:
        """Block until the submitted checkpoint is on disk; raises CheckpointError if writing it failed."""
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        error, self._error = self._error, None
        if error is not None and self._pending is not None:
            raise CheckpointError(f"writing checkpoint {self._pending.directory} failed: {error}") from error


@dataclass(frozen=True)
class BestEvaluation:
    """The greedy evaluation a best checkpoint was taken at (the trainer's eval.csv row of that step)."""

    env_step: int
    win_rate: float
    mean_return: float
    episodes: int

    def key(self) -> tuple[float, float]:
        """Better means a higher win rate, then a higher return (an env without a win flag: the return alone)."""
        return (self.win_rate, self.mean_return)

    def as_dict(self) -> dict[str, Any]:
        return {
            "env_step": self.env_step,
            "win_rate": self.win_rate,
            "mean_return": self.mean_return,
            "episodes": self.episodes,
        }


def _best_dir(checkpoint_root: Path, env_step: int) -> Path:
    return checkpoint_root / f"best_{env_step:09d}"


def write_best(
    checkpoint_root: Path, modules: dict[str, nn.Module], evaluation: BestEvaluation, *, keep: int | None = None
) -> Path:
    """Write the modules as the run's best checkpoint and point best.json at it (last); then remove the other best
    directories except the one of env step ``keep`` (the best that the latest complete checkpoint records, which a
    resume from that checkpoint goes back to: `sync_best`)."""
    directory = _best_dir(checkpoint_root, evaluation.env_step)
    prepared = prepare_checkpoint(
        checkpoint_root, evaluation.env_step, modules, {}, {"best_eval": evaluation.as_dict()}
    )
    directory.mkdir(parents=True, exist_ok=True)
    save_file(prepared.tensors, str(directory / WEIGHTS))
    (directory / STATE).write_text(prepared.state_json)
    _write_atomic(checkpoint_root / BEST, json.dumps({**evaluation.as_dict(), "dir": directory.name}) + "\n")
    _prune_best(
        checkpoint_root, {directory.name} | ({_best_dir(checkpoint_root, keep).name} if keep is not None else set())
    )
    return directory


def sync_best(checkpoint_root: Path, evaluation: BestEvaluation | None) -> bool:
    """Make best.json name ``evaluation`` (the best a checkpoint recorded; None: no best yet) and remove every other
    best directory: on a resume, a best written after that checkpoint belongs to the part of the run that is trained
    again. False when the recorded best's directory is missing (then no best is kept)."""
    pointer = checkpoint_root / BEST
    if evaluation is not None:
        directory = _best_dir(checkpoint_root, evaluation.env_step)
        if (directory / WEIGHTS).exists() and (directory / STATE).exists():
            _write_atomic(pointer, json.dumps({**evaluation.as_dict(), "dir": directory.name}) + "\n")
            _prune_best(checkpoint_root, {directory.name})
            return True
    pointer.unlink(missing_ok=True)
    _prune_best(checkpoint_root, set())
    return evaluation is None


def _prune_best(checkpoint_root: Path, keep: set[str]) -> None:
    for older in checkpoint_root.glob("best_*"):
        if older.name not in keep and older.is_dir():
            for path in older.iterdir():
                path.unlink()
            older.rmdir()


def read_json(path: Path, what: str) -> Any:
    """The JSON document of a run-directory file the trainer wrote, or a CheckpointError naming the file and what is
    wrong with it (missing, unreadable, not JSON)."""
    return typed_data.read_json(path, what, CheckpointError)


def _field(record: Any, key: str, path: Path) -> Any:
    """``record[key]`` of the JSON file ``path``, or a CheckpointError naming the file and the missing field."""
    if not isinstance(record, dict) or key not in record:
        raise CheckpointError(f"{path} has no field {key!r}; the run directory is damaged (the trainer writes it)")
    return record[key]


def _pointed(pointer: Path) -> str:
    """The checkpoint directory name a pointer file (latest.json, best.json) holds."""
    return str(_field(read_json(pointer, "checkpoint pointer"), "dir", pointer))


def _tensors(path: Path) -> dict[str, torch.Tensor]:
    """The tensors of a checkpoint's weights file (on the CPU), or a CheckpointError naming a damaged file."""
    try:
        return load_file(str(path), device="cpu")
    except FileNotFoundError as error:
        raise CheckpointError(f"checkpoint weights {path} are missing; the run directory is incomplete") from error
    except Exception as error:  # safetensors raises its own SafetensorError (and OSError) for a damaged file
        raise _damaged_weights(path, error) from error


def _damaged_weights(path: Path, error: Exception) -> CheckpointError:
    return CheckpointError(
        f"checkpoint weights {path} cannot be read ({error}); the file is damaged: use another checkpoint "
        "(--step N of the run's checkpoints/step_*) or restore the run from a copy"
    )


def best_checkpoint(checkpoint_root: Path) -> tuple[Path, BestEvaluation] | None:
    """The best checkpoint best.json names and its evaluation, or None when the run wrote none."""
    pointer = checkpoint_root / BEST
    if not pointer.exists():
        return None
    record = read_json(pointer, "best-checkpoint pointer")
    directory: Path = checkpoint_root / str(_field(record, "dir", pointer))
    if not (directory / WEIGHTS).exists() or not (directory / STATE).exists():
        raise CheckpointError(
            f"{pointer} names {directory.name!r} but {directory} lacks {WEIGHTS} or {STATE}; the run directory is "
            "damaged: delete best.json (the periodic checkpoints are unaffected)"
        )
    try:
        evaluation = BestEvaluation(
            int(record["env_step"]), float(record["win_rate"]), float(record["mean_return"]), int(record["episodes"])
        )
    except (KeyError, TypeError, ValueError) as error:
        raise CheckpointError(
            f"{pointer} lacks a readable evaluation ({type(error).__name__}: {error}); the run directory is damaged: "
            "delete best.json (the periodic checkpoints are unaffected)"
        ) from error
    return directory, evaluation


def write_derived_checkpoint(
    base: Path, directory: Path, modules: dict[str, nn.Module], state_updates: dict[str, Any]
) -> None:
    """Write into ``directory`` the checkpoint ``base`` with the tensors of ``modules`` replaced by theirs (the other
    modules' and the optimisers' tensors kept) and ``state_updates`` added to its state (``retrain-model``'s model
    versions: the layout of a checkpoint, so that `load_checkpoint` and export take them like ``step_*``)."""
    tensors = _tensors(base / WEIGHTS)
    for name, module in modules.items():
        for key, value in module.state_dict().items():
            tensors[f"{name}.{key}"] = _host_copy(value)
    save_file(tensors, str(directory / WEIGHTS))
    state = read_json(base / STATE, "checkpoint state")
    state.update(state_updates)
    (directory / STATE).write_text(json.dumps(state, indent=1) + "\n")


def load_replay(directory: Path) -> dict[str, torch.Tensor] | None:
    """The replay snapshot of a checkpoint, or None when it has none."""
    path = directory / REPLAY
    if not path.exists():
        return None
    try:
        return load_file(str(path), device="cpu")
    except Exception as error:  # safetensors raises its own SafetensorError (and OSError) for a damaged file
        raise CheckpointError(
            f"replay snapshot {path} cannot be read ({error}); delete it to resume without it (the run then refills "
            "one batch with its current policy and is no longer bit-identical to an uninterrupted run)"
        ) from error


def drop_replay(checkpoint_root: Path) -> None:
    """Remove every replay snapshot of a run (it has finished; the snapshots only served an exact resume)."""
    for path in checkpoint_root.glob(f"step_*/{REPLAY}"):
        path.unlink()


def latest_checkpoint(checkpoint_root: Path) -> Path | None:
    """The directory latest.json names, or None when the run has no checkpoint yet."""
    pointer = checkpoint_root / LATEST
    if not pointer.exists():
        return None
    directory: Path = checkpoint_root / _pointed(pointer)
    if not (directory / WEIGHTS).exists() or not (directory / STATE).exists():
        raise CheckpointError(
            f"{pointer} names {directory.name!r} but {directory} lacks {WEIGHTS} or {STATE}; the run directory is "
            "damaged: delete latest.json to start over or point it at a complete step_* directory"
        )
    return directory


def find_checkpoint(checkpoint_root: Path, step: int | None) -> Path:
    """The checkpoint of `step` (None: the latest), with an error naming the available steps."""
    if step is None:
        found = latest_checkpoint(checkpoint_root)
        if found is None:
            raise CheckpointError(f"{checkpoint_root} holds no checkpoint (no {LATEST}); train the run first")
        return found
    directory = checkpoint_root / f"step_{step:09d}"
    if not (directory / WEIGHTS).exists():
        steps = sorted(int(p.name.split("_")[1]) for p in checkpoint_root.glob("step_*") if (p / WEIGHTS).exists())
        raise CheckpointError(f"no checkpoint at step={step!r} in {checkpoint_root}; available steps: {steps!r}")
    return directory


def check_checkpoint(directory: Path) -> None:
    """Raise the CheckpointError `load_checkpoint` would for a damaged state.json or weights file, reading only the
    state and the weights' header: a resume checks this before it writes anything."""
    state_path = directory / STATE
    state = read_json(state_path, "checkpoint state")
    _field(state, "state", state_path)
    _field(state, "step", state_path)
    try:
        with safe_open(str(directory / WEIGHTS), framework="pt", device="cpu") as weights:
            weights.keys()
    except Exception as error:  # safetensors raises its own SafetensorError (and OSError) for a damaged file
        raise _damaged_weights(directory / WEIGHTS, error) from error


def load_checkpoint(
    directory: Path,
    modules: dict[str, nn.Module],
    optimizers: dict[str, torch.optim.Optimizer] | None = None,
) -> tuple[dict[str, Any], dict[str, torch.Tensor]]:
    """Load module (and optimiser) state in place, onto the modules' device; returns the JSON state and the extra
    tensors (on the CPU)."""
    tensors = _tensors(directory / WEIGHTS)
    state_path = directory / STATE
    saved = read_json(state_path, "checkpoint state")
    saved_state = _field(saved, "state", state_path)
    for name, module in modules.items():
        prefix = f"{name}."
        own = {k[len(prefix) :]: v for k, v in tensors.items() if k.startswith(prefix)}
        if not own and name == _STATE_NORMALIZER:
            continue  # a checkpoint from before input normalisation: the (disabled) normaliser keeps its identity
        if not own:
            raise CheckpointError(f"{directory} holds no weights for module {name!r}; it was written by another method")
        missing = set(module.state_dict()) - set(own)
        module.load_state_dict(own, strict=not missing or not all(_added_later(k) for k in missing))
    for name, optimizer in (optimizers or {}).items():
        record = _field(_field(saved, "optimizers", state_path), name, state_path)
        state: dict[int, dict[str, Any]] = {}
        for index in record["indices"]:
            prefix = f"{name}.state.{index}."
            entry: dict[str, Any] = {k[len(prefix) :]: v for k, v in tensors.items() if k.startswith(prefix)}
            entry.update(record["scalars"].get(str(index), {}))
            state[int(index)] = entry
        optimizer.load_state_dict({"state": state, "param_groups": record["param_groups"]})
    extras = {k[len("extra.") :]: v for k, v in tensors.items() if k.startswith("extra.")}
    return saved_state, extras


def checkpoint_step(directory: Path) -> int:
    """The env step a checkpoint directory (or a model version) was written at, from its state.json."""
    path = directory / STATE
    return int(_field(read_json(path, "checkpoint state"), "step", path))


def load_module_tensors(directory: Path, name: str) -> dict[str, torch.Tensor]:
    """The state dict of one module from a checkpoint (for evaluation and export), on the CPU."""
    tensors = _tensors(directory / WEIGHTS)
    prefix = f"{name}."
    return {k[len(prefix) :]: v for k, v in tensors.items() if k.startswith(prefix)}


def spec_to_dict(spec: TeamSpec) -> dict[str, Any]:
    return spec.to_dict()


def spec_from_dict(data: dict[str, Any]) -> TeamSpec:
    return TeamSpec.from_dict(data)


def save_spec(spec: TeamSpec, path: Path) -> None:
    path.write_text(json.dumps(spec_to_dict(spec), indent=1) + "\n")


def load_spec(path: Path) -> TeamSpec:
    data = read_json(path, "team spec")
    try:
        return spec_from_dict(data)
    except (KeyError, TypeError, ValueError, AttributeError) as error:
        raise CheckpointError(
            f"team spec {path} does not describe a team ({type(error).__name__}: {error}); the trainer writes it: "
            "restore it from a copy of the run or train again"
        ) from error


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)
