"""The batched skirmish core: B independent worlds stepped together with array operations.

One step: decode the agents' actions and the scripted opponents' commands into per-unit commands, resolve all
attacks simultaneously from the state at the start of the step, then heals, moves, shields and cooldowns; then
compute the egocentric views (nearest allies / enemies per agent inside its sight) that the next observations,
action masks and target slots all read.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt

from sim_node.core._scripted import scripted_commands
from sim_node.core._tables import (
    MISSING_HEALTH_SCALE,
    MOVE_DIRECTIONS,
    N_BASE_ACTIONS,
    UNIT_FEATURES_BASE,
    TypeLayout,
    compile_scenario,
)
from sim_node.errors import InvalidActionError, SimError
from sim_node.scenarios import Scenario, load_scenario
from sim_node.spec import StepOutput

__all__ = ["SkirmishCore"]

F32 = npt.NDArray[np.float32]
I64 = npt.NDArray[np.int64]
B8 = npt.NDArray[np.bool_]

_CHOOSE = "choose an action whose mask is True"
_READY = 1e-6  # a weapon is ready when its cooldown is at most this (float rounding)


def _nearest(key: F32, k: int, offset: int, empty: int) -> tuple[I64, F32]:
    """The k smallest keys along the last axis, sorted: (unit indices (+offset, `empty` where inf), keys)."""
    n = key.shape[-1]
    order = np.argsort(key, axis=-1, kind="stable")[..., : min(k, n)]
    dist = np.take_along_axis(key, order, axis=-1)
    unit = np.where(np.isfinite(dist), order + offset, empty)
    if k > n:
        pad = [(0, 0)] * (key.ndim - 1) + [(0, k - n)]
        unit = np.pad(unit, pad, constant_values=empty)
        dist = np.pad(dist, pad, constant_values=np.inf)
    return unit.astype(np.int64), dist.astype(np.float32)


def _fit(values: npt.NDArray[np.generic], k: int, fill: float) -> npt.NDArray[np.generic]:
    """The first k columns of the last axis, padded with `fill` where there are fewer."""
    n = values.shape[-1]
    if n >= k:
        return values[..., :k]
    return np.pad(values, [(0, 0)] * (values.ndim - 1) + [(0, k - n)], constant_values=fill)


class SkirmishCore:
    """B skirmish worlds of one scenario. Implements the TeamEnv contract of docs/ARCHITECTURE.md.

    `strict=True` raises InvalidActionError on a masked or out-of-range action; otherwise such an action is replaced
    by stop (no-op for a dead agent) and counted in `StepOutput.invalid_actions`.
    """

    def __init__(self, scenario: Scenario | str | Path, num_worlds: int, strict: bool = False) -> None:
        if isinstance(scenario, str | Path):
            scenario = load_scenario(scenario)
        if isinstance(num_worlds, bool) or not isinstance(num_worlds, int | np.integer) or num_worlds < 1:
            raise SimError(f"num_worlds={num_worlds!r} must be a positive integer; give the number of worlds to batch")
        self.scenario = scenario
        self.num_worlds = int(num_worlds)
        self.strict = strict
        self.units, self.layouts, self.spec = compile_scenario(scenario)
        u = self.units
        B, U, A = self.num_worlds, u.n_units, u.n_allies
        self._dt = np.float32(scenario.step_seconds)
        self._bounds = np.array([scenario.width, scenario.height], dtype=np.float32)
        self._centre = self._bounds / 2
        max_return = float(u.max_health[A:].sum() + u.max_shield[A:].sum())
        max_return += scenario.kill_bonus * u.n_enemies + scenario.win_bonus
        self._reward_norm = np.float32(scenario.reward_scale / max_return)
        # per-ally constants laid out in team order
        self._n_actions = np.concatenate([np.full(t.n_agents, t.n_actions) for t in self.layouts]).astype(np.int64)
        self._max_actions = int(self._n_actions.max())
        self._max_targets = max(t.n_targets for t in self.layouts)
        self._damage_padded = np.zeros((U, U + 1), dtype=np.float32)
        self._damage_padded[:, :U] = u.damage
        self._splash_units = np.flatnonzero(u.splash_radius > 0)
        self._opposed = u.team[:, None] != u.team[None, :]
        self._row_offset = (np.arange(B, dtype=np.int64) * (U + 1))[:, None]
        self._ally_names = self.spec.agent_names
        self._radius_padded = np.append(u.radius, np.float32(0.0)).astype(np.float32)
        self._radius_sum = u.radius[:, None] + u.radius[None, :]
        self._inverse_max_shield = np.divide(1.0, u.max_shield, out=np.zeros_like(u.max_shield), where=u.max_shield > 0)
        self._ally_sight = u.sight_range[:A]
        self._inverse_ally_sight = (1.0 / u.sight_range[:A]).astype(np.float32)
        self._ally_radius = u.radius[:A]
        self._ally_is_healer = u.is_healer[:A]
        self._has_healer = bool(self._ally_is_healer.any())
        self._ally_reach = np.where(u.is_healer[:A], u.heal_range[:A], u.attack_range[:A]).astype(np.float32)
        self._not_self = ~np.eye(A, dtype=np.bool_)
        self._diagonal = np.arange(U)
        self._tie_sign = np.sign(np.arange(U)[:, None] - np.arange(U)[None, :]).astype(np.float32)
        self._movable = u.move_per_step > 0
        self._k_allies = max(t.k_allies for t in self.layouts)
        self._k_enemies = max(t.k_enemies for t in self.layouts)
        n_targets = np.concatenate([np.full(t.n_agents, t.n_targets) for t in self.layouts])
        self._slot_exists = np.arange(self._max_targets)[None, :] < n_targets[:, None]
        # world state
        self.positions = np.zeros((B, U, 2), dtype=np.float32)
        self.health = np.zeros((B, U), dtype=np.float32)
        self.shield = np.zeros((B, U), dtype=np.float32)
        self.cooldown = np.zeros((B, U), dtype=np.float32)
        self.since_damage = np.zeros((B, U), dtype=np.float32)
        self.alive = np.zeros((B, U), dtype=np.bool_)
        self.t = np.zeros(B, dtype=np.int64)
        self.terminated = np.zeros(B, dtype=np.bool_)
        self.truncated = np.zeros(B, dtype=np.bool_)
        self.won = np.zeros(B, dtype=np.bool_)
        # what happened in the last step, for rendering: per-unit attack / heal target (-1 none)
        self.last_attack = np.full((B, U), -1, dtype=np.int64)
        self.last_heal = np.full((B, U), -1, dtype=np.int64)
        self._has_reset = False
        self._obs_cache: dict[str, F32] = {}
        self._mask_cache: B8 | None = None
        self._distance = np.zeros((B, U, U), dtype=np.float32)
        self._edge = np.zeros((B, U, U), dtype=np.float32)
        self._unit_features: F32 | None = None

    # ----------------------------------------------------------------------------------------------- contract
    @property
    def done(self) -> B8:
        """Worlds whose episode has ended (they stay frozen until reset)."""
        return self.terminated | self.truncated

    def reset(self, seeds: Sequence[int], worlds: Sequence[int] | None = None) -> None:
        """Start new episodes: world b seeded seeds[b] (or only `worlds`, seeded by `seeds` in the same order)."""
        indices = list(range(self.num_worlds)) if worlds is None else [int(w) for w in worlds]
        if len(seeds) != len(indices):
            raise SimError(f"reset got {len(seeds)} seeds for {len(indices)} worlds; give one seed per world")
        if any(not 0 <= w < self.num_worlds for w in indices):
            raise SimError(f"reset worlds={indices!r} must lie in [0, {self.num_worlds}); give valid world indices")
        if worlds is not None and not self._has_reset:
            raise SimError("reset(seeds, worlds=...) before a full reset(seeds); reset all worlds first")
        u, s = self.units, self.scenario
        A = u.n_allies
        low = u.radius[:, None] * np.ones(2, dtype=np.float32)
        high = self._bounds[None, :] - low
        for w, seed in zip(indices, seeds, strict=True):
            rng = np.random.default_rng(int(seed))
            ally = np.asarray(s.ally_spawn.centre) + rng.uniform(-1, 1, (A, 2)) * np.asarray(s.ally_spawn.spread)
            enemy = np.asarray(s.enemy_spawn.centre) + rng.uniform(-1, 1, (u.n_enemies, 2)) * np.asarray(
                s.enemy_spawn.spread
            )
            self.positions[w] = np.clip(np.concatenate([ally, enemy]).astype(np.float32), low, high)
        rows = np.asarray(indices, dtype=np.int64)
        self.health[rows] = u.max_health
        self.shield[rows] = u.max_shield
        self.cooldown[rows] = 0.0
        self.since_damage[rows] = s.shield_regen_delay
        self.alive[rows] = True
        self.t[rows] = 0
        self.terminated[rows] = False
        self.truncated[rows] = False
        self.won[rows] = False
        self.last_attack[rows] = -1
        self.last_heal[rows] = -1
        self._has_reset = True
        self._refresh()

    def observations(self) -> dict[str, F32]:
        """type -> float32 (B, n_agents_of_type, obs_size); dead agents see zeros."""
        self._require_reset()
        return {layout.name: self._observe(layout).copy() for layout in self.layouts}

    def action_masks(self) -> dict[str, B8]:
        """type -> bool (B, n_agents_of_type, n_actions); dead agents and done worlds allow only no-op."""
        self._require_reset()
        mask = self._team_mask()
        return {t.name: mask[:, t.start : t.stop, : t.n_actions].copy() for t in self.layouts}

    def state(self) -> F32:
        """float32 (B, state_size): every unit (allies then enemies): health, shield, cooldown, x, y, kind one-hot."""
        self._require_reset()
        u = self.units
        features = self._features()[:, : u.n_units]
        per_unit = np.empty((self.num_worlds, u.n_units, features.shape[-1]), dtype=np.float32)
        per_unit[..., :UNIT_FEATURES_BASE] = features[..., 2 : 2 + UNIT_FEATURES_BASE]
        per_unit[..., UNIT_FEATURES_BASE : UNIT_FEATURES_BASE + 2] = (
            (self.positions - self._centre) / self._centre * self.alive[..., None]
        )
        per_unit[..., UNIT_FEATURES_BASE + 2 :] = features[..., 2 + UNIT_FEATURES_BASE :]
        return per_unit.reshape(self.num_worlds, -1).astype(np.float32)

    def step(self, actions: Mapping[str, npt.ArrayLike]) -> StepOutput:
        """Advance every world that is not done by one step; done worlds stay frozen and return zero reward."""
        self._require_reset()
        u = self.units
        B, U, A = self.num_worlds, u.n_units, u.n_allies
        active = ~self.done
        chosen, invalid = self._checked_actions(actions, active)

        attack_target = np.full((B, U), -1, dtype=np.int64)
        heal_target = np.full((B, U), -1, dtype=np.int64)
        move = np.zeros((B, U, 2), dtype=np.float32)
        is_move = (chosen >= 2) & (chosen < N_BASE_ACTIONS)
        move[:, :A] = MOVE_DIRECTIONS[np.clip(chosen - 2, 0, 3)] * (is_move * u.move_per_step[:A])[..., None]
        slot = np.clip(chosen - N_BASE_ACTIONS, 0, self._max_targets - 1)
        target = np.take_along_axis(self._target_unit, slot[..., None], axis=-1)[..., 0]
        target = np.where(chosen >= N_BASE_ACTIONS, target, -1)
        healer = u.is_healer[:A]
        attack_target[:, :A] = np.where(healer, -1, target)
        heal_target[:, :A] = np.where(healer, target, -1)
        scripted_commands(u, self.positions, self._edge, self.alive, self.health, attack_target, heal_target, move)
        reward = self._resolve(attack_target, heal_target, move, active)
        self._refresh()
        return StepOutput(
            reward=reward,
            terminated=self.terminated.copy(),
            truncated=self.truncated.copy(),
            won=self.won.copy(),
            invalid_actions=invalid,
            extras={"stepped": active, "t": self.t.copy()},
        )

    # -------------------------------------------------------------------------------------------- the rules
    def _resolve(self, attack_target: I64, heal_target: I64, move: F32, active: B8) -> npt.NDArray[np.float32]:
        """Apply per-unit commands of both teams simultaneously; returns the shaped team reward (B,)."""
        u, s = self.units, self.scenario
        B, U, A = self.num_worlds, u.n_units, u.n_allies
        dt = self._dt
        live = active[:, None]
        alive_before = self.alive & live
        cooldown = np.where(live, self.cooldown - dt, self.cooldown)
        fires = (attack_target >= 0) & (cooldown <= _READY) & alive_before
        aim = np.where(fires, attack_target, U)
        # single-target hits: every firing non-splash unit adds its damage to its target's row
        unit_index = np.arange(U)
        hit = self._damage_padded[unit_index, aim] * fires
        if self._splash_units.size:
            hit[:, self._splash_units] = 0.0
        damage = np.bincount((self._row_offset + aim).ravel(), weights=hit.ravel(), minlength=B * (U + 1))
        damage = damage.reshape(B, U + 1)[:, :U].astype(np.float32)
        for k in self._splash_units:  # loop over the scenario's few splash units, not over worlds
            fired = fires[:, k]
            if u.suicide[k]:
                centre = self.positions[:, k]
            else:
                centre = np.take_along_axis(self.positions, aim[:, k, None, None].clip(0, U - 1), axis=1)[:, 0]
            gap = np.sqrt(((self.positions - centre[:, None, :]) ** 2).sum(-1)) - u.radius
            caught = (gap <= u.splash_radius[k]) & self.alive & self._opposed[k] & fired[:, None]
            damage += caught * u.damage[k]
        pool = self.health + self.shield
        dealt = np.minimum(damage[:, A:], pool[:, A:]).sum(-1)
        absorbed = np.minimum(self.shield, damage)
        self.shield -= absorbed
        self.health -= damage - absorbed
        died = alive_before & ((self.health <= 0) | (fires & u.suicide))
        self.alive &= ~died
        self.health = np.where(self.alive, self.health, 0.0).astype(np.float32)
        self.shield = np.where(self.alive, self.shield, 0.0).astype(np.float32)
        self.since_damage = np.where(damage > 0, 0.0, self.since_damage + dt * live).astype(np.float32)
        # heals land after damage, on units that survived it
        heals = (heal_target >= 0) & alive_before & self.alive
        if heals.any():
            patient = np.where(heals, heal_target, U)
            amount = np.bincount(
                (self._row_offset + patient).ravel(), weights=(heals * u.heal_per_step).ravel(), minlength=B * (U + 1)
            ).reshape(B, U + 1)[:, :U]
            self.health = np.minimum(self.health + amount * self.alive, u.max_health).astype(np.float32)
        low = u.radius[:, None]
        move = move + self._separation(live)
        self.positions = np.clip(self.positions + move * self.alive[..., None], low, self._bounds - low).astype(
            np.float32
        )
        regen = self.alive & (self.since_damage >= s.shield_regen_delay) & live
        self.shield = np.minimum(self.shield + regen * u.shield_regen_per_step, u.max_shield).astype(np.float32)
        self.cooldown = np.where(fires, cooldown + u.weapon_cooldown, np.maximum(cooldown, 0.0)).astype(np.float32)
        self.last_attack = np.where(fires, attack_target, -1)
        self.last_heal = np.where(heals, heal_target, -1)
        self.t += active
        kills = died[:, A:].sum(-1)
        allies_left = self.alive[:, :A].any(-1)
        enemies_left = self.alive[:, A:].any(-1)
        won_now = active & allies_left & ~enemies_left
        ended = active & ~(allies_left & enemies_left)
        self.terminated |= ended
        self.truncated |= active & ~ended & (self.t >= s.episode_limit)
        self.won |= won_now
        reward: F32 = ((dealt + s.kill_bonus * kills + s.win_bonus * won_now) * self._reward_norm * active).astype(
            np.float32
        )
        return reward

    def _separation(self, live: B8) -> F32:
        """Soft unit collision: living units that overlapped at the start of the step move apart by half the overlap
        each (stationary units do not move). Without it units stack on one point and splash hits whole armies."""
        both = self.alive[:, :, None] & self.alive[:, None, :] & live[..., None]
        overlap = np.maximum(-self._edge, 0.0) * both
        overlap[:, self._diagonal, self._diagonal] = 0.0
        if not overlap.any():
            return np.zeros_like(self.positions)
        distance = np.maximum(self._distance, 1e-6)
        # coincident units separate along x, the lower index to the west (deterministic, no randomness)
        coincident = self._distance < 1e-6
        away_x = np.where(coincident, self._tie_sign, -self._dx / distance)
        away_y = np.where(coincident, 0.0, -self._dy / distance)
        weight = 0.5 * overlap
        push = np.stack([(weight * away_x).sum(-1), (weight * away_y).sum(-1)], axis=-1)
        return (push * self._movable[:, None]).astype(np.float32)

    # ------------------------------------------------------------------------------------------------ views
    def _refresh(self) -> None:
        """Distances and the egocentric views of all agents; observations and masks are built from them lazily.

        The views of every ally are computed together at the largest slot counts of the team; a type reads the
        first K of its own (sorting then truncating equals taking its own K nearest).
        """
        u = self.units
        A, U = u.n_allies, u.n_units
        x, y = self.positions[..., 0], self.positions[..., 1]
        dx = x[:, None, :] - x[:, :, None]  # dx[b, i, j] = x_j - x_i
        dy = y[:, None, :] - y[:, :, None]
        self._dx, self._dy = dx, dy
        self._distance = np.sqrt(dx * dx + dy * dy)
        self._edge = self._distance - self._radius_sum
        self._unit_features = None
        self._obs_cache = {}
        self._mask_cache = None
        sight = self._ally_sight[None, :, None]
        to_allies = self._distance[:, :A, :A]
        seen = self.alive[:, None, :A] & (to_allies <= sight) & self._not_self
        self._ally_unit, self._ally_dist = _nearest(np.where(seen, to_allies, np.inf), self._k_allies, 0, U)
        to_enemies = self._distance[:, :A, A:]
        seen = self.alive[:, None, A:] & (to_enemies <= sight)
        self._enemy_unit, self._enemy_dist = _nearest(np.where(seen, to_enemies, np.inf), self._k_enemies, A, U)
        # target slots: ally slots for healers, enemy slots for fighters, the first n_targets of each
        T = self._max_targets
        healer = self._ally_is_healer[None, :, None]
        target = np.where(healer, _fit(self._ally_unit, T, U), _fit(self._enemy_unit, T, U))
        target_dist = np.where(healer, _fit(self._ally_dist, T, np.inf), _fit(self._enemy_dist, T, np.inf))
        target = np.where(self._slot_exists, target, U)
        gap = target_dist - self._ally_radius[None, :, None] - self._radius_padded[target]
        targetable = (gap <= self._ally_reach[None, :, None]) & self._slot_exists & self.alive[:, :A, None]
        if self._has_healer:
            hurt = np.take_along_axis(self._missing_health_padded(), target.reshape(self.num_worlds, -1), axis=1)
            targetable &= ~healer | (hurt.reshape(target.shape) > 1e-3)
        self._target_unit = target
        self._targetable = targetable

    def _missing_health_padded(self) -> F32:
        missing = (self.units.max_health - self.health) * self.alive
        return np.concatenate([missing, np.zeros((self.num_worlds, 1), dtype=np.float32)], axis=1)

    def _features(self) -> F32:
        """(B, U+1, 2 + 3 + n_kinds): x, y, health, shield, cooldown fractions, kind one-hot; row U is empty."""
        if self._unit_features is None:
            u = self.units
            B, U = self.num_worlds, u.n_units
            features = np.zeros((B, U + 1, 2 + UNIT_FEATURES_BASE + u.kind_one_hot.shape[1]), dtype=np.float32)
            features[:, :U, :2] = self.positions
            features[:, :U, 2] = self.health / u.max_health
            features[:, :U, 3] = self.shield * self._inverse_max_shield
            features[:, :U, 4] = np.maximum(self.cooldown, 0.0) / u.weapon_cooldown
            features[:, :U, 2 + UNIT_FEATURES_BASE :] = u.kind_one_hot
            features[:, :U, 2:] *= self.alive[..., None]
            self._unit_features = features
        return self._unit_features

    def _slots(self, unit: I64, dist: F32, extras: int) -> F32:
        """(B, A, K, 4 + unit features + extras): visible, distance, dx, dy (over sight) and the unit's features."""
        B, U = self.num_worlds, self.units.n_units
        table = self._features()
        gathered = np.take(table.reshape(B * (U + 1), -1), self._row_offset[:, :, None] + unit, axis=0)
        slots = np.zeros((*unit.shape, 4 + table.shape[-1] - 2 + extras), dtype=np.float32)
        visible = np.isfinite(dist)
        inverse_sight = self._inverse_ally_sight[None, :, None]
        slots[..., 0] = visible
        slots[..., 1] = np.where(visible, dist, 0.0) * inverse_sight
        own = self.positions[:, : self.units.n_allies, None, :]
        slots[..., 2:4] = (gathered[..., :2] - own) * (inverse_sight * visible)[..., None]
        slots[..., 4 : table.shape[-1] + 2] = gathered[..., 2:]
        return slots

    def _team_slots(self) -> tuple[F32, F32]:
        """Slot arrays of all agents: ally slots (+ healable, missing health), enemy slots (+ attackable)."""
        if "_slots" not in self._obs_cache:
            B = self.num_worlds
            allies = self._slots(self._ally_unit, self._ally_dist, 2)
            enemies = self._slots(self._enemy_unit, self._enemy_dist, 1)
            T = self._max_targets
            healer = self._ally_is_healer[None, :, None]
            k = min(T, self._k_allies)
            allies[..., :k, -2] = self._targetable[..., :k] & healer
            if self._has_healer:
                missing = np.take_along_axis(self._missing_health_padded(), self._ally_unit.reshape(B, -1), axis=1)
                allies[..., -1] = missing.reshape(self._ally_unit.shape) / MISSING_HEALTH_SCALE
            k = min(T, self._k_enemies)
            enemies[..., :k, -1] = self._targetable[..., :k] & ~healer
            self._obs_cache["_slots"] = allies
            self._obs_cache["_enemy_slots"] = enemies
        return self._obs_cache["_slots"], self._obs_cache["_enemy_slots"]

    def _observe(self, layout: TypeLayout) -> F32:
        if layout.name in self._obs_cache:
            return self._obs_cache[layout.name]
        u = self.units
        B, n = self.num_worlds, layout.n_agents
        rows = slice(layout.start, layout.stop)
        allies, enemies = self._team_slots()
        obs = np.empty((B, n, layout.obs_size), dtype=np.float32)
        obs[..., 0] = self.health[:, rows] / u.max_health[rows]
        i = 1
        if layout.has_shield:
            obs[..., i] = self.shield[:, rows] / u.max_shield[rows]
            i += 1
        if not layout.archetype.is_healer:
            obs[..., i] = np.maximum(self.cooldown[:, rows], 0.0) / u.weapon_cooldown[rows]
            i += 1
        obs[..., i : i + 2] = (self.positions[:, rows] - self._centre) / self._centre
        i += 2
        width = layout.k_allies * layout.ally_slot_size
        ally_channels = allies[:, rows, : layout.k_allies, : layout.ally_slot_size]
        obs[..., i : i + width] = ally_channels.reshape(B, n, width)
        i += width
        width = layout.k_enemies * layout.enemy_slot_size
        enemy_channels = enemies[:, rows, : layout.k_enemies, : layout.enemy_slot_size]
        obs[..., i : i + width] = enemy_channels.reshape(B, n, width)
        obs *= self.alive[:, rows, None]
        self._obs_cache[layout.name] = obs
        return obs

    def _team_mask(self) -> B8:
        """(B, A, max_actions) masks of all agents; a type reads its rows and its first n_actions columns."""
        if self._mask_cache is not None:
            return self._mask_cache
        u = self.units
        A = u.n_allies
        alive = self.alive[:, :A] & ~self.done[:, None]
        mask = np.zeros((self.num_worlds, A, self._max_actions), dtype=np.bool_)
        mask[..., 0] = ~alive
        mask[..., 1] = alive
        step = u.move_per_step[:A]
        x, y = self.positions[:, :A, 0], self.positions[:, :A, 1]
        can_move = alive & (step > 0)
        mask[..., 2] = can_move & (y + step <= self._bounds[1])
        mask[..., 3] = can_move & (y - step >= 0)
        mask[..., 4] = can_move & (x + step <= self._bounds[0])
        mask[..., 5] = can_move & (x - step >= 0)
        mask[..., N_BASE_ACTIONS:] = self._targetable[..., : self._max_actions - N_BASE_ACTIONS] & alive[..., None]
        self._mask_cache = mask
        return mask

    # ------------------------------------------------------------------------------------------------ input
    def _require_reset(self) -> None:
        if not self._has_reset:
            raise SimError("the core has not been reset; call reset(seeds) with one seed per world first")

    def _checked_actions(self, actions: Mapping[str, npt.ArrayLike], active: B8) -> tuple[I64, I64]:
        """Actions of all agents in team order (B, n_allies); invalid ones replaced by stop / no-op and counted."""
        B, A = self.num_worlds, self.units.n_allies
        chosen = np.empty((B, A), dtype=np.int64)
        missing = [name for name in self.spec.type_names if name not in actions]
        if missing:
            raise InvalidActionError(f"actions lack types {missing!r}; give an int array (B, n_agents) for every "
                                     f"type of {self.spec.type_names!r}")  # fmt: skip
        combined = self._team_mask()
        for layout in self.layouts:
            given = np.asarray(actions[layout.name])
            expected = (B, layout.n_agents)
            if given.shape != expected or not np.issubdtype(given.dtype, np.integer):
                raise InvalidActionError(f"actions[{layout.name!r}] has shape {given.shape} dtype {given.dtype}; "
                                         f"give integers of shape {expected}")  # fmt: skip
            chosen[:, layout.start : layout.stop] = given
        out_of_range = (chosen < 0) | (chosen >= self._n_actions)
        allowed = np.take_along_axis(combined, np.where(out_of_range, 0, chosen)[..., None], axis=-1)[..., 0]
        bad = ~allowed & ~out_of_range | out_of_range
        bad &= active[:, None]
        if not bad.any():
            return chosen, np.zeros(B, dtype=np.int64)
        if self.strict:
            world, agent = (int(i) for i in np.argwhere(bad)[0])
            raise InvalidActionError(self._explain(world, agent, int(chosen[world, agent])))
        fallback = np.where(self.alive[:, :A], 1, 0)
        return np.where(bad, fallback, chosen), bad.sum(-1).astype(np.int64)

    def _explain(self, world: int, agent: int, action: int) -> str:
        name = self._ally_names[agent]
        layout = next(t for t in self.layouts if t.start <= agent < t.stop)
        head = f"world {world}: agent {name!r} chose action {action}"
        if not 0 <= action < layout.n_actions:
            return f"{head}, out of range [0, {layout.n_actions}) for type {layout.name!r}; choose a valid index"
        label = layout.action_names[action]
        if not self.alive[world, agent]:
            return f"{head} ({label!r}) but the agent is dead; dead agents may only choose 0 ('no_op')"
        if action == 0:
            return f"{head} ('no_op') but the agent is alive; no_op is only for dead agents, choose 'stop' (1)"
        if action < N_BASE_ACTIONS:
            return f"{head} ({label!r}), a move that would leave the map (or the unit is stationary); {_CHOOSE}"
        word = (
            "healable (in heal range, visible, alive and hurt)"
            if layout.archetype.is_healer
            else ("attackable (visible, alive and in shooting range)")
        )
        return f"{head} ({label!r}): target slot {action - N_BASE_ACTIONS} is not {word}; {_CHOOSE}"
