"""Errors raised by the skirmish simulator. Each message names the bad value, the rule and what to do."""

from __future__ import annotations

__all__ = ["InvalidActionError", "ScenarioError", "SimError", "UnknownScenarioError"]


class SimError(Exception):
    """Base class of every error the simulator raises."""


class ScenarioError(SimError, ValueError):
    """A scenario file is malformed: the message names the file, the field and the rule."""


class UnknownScenarioError(SimError, KeyError):
    """A scenario name that is neither built in nor a path to a file; the message lists the available ones."""

    def __str__(self) -> str:  # KeyError would quote the whole message
        return str(self.args[0]) if self.args else ""


class InvalidActionError(SimError, ValueError):
    """Strict mode only: an agent chose an action its mask forbids or that is out of range."""
