"""Hand-written policies over observations and masks: the calibration baselines and the hook for trained ones.

A policy is a callable `(observations, masks) -> actions` over the dicts of the TeamEnv contract, so the renderer
and the calibration run a random, a heuristic or (later) a trained policy the same way.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import numpy as np
import numpy.typing as npt

from sim_node.core import N_BASE_ACTIONS, TypeLayout

__all__ = ["HeuristicPolicy", "Policy", "RandomPolicy"]

F32 = npt.NDArray[np.float32]
B8 = npt.NDArray[np.bool_]
I64 = npt.NDArray[np.int64]
Policy = Callable[[Mapping[str, F32], Mapping[str, B8]], dict[str, I64]]

_STOP = 1
_NORTH, _SOUTH, _EAST, _WEST = 2, 3, 4, 5
# a healer with nothing to heal stays within this fraction of its sight range of its nearest ally
_HEALER_FOLLOW = 0.3


class RandomPolicy:
    """Uniformly random valid actions (SMAC's random baseline)."""

    def __init__(self, seed: int = 0) -> None:
        self._rng = np.random.default_rng(seed)

    def __call__(self, observations: Mapping[str, F32], masks: Mapping[str, B8]) -> dict[str, I64]:
        return {name: _uniform_valid(mask, self._rng) for name, mask in masks.items()}


def _uniform_valid(mask: B8, rng: np.random.Generator) -> I64:
    scores = np.where(mask, rng.random(mask.shape), -1.0)
    chosen: I64 = np.argmax(scores, axis=-1).astype(np.int64)
    return chosen


def _move_toward(dx: F32, dy: F32, mask: B8) -> I64:
    """The allowed move along the larger component of (dx, dy); stop where that move is masked or (dx, dy) = 0."""
    horizontal = np.abs(dx) >= np.abs(dy)
    move = np.where(horizontal, np.where(dx >= 0, _EAST, _WEST), np.where(dy >= 0, _NORTH, _SOUTH))
    allowed = np.take_along_axis(mask, move[..., None], axis=-1)[..., 0]
    still = (np.abs(dx) + np.abs(dy)) < 1e-6
    return np.where(allowed & ~still, move, _STOP).astype(np.int64)


class HeuristicPolicy:
    """Fighters focus fire on the weakest attackable enemy (least health + shield fraction), else walk toward the
    nearest seen enemy (else the map centre); healers heal the most hurt ally in range, else keep close to the
    nearest ally. Dead agents no-op.
    """

    def __init__(self, layouts: tuple[TypeLayout, ...]) -> None:
        self._layouts = {t.name: t for t in layouts}

    def __call__(self, observations: Mapping[str, F32], masks: Mapping[str, B8]) -> dict[str, I64]:
        return {name: self._act(self._layouts[name], observations[name], masks[name]) for name in masks}

    def _act(self, layout: TypeLayout, obs: F32, mask: B8) -> I64:
        targets = mask[..., N_BASE_ACTIONS:]
        own_xy = obs[..., layout.own_size - 2 : layout.own_size]
        to_centre_x, to_centre_y = -own_xy[..., 0], -own_xy[..., 1]
        if layout.archetype.is_healer:
            ally = obs[..., layout.own_size : layout.own_size + layout.k_allies * layout.ally_slot_size]
            ally = ally.reshape(*obs.shape[:-1], layout.k_allies, layout.ally_slot_size)
            missing = ally[..., : layout.n_targets, -1]
            best = np.argmax(np.where(targets, missing, -1.0), axis=-1)
            near = ally[..., 0, :]
            far = near[..., 1] > _HEALER_FOLLOW
            dx = np.where(near[..., 0] > 0, near[..., 2] * far, to_centre_x)
            dy = np.where(near[..., 0] > 0, near[..., 3] * far, to_centre_y)
        else:
            start = layout.own_size + layout.k_allies * layout.ally_slot_size
            nearest = obs[..., start : start + layout.enemy_slot_size]
            enemies = obs[..., start : start + layout.k_enemies * layout.enemy_slot_size]
            enemies = enemies.reshape(*obs.shape[:-1], layout.k_enemies, layout.enemy_slot_size)
            # focus fire: the attackable enemy with the least health + shield; ties go to the nearest slot
            remaining = enemies[..., : layout.n_targets, 4] + enemies[..., : layout.n_targets, 5]
            best = np.argmin(np.where(targets, remaining, np.inf), axis=-1)
            seen = nearest[..., 0] > 0
            dx = np.where(seen, nearest[..., 2], to_centre_x)
            dy = np.where(seen, nearest[..., 3], to_centre_y)
        actions = np.where(targets.any(-1), best + N_BASE_ACTIONS, _move_toward(dx, dy, mask))
        return np.where(mask[..., 0], 0, actions).astype(np.int64)
