"""The rules of the skirmish, compiled with numba: each kernel loops over worlds and units in machine code.

Every rule of the game lives here once; `SkirmishCore` only moves arrays in and out. Arrays are float32 / int64 /
bool with a leading world axis B; units are indexed allies first, then enemies; index U is "no unit".
"""

# Kernels take their arrays positionally: numba compiles plain positional signatures.
# ruff: noqa: PLR0917

from __future__ import annotations

import numpy as np
from numba import njit

from stsr_ros.contract import observation as rules
from stsr_ros.contract.observation import MOVE_X, MOVE_Y, N_BASE_ACTIONS

__all__ = [
    "APPROACH_MARGIN",
    "HEALER_FOLLOW_DISTANCE",
    "READY",
    "check_actions",
    "decode_actions",
    "fill_masks",
    "fill_observations",
    "fill_state",
    "refresh_views",
    "resolve_step",
    "scripted_commands",
]

# A unit that closes in stops this far inside its range, so float rounding cannot leave it just outside.
APPROACH_MARGIN = np.float32(0.05)
# A healer with nothing to heal follows its nearest fighter until it is this close (edge to edge).
HEALER_FOLLOW_DISTANCE = np.float32(1.0)
# A weapon is ready when its cooldown is at most this (float rounding).
READY = np.float32(1e-6)
_HURT = rules.HURT  # an ally missing more health than this can be healed
_INF = np.float32(np.inf)
_MOVE_X, _MOVE_Y = MOVE_X, MOVE_Y

# The observation rules of the shared contract (stsr_ros/contract/observation.py), compiled: the robots' observation
# providers run the same functions uncompiled, so neither side restates a feature.
_pair_distance = njit(cache=True, error_model="numpy")(rules.pair_distance)
_select_views = njit(cache=True, error_model="numpy")(rules.select_views)
_fill_observation = njit(cache=True, error_model="numpy")(rules.fill_observation)
_fill_mask = njit(cache=True, error_model="numpy")(rules.fill_mask)


@njit(cache=True, error_model="numpy")
def refresh_views(  # type: ignore[no-untyped-def]
    positions,
    alive,
    health,
    n_allies,
    radius,
    max_health,
    ally_sight,
    ally_is_healer,
    ally_reach,
    ally_n_targets,
    dx,
    dy,
    distance,
    edge,
    ally_unit,
    ally_dist,
    enemy_unit,
    enemy_dist,
    target_unit,
    targetable,
):
    """Pairwise geometry, then for every ally its nearest visible allies and enemies (sorted) and target slots."""
    B, U = alive.shape
    for b in range(B):
        for i in range(U):
            dx[b, i, i] = 0.0
            dy[b, i, i] = 0.0
            distance[b, i, i] = 0.0
            edge[b, i, i] = -2 * radius[i]
            for j in range(i + 1, U):  # symmetric: compute each pair once
                ddx = positions[b, j, 0] - positions[b, i, 0]
                ddy = positions[b, j, 1] - positions[b, i, 1]
                d = _pair_distance(ddx, ddy)
                gap = d - radius[i] - radius[j]
                dx[b, i, j] = ddx
                dx[b, j, i] = -ddx
                dy[b, i, j] = ddy
                dy[b, j, i] = -ddy
                distance[b, i, j] = d
                distance[b, j, i] = d
                edge[b, i, j] = gap
                edge[b, j, i] = gap
        for i in range(n_allies):
            _select_views(
                i,
                distance[b, i],
                alive[b],
                health[b],
                n_allies,
                radius,
                max_health,
                ally_sight[i],
                ally_is_healer[i],
                ally_reach[i],
                ally_n_targets[i],
                ally_unit[b, i],
                ally_dist[b, i],
                enemy_unit[b, i],
                enemy_dist[b, i],
                target_unit[b, i],
                targetable[b, i],
            )


@njit(cache=True, error_model="numpy")
def check_actions(chosen, n_actions, mask, active):  # type: ignore[no-untyped-def]
    """bad[b, i]: the action is out of range or masked (in worlds still running)."""
    B, A = chosen.shape
    bad = np.zeros((B, A), dtype=np.bool_)
    for b in range(B):
        if not active[b]:
            continue
        for i in range(A):
            a = chosen[b, i]
            bad[b, i] = a < 0 or a >= n_actions[i] or not mask[b, i, a]
    return bad


