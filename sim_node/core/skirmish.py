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

_READY = 1e-6  # a weapon is ready when its cooldown is at most this (float rounding)


class _View:
    """The egocentric views of one agent type, computed once per step and read by obs, masks and targets."""

    __slots__ = ("ally_dist", "ally_unit", "enemy_dist", "enemy_unit", "mask", "obs", "targetable")

    def __init__(self, ally_unit: I64, ally_dist: F32, enemy_unit: I64, enemy_dist: F32, targetable: B8) -> None:
        self.ally_unit = ally_unit  # (B, n, K_allies) unit index, or U (the empty slot) where nothing is visible
        self.ally_dist = ally_dist  # (B, n, K_allies) centre distance, inf where empty
        self.enemy_unit = enemy_unit
        self.enemy_dist = enemy_dist
        self.targetable = targetable  # (B, n, n_targets) attack (fighters) / heal (healers) possible now
        self.obs: F32 | None = None
        self.mask: B8 | None = None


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
        self._views: list[_View] = []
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
        return {layout.name: self._observe(layout, view).copy() for layout, view in zip(self.layouts, self._views)}

    def action_masks(self) -> dict[str, B8]:
        """type -> bool (B, n_agents_of_type, n_actions); dead agents and done worlds allow only no-op."""
        self._require_reset()
        return {layout.name: self._mask(layout, view).copy() for layout, view in zip(self.layouts, self._views)}

    def state(self) -> F32:
        """float32 (B, state_size): every unit (allies then enemies): health, shield, cooldown, x, y, kind one-hot."""
        self._require_reset()
        u = self.units
        features = self._features()[:, : u.n_units]
        relative = (self.positions - self._centre) / self._centre
        per_unit = np.concatenate(
            [features[..., :UNIT_FEATURES_BASE], relative * self.alive[..., None], features[..., UNIT_FEATURES_BASE:]],
            axis=-1,
        )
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
        reward = (dealt + s.kill_bonus * kills + s.win_bonus * won_now) * self._reward_norm
        return (reward * active).astype(np.float32)

    # ------------------------------------------------------------------------------------------------ views
    def _refresh(self) -> None:
        """Distances and per-type views of the current state; observations and masks are built from them lazily."""
        u = self.units
        A, U = u.n_allies, u.n_units
        delta = self.positions[:, :, None, :] - self.positions[:, None, :, :]
        self._distance = np.sqrt((delta * delta).sum(-1))
        self._edge = self._distance - u.radius[:, None] - u.radius[None, :]
        self._unit_features = None
        self._views = []
        self._target_unit = np.full((self.num_worlds, A, self._max_targets), U, dtype=np.int64)
        for layout in self.layouts:
            rows = slice(layout.start, layout.stop)
            sight = u.sight_range[rows][None, :, None]
            dist_allies = self._distance[:, rows, :A]
            seen = self.alive[:, None, :A] & (dist_allies <= sight)
            seen[:, :, rows] &= ~np.eye(layout.n_agents, dtype=np.bool_)  # an agent is not its own ally slot
            ally_unit, ally_dist = _nearest(np.where(seen, dist_allies, np.inf), layout.k_allies, 0, U)
            dist_enemies = self._distance[:, rows, A:]
            seen_enemies = self.alive[:, None, A:] & (dist_enemies <= sight)
            enemy_unit, enemy_dist = _nearest(np.where(seen_enemies, dist_enemies, np.inf), layout.k_enemies, A, U)
            archetype = layout.archetype
            own_radius = u.radius[rows][None, :, None]
            if archetype.is_healer:
                k = layout.n_targets
                patient = ally_unit[..., :k]
                gap = ally_dist[..., :k] - own_radius - self._radius_padded[patient]
                hurt = np.take_along_axis(self._missing_health_padded(), patient.reshape(self.num_worlds, -1), axis=1)
                targetable = (gap <= archetype.heal_range) & (hurt.reshape(patient.shape) > 1e-3)
                targets = patient
            else:
                k = layout.n_targets
                targets = enemy_unit[..., :k]
                gap = enemy_dist[..., :k] - own_radius - self._radius_padded[targets]
                targetable = gap <= archetype.attack_range
            targetable &= self.alive[:, rows, None]
            self._target_unit[:, rows, :k] = targets
            self._views.append(_View(ally_unit, ally_dist, enemy_unit, enemy_dist, targetable))

    def _missing_health_padded(self) -> F32:
        missing = (self.units.max_health - self.health) * self.alive
        return np.concatenate([missing, np.zeros((self.num_worlds, 1), dtype=np.float32)], axis=1)

    def _features(self) -> F32:
        """(B, U+1, 3 + n_kinds) health, shield, cooldown fractions and kind one-hot; row U is the empty slot."""
        if self._unit_features is None:
            u = self.units
            B, U = self.num_worlds, u.n_units
            features = np.zeros((B, U + 1, UNIT_FEATURES_BASE + u.kind_one_hot.shape[1]), dtype=np.float32)
            features[:, :U, 0] = self.health / u.max_health
            features[:, :U, 1] = np.divide(self.shield, u.max_shield, out=np.zeros_like(self.shield),
                                           where=u.max_shield > 0)  # fmt: skip
            features[:, :U, 2] = np.maximum(self.cooldown, 0.0) / u.weapon_cooldown
            features[:, :U, UNIT_FEATURES_BASE:] = u.kind_one_hot
            features[:, :U] *= self.alive[..., None]
            self._unit_features = features
        return self._unit_features

    def _slots(self, unit: I64, dist: F32, rows: slice) -> F32:
        """(B, n, K, 4 + unit features) geometry and features of the units in the slots; empty slots are zero."""
        u = self.units
        B, U = self.num_worlds, u.n_units
        features = self._features().reshape(B * (U + 1), -1)[(self._row_offset[:, :, None] + unit)]
        padded_positions = np.concatenate([self.positions, np.zeros((B, 1, 2), dtype=np.float32)], axis=1)
        where = padded_positions.reshape(B * (U + 1), 2)[(self._row_offset[:, :, None] + unit)]
        visible = np.isfinite(dist)
        sight = u.sight_range[rows][None, :, None]
        relative = (where - self.positions[:, rows, None, :]) / sight[..., None] * visible[..., None]
        geometry = np.stack([visible.astype(np.float32), np.where(visible, dist, 0.0) / sight], axis=-1)
        return np.concatenate([geometry, relative, features], axis=-1).astype(np.float32)

    def _observe(self, layout: TypeLayout, view: _View) -> F32:
        if view.obs is not None:
            return view.obs
        u = self.units
        B = self.num_worlds
        rows = slice(layout.start, layout.stop)
        own_parts = [self.health[:, rows, None] / u.max_health[rows, None]]
        if layout.has_shield:
            own_parts.append(self.shield[:, rows, None] / u.max_shield[rows, None])
        if not layout.archetype.is_healer:
            own_parts.append(np.maximum(self.cooldown[:, rows, None], 0.0) / u.weapon_cooldown[rows, None])
        own_parts.append((self.positions[:, rows] - self._centre) / self._centre)
        allies = self._slots(view.ally_unit, view.ally_dist, rows)
        enemies = self._slots(view.enemy_unit, view.enemy_dist, rows)
        k = layout.n_targets
        if layout.archetype.is_healer:
            missing = np.take_along_axis(self._missing_health_padded(), view.ally_unit.reshape(B, -1), axis=1).reshape(
                view.ally_unit.shape
            )
            healable = np.zeros(view.ally_unit.shape, dtype=np.float32)
            healable[..., :k] = view.targetable
            allies = np.concatenate([allies, healable[..., None], missing[..., None] / MISSING_HEALTH_SCALE], axis=-1)
        else:
            attackable = np.zeros(view.enemy_unit.shape, dtype=np.float32)
            attackable[..., :k] = view.targetable
            enemies = np.concatenate([enemies, attackable[..., None]], axis=-1)
        n = layout.n_agents
        obs = np.concatenate([*own_parts, allies.reshape(B, n, -1), enemies.reshape(B, n, -1)], axis=-1)
        obs *= self.alive[:, rows, None]
        view.obs = obs.astype(np.float32)
        return view.obs

    def _mask(self, layout: TypeLayout, view: _View) -> B8:
        if view.mask is not None:
            return view.mask
        u = self.units
        rows = slice(layout.start, layout.stop)
        alive = self.alive[:, rows] & ~self.done[:, None]
        mask = np.zeros((self.num_worlds, layout.n_agents, layout.n_actions), dtype=np.bool_)
        mask[..., 0] = ~alive
        mask[..., 1] = alive
        step = u.move_per_step[rows]
        x, y = self.positions[:, rows, 0], self.positions[:, rows, 1]
        can_move = alive & (step > 0)
        mask[..., 2] = can_move & (y + step <= self._bounds[1])
        mask[..., 3] = can_move & (y - step >= 0)
        mask[..., 4] = can_move & (x + step <= self._bounds[0])
        mask[..., 5] = can_move & (x - step >= 0)
        mask[..., N_BASE_ACTIONS:] = view.targetable & alive[..., None]
        view.mask = mask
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
        combined = np.zeros((B, A, self._max_actions), dtype=np.bool_)
        for layout, view in zip(self.layouts, self._views):
            given = np.asarray(actions[layout.name])
            expected = (B, layout.n_agents)
            if given.shape != expected or not np.issubdtype(given.dtype, np.integer):
                raise InvalidActionError(f"actions[{layout.name!r}] has shape {given.shape} dtype {given.dtype}; "
                                         f"give integers of shape {expected}")  # fmt: skip
            chosen[:, layout.start : layout.stop] = given
            combined[:, layout.start : layout.stop, : layout.n_actions] = self._mask(layout, view)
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
            return f"{head} ({label!r}) which would leave the map or the unit cannot move; choose an action whose mask is True"
        word = (
            "healable (in heal range, visible, alive and hurt)"
            if layout.archetype.is_healer
            else ("attackable (visible, alive and in shooting range)")
        )
        return f"{head} ({label!r}): target slot {action - N_BASE_ACTIONS} is not {word}; choose an action whose mask is True"
