"""Errors of the environment adapters."""

from __future__ import annotations

from stsr_train.errors import StsrTrainError

__all__ = ["EnvAdapterError"]


class EnvAdapterError(StsrTrainError, ValueError):
    """An external environment cannot be adapted to the TeamEnv contract; the message says what to change."""
