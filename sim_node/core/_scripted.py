"""The scripted opponent: attack the nearest unit in range, otherwise move toward the nearest; healers heal.

Works on all worlds and all enemy units at once; it writes into the same per-unit command arrays that the
agents' decoded actions fill, so the combat rules in `SkirmishCore._resolve` apply to both teams alike.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from sim_node.core._tables import UnitTable

__all__ = ["APPROACH_MARGIN", "scripted_commands"]

F32 = npt.NDArray[np.float32]
I64 = npt.NDArray[np.int64]
B8 = npt.NDArray[np.bool_]

# A unit that closes in stops this far inside its range, so float rounding cannot leave it just outside.
APPROACH_MARGIN = 0.05
# A healer with nothing to heal follows its nearest fighter until it is this close (edge to edge).
HEALER_FOLLOW_DISTANCE = 1.0


def _step_toward(positions: F32, own: slice, target: I64, *, edge_gap: F32, step: F32, gap_goal: F32 | float) -> F32:
    """Displacement (B, n, 2) moving units `own` toward unit indices `target` until the edge gap is `gap_goal`."""
    here = positions[:, own]
    there = np.take_along_axis(positions, target[..., None], axis=1)
    delta = there - here
    length = np.sqrt((delta * delta).sum(-1))
    go = np.minimum(step, np.clip(edge_gap - gap_goal, 0.0, None))
    scale = np.where(length > 1e-6, go / np.maximum(length, 1e-6), 0.0).astype(np.float32)
    return (delta * scale[..., None]).astype(np.float32)


def scripted_commands(  # noqa: PLR0917 - the per-unit command arrays are filled in place
    units: UnitTable,
    positions: F32,
    edge: F32,
    alive: B8,
    health: F32,
    attack_target: I64,
    heal_target: I64,
    move: F32,
) -> None:
    """Fill the enemy rows of `attack_target`, `heal_target` and `move` (in place) from the scripted rules."""
    n_allies = units.n_allies
    enemies = slice(n_allies, units.n_units)
    fighters = ~units.is_healer[enemies]
    # nearest living ally by edge distance; opponents know where allies are (SMAC's attack-move toward them)
    key = np.where(alive[:, None, :n_allies], edge[:, enemies, :n_allies], np.inf)
    nearest = np.argmin(key, axis=-1)
    gap = np.take_along_axis(key, nearest[..., None], axis=-1)[..., 0]
    has_target = np.isfinite(gap) & alive[:, enemies]
    in_range = has_target & (gap <= units.attack_range[enemies])
    attack_target[:, enemies] = np.where(in_range & fighters, nearest, -1)
    chase = has_target & ~in_range & fighters
    safe_gap = np.where(chase, gap, 0.0).astype(np.float32)
    step = units.move_per_step[enemies] * chase
    move[:, enemies] = _step_toward(
        positions,
        enemies,
        nearest,
        edge_gap=safe_gap,
        step=step,
        gap_goal=units.attack_range[enemies] - APPROACH_MARGIN,
    )
    if fighters.all():
        return
    healers = np.flatnonzero(units.is_healer)
    healers = healers[healers >= n_allies]
    own = slice(n_allies, units.n_units)
    friend_alive = alive[:, own]
    missing = (units.max_health[own] - health[:, own]) * friend_alive
    for h in healers:  # loop over the few healer units of the scenario, not over worlds
        gaps = edge[:, h, own]
        can_heal = (gaps <= units.heal_range[h]) & (missing > 1e-3)
        can_heal[:, h - n_allies] = False
        best = np.argmax(np.where(can_heal, missing, -1.0), axis=-1)
        heals = can_heal.any(-1) & alive[:, h]
        heal_target[:, h] = np.where(heals, best + n_allies, -1)
        follow_key = np.where(friend_alive & ~units.is_healer[own], gaps, np.inf)
        follow = np.argmin(follow_key, axis=-1)
        follow_gap = np.take_along_axis(follow_key, follow[:, None], axis=-1)[:, 0]
        walks = ~heals & np.isfinite(follow_gap) & alive[:, h]
        one = slice(h, h + 1)
        move[:, h] = _step_toward(
            positions,
            one,
            (follow + n_allies)[:, None],
            edge_gap=np.where(walks, follow_gap, 0.0).astype(np.float32)[:, None],
            step=(units.move_per_step[h] * walks)[:, None].astype(np.float32),
            gap_goal=HEALER_FOLLOW_DISTANCE,
        )[:, 0]