@njit(cache=True, error_model="numpy")
def decode_actions(chosen, active, target_unit, is_healer, move_per_step, attack_target, heal_target, move):  # type: ignore[no-untyped-def]
    """Agents' actions (already checked) -> per-unit commands: move vector, attack or heal target (-1 none)."""
    B, A = chosen.shape
    for b in range(B):
        if not active[b]:
            continue
        for i in range(A):
            a = chosen[b, i]
            attack_target[b, i] = -1
            heal_target[b, i] = -1
            move[b, i, 0] = 0.0
            move[b, i, 1] = 0.0
            if 2 <= a < N_BASE_ACTIONS:
                move[b, i, 0] = _MOVE_X[a - 2] * move_per_step[i]
                move[b, i, 1] = _MOVE_Y[a - 2] * move_per_step[i]
            elif a >= N_BASE_ACTIONS:
                target = target_unit[b, i, a - N_BASE_ACTIONS]
                if is_healer[i]:
                    heal_target[b, i] = target
                else:
                    attack_target[b, i] = target


@njit(cache=True, error_model="numpy")
def _step_toward(positions, b, unit, target, gap, gap_goal, step, move):  # type: ignore[no-untyped-def]
    ddx = positions[b, target, 0] - positions[b, unit, 0]
    ddy = positions[b, target, 1] - positions[b, unit, 1]
    length = np.sqrt(ddx * ddx + ddy * ddy)
    go = min(step, max(gap - gap_goal, np.float32(0.0)))
    if length > 1e-6:
        move[b, unit, 0] = ddx * go / length
        move[b, unit, 1] = ddy * go / length


@njit(cache=True, error_model="numpy")
def scripted_commands(  # type: ignore[no-untyped-def]
    positions,
    edge,
    alive,
    health,
    n_allies,
    is_healer,
    attack_range,
    heal_range,
    move_per_step,
    max_health,
    attack_target,
    heal_target,
    move,
):
    """The opponents: attack the nearest living ally in range, else walk toward it (they know where allies are,
    like SMAC's attack-move); healers heal the most hurt teammate in range, else follow the nearest fighter."""
    B, U = alive.shape
    for b in range(B):
        for e in range(n_allies, U):
            attack_target[b, e] = -1
            heal_target[b, e] = -1
            move[b, e, 0] = 0.0
            move[b, e, 1] = 0.0
            if not alive[b, e]:
                continue
            if not is_healer[e]:
                nearest, gap = -1, _INF
                for j in range(n_allies):
                    if alive[b, j] and edge[b, e, j] < gap:
                        nearest, gap = j, edge[b, e, j]
                if nearest < 0:
                    continue
                if gap <= attack_range[e]:
                    attack_target[b, e] = nearest
                else:
                    goal = attack_range[e] - APPROACH_MARGIN
                    _step_toward(positions, b, e, nearest, gap, goal, move_per_step[e], move)
                continue
            best, most = -1, _HURT
            follow, follow_gap = -1, _INF
            for j in range(n_allies, U):
                if j == e or not alive[b, j]:
                    continue
                missing = max_health[j] - health[b, j]
                if edge[b, e, j] <= heal_range[e] and missing > most:
                    best, most = j, missing
                if not is_healer[j] and edge[b, e, j] < follow_gap:
                    follow, follow_gap = j, edge[b, e, j]
            if best >= 0:
                heal_target[b, e] = best
            elif follow >= 0:
                _step_toward(positions, b, e, follow, follow_gap, HEALER_FOLLOW_DISTANCE, move_per_step[e], move)


