"""The agent's plausibility rule for episode ids: one packet with a far-future id must not silence a robot.

Episode ids only move forward, so an agent drops observations of an episode older than its current one. Adopting any
higher id at once let one packet with ``episode_id`` 2^64-1 make every later real observation "stale" (found by the
second security review: 151 of 171 steps missing). A simulator moves one episode at a time, so a forward jump larger
than ``max_jump`` episodes is not adopted on one message: it is adopted only once ``CONFIRMING_STEPS`` observations of
that same episode have arrived with consecutive steps (a simulator that really jumped, e.g. after the robot was cut
off for many episodes, keeps sending; a single rogue packet does not). Until then each such observation is dropped and
counted ``implausible_episode``. A writer that keeps sending a plausible stream can still steer a robot: that needs
access control on the topic (SROS2, docs/DEPLOYMENT.md).

The first episode a robot sees has nothing to be compared with, so it is adopted at once (a robot may join a run at
any episode). If that was a rogue packet, the real stream then looks stale; so while the adopted episode is
*unconfirmed* (no observation of its next step has followed), an older episode seen on ``CONFIRMING_STEPS``
consecutive steps replaces it (:meth:`EpisodeJumpGuard.confirms`): one packet ahead of the first real observation
costs the robot two steps, not the run.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["CONFIRMING_STEPS", "DEFAULT_MAX_EPISODE_JUMP", "EpisodeJumpGuard"]

DEFAULT_MAX_EPISODE_JUMP = 1000
"""Forward jumps of up to this many episodes are adopted at once (observations lost over a few episodes)."""
CONFIRMING_STEPS = 3
"""Consecutive-step observations of one far-ahead episode that make the agent adopt it."""


@dataclass
class EpisodeJumpGuard:
    """Tells an observation of a far-ahead episode to wait for confirmation (see the module docstring)."""

    max_jump: int = DEFAULT_MAX_EPISODE_JUMP
    _candidate: tuple[int, int] | None = None
    """The far-ahead (episode, step) seen last, while it is being confirmed."""
    _seen: int = 0

    def implausible(self, current: int | None, episode: int, step: int) -> bool:
        """Whether an observation of ``(episode, step)`` during episode ``current`` must be dropped for now."""
        if current is None or episode <= current + self.max_jump:
            return False
        return not self.confirms(episode, step)

    def confirms(self, episode: int, step: int) -> bool:
        """Count an observation of a candidate episode; True (and the candidate forgotten) once ``CONFIRMING_STEPS``
        of them have arrived with consecutive steps."""
        if self._candidate is not None and self._candidate[0] == episode and step == self._candidate[1] + 1:
            self._seen += 1
        else:
            self._seen = 1
        self._candidate = (episode, step)
        if self._seen < CONFIRMING_STEPS:
            return False
        self.reset()
        return True

    def reset(self) -> None:
        """Forget a candidate (its episode was adopted, or tracking starts again)."""
        self._candidate, self._seen = None, 0
