"""Read a finished (or interrupted) run back: its config, team spec and networks at a checkpoint."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch

from stsr_ros.contract import TeamSpec
from stsr_train.config import TrainConfig, load_config
from stsr_train.errors import CheckpointError, RetrainError, UntrustedCodeError
from stsr_train.method.learner import Learner
from stsr_train.running.checkpoint import (
    LATEST,
    WEIGHTS,
    best_checkpoint,
    checkpoint_step,
    find_checkpoint,
    load_checkpoint,
    load_spec,
    read_json,
)

__all__ = ["VERSIONS", "LoadedRun", "latest_model_version", "load_run", "scenario_to_play"]

VERSIONS = "model_versions"
"""Folder of a run's retrained forward-model versions (``retrain-model``)."""


@dataclass
class LoadedRun:
    run_dir: Path
    config: TrainConfig
    spec: TeamSpec
    learner: Learner
    step: int
    checkpoint_dir: Path
    model_version: str = ""
    """The model version loaded (``model_versions/vNNNN``, written by ``retrain-model``); empty: a checkpoint."""


def load_run(
    run_dir: Path | str,
    step: int | None = None,
    *,
    best: bool = False,
    model_versions: bool = False,
    device: torch.device | None = None,
) -> LoadedRun:
    """Config, spec and every network of the run at checkpoint `step` (None: the latest), on `device` (default: the
    CPU, whatever device trained the run).

    ``best``: the networks of the run's best greedy evaluation (``checkpoints/best.json``) instead.
    With ``model_versions`` and neither ``step`` nor ``best``, the latest model version (``model_versions/latest.json``)
    is loaded instead of the latest checkpoint when the run has one: what ``retrain-model`` improved gets deployed.
    """
    run_dir = Path(run_dir)
    for needed in ("config.json", "spec.json"):
        if not (run_dir / needed).exists():
            raise CheckpointError(f"{run_dir} has no {needed}; give the directory a `train` run wrote (--run-dir)")
    if best and step is not None:
        raise CheckpointError(f"step={step!r} and best=True name two checkpoints; give one of them")
    config = load_config(run_dir / "config.json")
    spec = load_spec(run_dir / "spec.json")
    version = None
    if model_versions and step is None and not best:
        version = latest_model_version(run_dir)
    directory = version or (_best_directory(run_dir) if best else find_checkpoint(run_dir / "checkpoints", step))
    learner = Learner(spec, config, device)
    learner.enter_rl_phase()  # as the checkpoint was trained
    load_checkpoint(directory, learner.modules())
    saved_step = checkpoint_step(directory)
    for module in learner.modules().values():
        module.eval()
    return LoadedRun(run_dir, config, spec, learner, saved_step, directory, version.name if version else "")


def _best_directory(run_dir: Path) -> Path:
    found = best_checkpoint(run_dir / "checkpoints")
    if found is None:
        raise CheckpointError(
            f"{run_dir} has no best checkpoint (no checkpoints/best.json): it was trained before the trainer kept "
            "one, or has not been evaluated yet; give --step N (one of its checkpoints/step_* steps) or the latest"
        )
    return found[0]


def latest_model_version(run: Path) -> Path | None:
    """The directory ``model_versions/latest.json`` names, or None."""
    pointer = run / VERSIONS / LATEST
    if not pointer.exists():
        return None
    record = read_json(pointer, "model-version pointer")
    if not isinstance(record, dict) or "dir" not in record:
        raise RetrainError(f"{pointer} has no field 'dir'; delete it to fall back to the latest checkpoint")
    directory: Path = run / VERSIONS / str(record["dir"])
    if not (directory / WEIGHTS).exists():
        raise RetrainError(
            f"{pointer} names {directory.name!r}, which lacks {WEIGHTS}; delete {pointer} to fall back "
            f"to the latest checkpoint"
        )
    return directory


def scenario_to_play(run: LoadedRun, given: str | None, *, trust_run: bool) -> str:
    """The scenario to build for a saved run: the one given on the command line, else the run's own.

    A run directory may come from someone else. Its config.json can name a ``package.module:factory`` scenario, and
    building it imports that module, which runs its code. So a run's own import path is followed only when the user
    named it on the command line (``--scenario``) or passed ``--trust-run``; built-in scenarios and .json scenario
    files are data and always allowed.
    """
    if given is not None:
        return given
    scenario = run.config.scenario
    if ":" in scenario and not trust_run:
        raise UntrustedCodeError(
            f"run {str(run.run_dir)!r} names scenario {scenario!r}, an import path: building it would run code "
            f"from a file you did not name. If you trust the run, pass --scenario {scenario} or --trust-run"
        )
    return scenario