@njit(cache=True, error_model="numpy")
def resolve_step(  # type: ignore[no-untyped-def]
    active,
    attack_target,
    heal_target,
    move,
    positions,
    health,
    shield,
    cooldown,
    since_damage,
    alive,
    t,
    terminated,
    truncated,
    won,
    last_attack,
    last_heal,
    distance,
    edge,
    dx,
    dy,
    n_allies,
    team,
    damage_table,
    weapon_cooldown,
    splash_radius,
    suicide,
    heal_per_step,
    max_health,
    max_shield,
    shield_regen_per_step,
    radius,
    movable,
    width,
    height,
    dt,
    regen_delay,
    episode_limit,
    kill_bonus,
    win_bonus,
    reward_norm,
    reward,
):
    """One step of every running world: attacks (all simultaneous, from the state at the start of the step), deaths,
    heals, moves with soft collision, shield regeneration, cooldowns, then the episode's end and the shaped reward."""
    B, U = alive.shape
    damage = np.zeros(U, dtype=np.float32)
    fires = np.zeros(U, dtype=np.bool_)
    alive_before = np.zeros(U, dtype=np.bool_)
    died = np.zeros(U, dtype=np.bool_)
    healed = np.zeros(U, dtype=np.float32)
    heals = np.zeros(U, dtype=np.bool_)
    for b in range(B):
        reward[b] = 0.0
        if not active[b]:
            continue
        damage[:] = 0.0
        healed[:] = 0.0
        for u in range(U):
            alive_before[u] = alive[b, u]
            cooldown[b, u] -= dt
            target = attack_target[b, u]
            fires[u] = target >= 0 and cooldown[b, u] <= READY and alive[b, u]
            if not fires[u]:
                continue
            if splash_radius[u] > 0:
                cx = positions[b, u, 0] if suicide[u] else positions[b, target, 0]
                cy = positions[b, u, 1] if suicide[u] else positions[b, target, 1]
                for j in range(U):
                    if alive[b, j] and team[j] != team[u]:
                        ddx = positions[b, j, 0] - cx
                        ddy = positions[b, j, 1] - cy
                        if np.sqrt(ddx * ddx + ddy * ddy) - radius[j] <= splash_radius[u]:
                            damage[j] += damage_table[u, j]
            else:
                damage[target] += damage_table[u, target]
        dealt = np.float32(0.0)
        for j in range(n_allies, U):
            dealt += min(damage[j], health[b, j] + shield[b, j])
        kills = 0
        for u in range(U):
            absorbed = min(shield[b, u], damage[u])
            shield[b, u] -= absorbed
            health[b, u] -= damage[u] - absorbed
            died[u] = alive_before[u] and (health[b, u] <= 0 or (fires[u] and suicide[u]))
            if died[u]:
                alive[b, u] = False
                if u >= n_allies:
                    kills += 1
            if not alive[b, u]:
                health[b, u] = 0.0
                shield[b, u] = 0.0
            since_damage[b, u] = 0.0 if damage[u] > 0 else since_damage[b, u] + dt
        # heals land after damage, on units that survived it
        for u in range(U):
            heals[u] = heal_target[b, u] >= 0 and alive_before[u] and alive[b, u]
            if heals[u]:
                healed[heal_target[b, u]] += heal_per_step[u]
        for u in range(U):
            if healed[u] > 0 and alive[b, u]:
                health[b, u] = min(health[b, u] + healed[u], max_health[u])
        # moves, plus soft collision: units that overlapped at the start of the step move apart by half the overlap
        for u in range(U):
            if not alive[b, u]:
                continue
            mx, my = move[b, u, 0], move[b, u, 1]
            if movable[u]:
                for j in range(U):
                    if j == u or not alive[b, j] or edge[b, u, j] >= 0:
                        continue
                    weight = np.float32(0.5) * -edge[b, u, j]
                    if distance[b, u, j] < 1e-6:  # coincident: the lower index goes west
                        mx += weight * (np.float32(1.0) if u > j else np.float32(-1.0))
                    else:
                        mx -= weight * dx[b, u, j] / distance[b, u, j]
                        my -= weight * dy[b, u, j] / distance[b, u, j]
            positions[b, u, 0] = min(max(positions[b, u, 0] + mx, radius[u]), width - radius[u])
            positions[b, u, 1] = min(max(positions[b, u, 1] + my, radius[u]), height - radius[u])
        for u in range(U):
            if alive[b, u] and since_damage[b, u] >= regen_delay:
                shield[b, u] = min(shield[b, u] + shield_regen_per_step[u], max_shield[u])
            if fires[u]:
                cooldown[b, u] += weapon_cooldown[u]
            elif cooldown[b, u] < 0:
                cooldown[b, u] = 0.0
            last_attack[b, u] = attack_target[b, u] if fires[u] else -1
            last_heal[b, u] = heal_target[b, u] if heals[u] else -1
        t[b] += 1
        allies_left = False
        enemies_left = False
        for u in range(U):
            if alive[b, u]:
                if u < n_allies:
                    allies_left = True
                else:
                    enemies_left = True
        won_now = allies_left and not enemies_left
        if not (allies_left and enemies_left):
            terminated[b] = True
        elif t[b] >= episode_limit:
            truncated[b] = True
        won[b] = won[b] or won_now
        reward[b] = (dealt + kill_bonus * kills + (win_bonus if won_now else np.float32(0.0))) * reward_norm


