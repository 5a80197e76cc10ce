"""``python -m stsr_train retrain-model``: retrain a run's forward model from recorded bags (a new model version)."""

from __future__ import annotations

import json

from stsr_train.cli._dataclass_args import Subcommand
from stsr_train.robots.retrain import RetrainConfig

__all__ = ["COMMAND"]


def retrain_model(config: RetrainConfig) -> int:
    """Prints the result as JSON and the held-out prediction error before and after."""
    from stsr_train.robots.retrain import retrain_model as retrain  # noqa: PLC0415 - torch only when the command runs (fast --help)

    result = retrain(config)
    stats = result.stats
    print(
        f"transitions: {stats['transitions']} (dropped {stats['dropped']}); team steps: {result.train_team_steps} "
        f"train, {result.holdout_team_steps} held out"
    )
    print(f"held-out prediction error: before {result.error_before:.5g}, after {result.error_after:.5g}")
    print(f"new model version: {result.version_dir}")
    print(json.dumps(result.as_dict()))
    return 0


COMMAND = Subcommand(
    args=RetrainConfig,
    run=retrain_model,
    description="Retrain the forward model of a run from rosbag2 bags; the result is a new model version of the run "
    "(model_versions/), which export and eval then use.",
)
