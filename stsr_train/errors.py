"""Exceptions of the trainer. Each message names the bad value, the rule it broke and what to do."""

from __future__ import annotations

__all__ = [
    "BagReportError",
    "CheckpointError",
    "ConfigError",
    "PolicyInterfaceError",
    "ReplayBufferError",
    "RetrainError",
    "StsrTrainError",
    "TeamSpecError",
    "TrainingDivergedError",
    "UntrustedCodeError",
]


class StsrTrainError(Exception):
    """Base class of every error raised by `stsr_train`."""


class ConfigError(StsrTrainError, ValueError):
    """A configuration field has a value outside its allowed set or range."""


class TeamSpecError(StsrTrainError, ValueError):
    """An environment's team description cannot be trained on (e.g. agents without a type)."""


class TrainingDivergedError(StsrTrainError, RuntimeError):
    """A loss or gradient became NaN/inf or exploded; the last good checkpoint is kept."""


class CheckpointError(StsrTrainError, RuntimeError):
    """A run directory or checkpoint is missing, incomplete or does not match the configuration."""


class PolicyInterfaceError(StsrTrainError, ValueError):
    """A run cannot be served as per-type policies (its method does not learn one policy per type)."""


class BagReportError(StsrTrainError, ValueError):
    """The bags cannot be reported on (bad bag, unknown team)."""


class RetrainError(StsrTrainError, ValueError):
    """The run or the bags cannot be retrained from; nothing was written."""


class UntrustedCodeError(StsrTrainError, PermissionError):
    """A file (a run's config.json) names code to import that the user did not name on the command line."""


class ReplayBufferError(StsrTrainError, ValueError):
    """Episodes or a replay snapshot do not fit the replay buffer (capacity, team, or how episodes are laid out)."""