@njit(cache=True, error_model="numpy")
def _unit_features(  # type: ignore[no-untyped-def]
    out, o, b, j, health, shield, cooldown, max_health, inverse_max_shield, weapon_cooldown, kind, n_kinds
):
    out[o] = health[b, j] / max_health[j]
    out[o + 1] = shield[b, j] * inverse_max_shield[j]
    out[o + 2] = max(cooldown[b, j], np.float32(0.0)) / weapon_cooldown[j]
    for c in range(n_kinds):
        out[o + 3 + c] = 0.0
    out[o + 3 + kind[j]] = 1.0


@njit(cache=True, error_model="numpy")
def fill_observations(  # type: ignore[no-untyped-def]
    out,
    start,
    k_allies,
    k_enemies,
    ally_slot_size,
    enemy_slot_size,
    has_shield,
    is_healer,
    n_targets,
    positions,
    health,
    shield,
    cooldown,
    alive,
    ally_unit,
    ally_dist,
    enemy_unit,
    enemy_dist,
    targetable,
    max_health,
    inverse_max_shield,
    weapon_cooldown,
    kind,
    n_kinds,
    inverse_ally_sight,
    centre_x,
    centre_y,
):
    """Observations of one type (B, n, obs): own state, then ally slots, then enemy slots; zeros if dead.

    Own: health, shield (types with shields), cooldown (fighters), x, y relative to the map centre.
    Slot: visible, distance, dx, dy (over own sight), health, shield, cooldown fractions, kind one-hot;
    healer ally slots add healable and missing health (/100); fighter enemy slots add attackable.
    """
    B, n, _ = out.shape
    for b in range(B):
        for a in range(n):
            i = start + a
            _fill_observation(
                out[b, a],
                i,
                ally_slot_size,
                enemy_slot_size,
                has_shield,
                is_healer,
                n_targets,
                positions[b],
                health[b],
                shield[b],
                cooldown[b],
                alive[b],
                ally_unit[b, i, :k_allies],
                ally_dist[b, i, :k_allies],
                enemy_unit[b, i, :k_enemies],
                enemy_dist[b, i, :k_enemies],
                targetable[b, i],
                max_health,
                inverse_max_shield,
                weapon_cooldown,
                kind,
                n_kinds,
                inverse_ally_sight[i],
                centre_x,
                centre_y,
            )


@njit(cache=True, error_model="numpy")
def fill_masks(mask, alive, done, positions, move_per_step, targetable, width, height):  # type: ignore[no-untyped-def]
    """(B, A, max_actions): no-op only when dead or the world is done; moves that stay on the map; targets."""
    B, A, _ = mask.shape
    for b in range(B):
        for i in range(A):
            _fill_mask(
                mask[b, i],
                alive[b, i],
                done[b],
                positions[b, i, 0],
                positions[b, i, 1],
                move_per_step[i],
                targetable[b, i],
                width,
                height,
            )


@njit(cache=True, error_model="numpy")
def fill_state(  # type: ignore[no-untyped-def]
    out,
    positions,
    health,
    shield,
    cooldown,
    alive,
    max_health,
    inverse_max_shield,
    weapon_cooldown,
    kind,
    n_kinds,
    centre_x,
    centre_y,
):
    """(B, U * (5 + n_kinds)): per unit, allies then enemies: health, shield, cooldown, x, y, kind; dead = 0."""
    B, U = alive.shape
    size = 5 + n_kinds
    out[:] = 0.0
    for b in range(B):
        for j in range(U):
            if not alive[b, j]:
                continue
            o = j * size
            _unit_features(
                out[b],
                o,
                b,
                j,
                health,
                shield,
                cooldown,
                max_health,
                inverse_max_shield,
                weapon_cooldown,
                kind,
                n_kinds,
            )
            # the three fractions stay first; x, y go after them and the kind one-hot moves behind
            for c in range(n_kinds - 1, -1, -1):
                out[b, o + 5 + c] = out[b, o + 3 + c]
            out[b, o + 3] = (positions[b, j, 0] - centre_x) / centre_x
            out[b, o + 4] = (positions[b, j, 1] - centre_y) / centre_y
