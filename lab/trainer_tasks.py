"""The tasks of a grid's jobs (``lab.tasks.Task("lab.trainer_tasks:train", {...})``), run in a job's worker process.

Each calls the product's own function of a typed argument dataclass, as the command line would after parsing it:
``stsr_train.cli.train.train(TrainArgs)``, ``evaluate_saved_run(EvalArgs)``, ``represent(RepresentArgs)``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from stsr_train.cli.evaluate import EvalArgs, evaluate_saved_run
from stsr_train.cli.represent import RepresentArgs
from stsr_train.cli.represent import represent as represent_command
from stsr_train.cli.train import TrainArgs
from stsr_train.cli.train import train as train_command
from stsr_train.config import config_from_dict

__all__ = ["represent", "train", "transfer"]


def train(config: dict[str, Any]) -> int:
    """A training run of ``config`` (a whole `TrainConfig` as a dict), as ``python -m stsr_train train`` runs it."""
    return train_command(TrainArgs(config=config_from_dict(config)))


def transfer(run_dir: str, scenario: str, episodes: int, seed: int, out: str) -> int:
    """Greedy evaluation of a trained run on another team (zero-shot transfer), as ``eval`` runs it."""
    args = EvalArgs(run_dir=Path(run_dir), scenario=scenario, episodes=episodes, seed=seed, out=Path(out))
    return evaluate_saved_run(args)


def represent(run_dir: str, out: str) -> int:
    """Paper Fig. 8 of a trained run, as ``represent --trust-run`` makes it (the run is the grid's own)."""
    return represent_command(RepresentArgs(run_dir=Path(run_dir), out=Path(out), trust_run=True))
