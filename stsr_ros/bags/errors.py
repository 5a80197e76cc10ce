"""Errors of the bag tools. Each message names the bag, the topic and the field, the rule broken and what to do."""

from __future__ import annotations

from stsr_ros.errors import StsrRosError

__all__ = ["BagContentError", "BagError", "BagFormatError", "BagSchemaError"]


class BagError(StsrRosError):
    """Base class of every error raised while reading, rebuilding or repairing bags."""


class BagFormatError(BagError):
    """The bag's files cannot be read: missing, truncated or corrupted storage, missing metadata."""


class BagSchemaError(BagError):
    """A topic's message type or its stored definition is unknown or differs from `msg_schemas/`."""


class BagContentError(BagError):
    """The messages do not fit the team: missing topics, wrong sizes, another scenario, inconsistent ids."""
