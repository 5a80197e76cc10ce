"""Exceptions of the lab. Each message names the bad value, the rule it broke and what to do."""

from __future__ import annotations

__all__ = ["CompareError", "LabError"]


class LabError(Exception):
    """Base class of every error raised by `lab`."""


class CompareError(LabError, ValueError):
    """A comparison grid, its command line or its results are not usable; the message says what to change."""
