"""The batched skirmish core: B independent worlds stepped together.

One step: check and decode the agents' actions and compute the scripted opponents' commands into per-unit
commands, resolve both teams' commands simultaneously (`_kernels.resolve_step`), then compute the egocentric
views (nearest allies / enemies per agent inside its sight) that the next observations, action masks and target
slots all read. The rules live in `sim_node/core/_kernels.py`; this class holds the state and the contract.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt

from sim_node.core import _kernels as kernels
from sim_node.core._tables import N_BASE_ACTIONS, TypeLayout, compile_scenario
from sim_node.errors import InvalidActionError, SimError
from sim_node.scenarios import Scenario, check_core_memory, load_scenario
from stsr_ros.contract import StepOutput
from stsr_ros.contract.observation import inverse_or_zero

__all__ = ["SkirmishCore"]

F32 = npt.NDArray[np.float32]
I64 = npt.NDArray[np.int64]
B8 = npt.NDArray[np.bool_]

_CHOOSE = "choose an action whose mask is True"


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
        check_core_memory(scenario, int(num_worlds))  # before allocating: a huge batch is refused, not OOM-killed
        self.scenario = scenario
        self.num_worlds = int(num_worlds)
        self.strict = strict
        self.units, self.layouts, self.spec = compile_scenario(scenario)
        u = self.units
        B, U, A = self.num_worlds, u.n_units, u.n_allies
        f32 = np.float32
        self._dt = f32(scenario.step_seconds)
        self._width, self._height = f32(scenario.width), f32(scenario.height)
        self._centre = (f32(scenario.width / 2), f32(scenario.height / 2))
        max_return = float(u.max_health[A:].sum() + u.max_shield[A:].sum())
        max_return += scenario.kill_bonus * u.n_enemies + scenario.win_bonus
        self._reward_norm = f32(scenario.reward_scale / max_return)
        self._n_actions = np.concatenate([np.full(t.n_agents, t.n_actions) for t in self.layouts]).astype(np.int64)
        self._max_actions = int(self._n_actions.max())
        self._max_targets = max(t.n_targets for t in self.layouts)
        self._k_allies = max(t.k_allies for t in self.layouts)
        self._k_enemies = max(t.k_enemies for t in self.layouts)
        self._ally_n_targets = np.concatenate([np.full(t.n_agents, t.n_targets) for t in self.layouts]).astype(np.int64)
        self._ally_reach = np.where(u.is_healer[:A], u.heal_range[:A], u.attack_range[:A]).astype(f32)
        self._inverse_ally_sight = inverse_or_zero(u.sight_range[:A])
        self._inverse_max_shield = inverse_or_zero(u.max_shield)
        self._n_kinds = int(u.kind_one_hot.shape[1])
        self._movable = u.move_per_step > 0
        self._ally_names = self.spec.agent_names
        # world state
        self.positions = np.zeros((B, U, 2), dtype=f32)
        self.health = np.zeros((B, U), dtype=f32)
        self.shield = np.zeros((B, U), dtype=f32)
        self.cooldown = np.zeros((B, U), dtype=f32)
        self.since_damage = np.zeros((B, U), dtype=f32)
        self.alive = np.zeros((B, U), dtype=np.bool_)
        self.t = np.zeros(B, dtype=np.int64)
        self.terminated = np.zeros(B, dtype=np.bool_)
        self.truncated = np.zeros(B, dtype=np.bool_)
        self.won = np.zeros(B, dtype=np.bool_)
        # what happened in the last step, for rendering: per-unit attack / heal target (-1 none)
        self.last_attack = np.full((B, U), -1, dtype=np.int64)
        self.last_heal = np.full((B, U), -1, dtype=np.int64)
        # views of the current state (refreshed after every reset and step)
        self._dx = np.zeros((B, U, U), dtype=f32)
        self._dy = np.zeros((B, U, U), dtype=f32)
        self._distance = np.zeros((B, U, U), dtype=f32)
        self._edge = np.zeros((B, U, U), dtype=f32)
        self._ally_unit = np.zeros((B, A, self._k_allies), dtype=np.int64)
        self._ally_dist = np.zeros((B, A, self._k_allies), dtype=f32)
        self._enemy_unit = np.zeros((B, A, self._k_enemies), dtype=np.int64)
        self._enemy_dist = np.zeros((B, A, self._k_enemies), dtype=f32)
        self._target_unit = np.zeros((B, A, self._max_targets), dtype=np.int64)
        self._targetable = np.zeros((B, A, self._max_targets), dtype=np.bool_)
        self._mask = np.zeros((B, A, self._max_actions), dtype=np.bool_)
        self._obs = {t.name: np.zeros((B, t.n_agents, t.obs_size), dtype=f32) for t in self.layouts}
        self._fresh: set[str] = set()
        # per-step command buffers
        self._chosen = np.zeros((B, A), dtype=np.int64)
        self._attack_target = np.full((B, U), -1, dtype=np.int64)
        self._heal_target = np.full((B, U), -1, dtype=np.int64)
        self._move = np.zeros((B, U, 2), dtype=f32)
        self._reward = np.zeros(B, dtype=f32)
        self._has_reset = False

    # ----------------------------------------------------------------------------------------------- contract
    @property
    def done(self) -> B8:
        """Worlds whose episode has ended (they stay frozen until reset)."""
        done: B8 = self.terminated | self.truncated
        return done

    @property
    def target_units(self) -> I64:
        """(B, A, max_targets): the unit each agent's target slot k names now (U where none)."""
        return self._target_unit

    @property
    def commanded_targets(self) -> I64:
        """(B, U): the unit each unit was commanded to attack or heal in the last step (-1 where none)."""
        targets: I64 = np.where(self._attack_target >= 0, self._attack_target, self._heal_target)
        return targets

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
        high = np.array([s.width, s.height], dtype=np.float32)[None, :] - low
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
        out = np.empty((self.num_worlds, self.spec.state_size), dtype=np.float32)
        kernels.fill_state(
            out,
            self.positions,
            self.health,
            self.shield,
            self.cooldown,
            self.alive,
            u.max_health,
            self._inverse_max_shield,
            u.weapon_cooldown,
            u.kind,
            self._n_kinds,
            *self._centre,
        )
        return out

    def step(self, actions: Mapping[str, npt.ArrayLike]) -> StepOutput:
        """Advance every world that is not done by one step; done worlds stay frozen and return zero reward."""
        self._require_reset()
        u, s = self.units, self.scenario
        A = u.n_allies
        active = ~self.done
        invalid = self._checked_actions(actions, active)
        kernels.decode_actions(
            self._chosen,
            active,
            self._target_unit,
            u.is_healer,
            u.move_per_step,
            self._attack_target,
            self._heal_target,
            self._move,
        )
        kernels.scripted_commands(
            self.positions,
            self._edge,
            self.alive,
            self.health,
            A,
            u.is_healer,
            u.attack_range,
            u.heal_range,
            u.move_per_step,
            u.max_health,
            self._attack_target,
            self._heal_target,
            self._move,
        )
        kernels.resolve_step(
            active,
            self._attack_target,
            self._heal_target,
            self._move,
            self.positions,
            self.health,
            self.shield,
            self.cooldown,
            self.since_damage,
            self.alive,
            self.t,
            self.terminated,
            self.truncated,
            self.won,
            self.last_attack,
            self.last_heal,
            self._distance,
            self._edge,
            self._dx,
            self._dy,
            A,
            u.team,
            u.damage,
            u.weapon_cooldown,
            u.splash_radius,
            u.suicide,
            u.heal_per_step,
            u.max_health,
            u.max_shield,
            u.shield_regen_per_step,
            u.radius,
            self._movable,
            self._width,
            self._height,
            self._dt,
            np.float32(s.shield_regen_delay),
            s.episode_limit,
            np.float32(s.kill_bonus),
            np.float32(s.win_bonus),
            self._reward_norm,
            self._reward,
        )
        self._refresh()
        return StepOutput(
            reward=self._reward.copy(),
            terminated=self.terminated.copy(),
            truncated=self.truncated.copy(),
            won=self.won.copy(),
            invalid_actions=invalid,
            extras={"stepped": active, "t": self.t.copy()},
        )

    # ------------------------------------------------------------------------------------------------ views
    def _refresh(self) -> None:
        """Geometry and egocentric views of the current state; observations and masks are filled lazily from them.

        All allies' views are computed together at the team's largest slot counts; a type reads the first K of
        its own (sorting then truncating equals taking its own K nearest).
        """
        u = self.units
        kernels.refresh_views(
            self.positions,
            self.alive,
            self.health,
            u.n_allies,
            u.radius,
            u.max_health,
            u.sight_range[: u.n_allies],
            u.is_healer,
            self._ally_reach,
            self._ally_n_targets,
            self._dx,
            self._dy,
            self._distance,
            self._edge,
            self._ally_unit,
            self._ally_dist,
            self._enemy_unit,
            self._enemy_dist,
            self._target_unit,
            self._targetable,
        )
        self._fresh.clear()

    def _observe(self, layout: TypeLayout) -> F32:
        out = self._obs[layout.name]
        if layout.name not in self._fresh:
            u = self.units
            kernels.fill_observations(
                out,
                layout.start,
                layout.k_allies,
                layout.k_enemies,
                layout.ally_slot_size,
                layout.enemy_slot_size,
                layout.has_shield,
                layout.archetype.is_healer,
                layout.n_targets,
                self.positions,
                self.health,
                self.shield,
                self.cooldown,
                self.alive,
                self._ally_unit,
                self._ally_dist,
                self._enemy_unit,
                self._enemy_dist,
                self._targetable,
                u.max_health,
                self._inverse_max_shield,
                u.weapon_cooldown,
                u.kind,
                self._n_kinds,
                self._inverse_ally_sight,
                *self._centre,
            )
            self._fresh.add(layout.name)
        return out

    def _team_mask(self) -> B8:
        """(B, A, max_actions) masks of all agents; a type reads its rows and its first n_actions columns."""
        if "_mask" not in self._fresh:
            kernels.fill_masks(
                self._mask,
                self.alive,
                self.done,
                self.positions,
                self.units.move_per_step,
                self._targetable,
                self._width,
                self._height,
            )
            self._fresh.add("_mask")
        return self._mask

    # ------------------------------------------------------------------------------------------------ input
    def _require_reset(self) -> None:
        if not self._has_reset:
            raise SimError("the core has not been reset; call reset(seeds) with one seed per world first")

    def _checked_actions(self, actions: Mapping[str, npt.ArrayLike], active: B8) -> I64:
        """Fill self._chosen in team order; invalid actions are replaced by stop / no-op and counted per world."""
        B = self.num_worlds
        missing = [name for name in self.spec.type_names if name not in actions]
        if missing:
            raise InvalidActionError(
                f"actions lack types {missing!r}; give an int array (B, n_agents) for every "
                f"type of {self.spec.type_names!r}"
            )
        for layout in self.layouts:
            given = np.asarray(actions[layout.name])
            expected = (B, layout.n_agents)
            if given.shape != expected or not np.issubdtype(given.dtype, np.integer):
                raise InvalidActionError(
                    f"actions[{layout.name!r}] has shape {given.shape} dtype {given.dtype}; "
                    f"give integers of shape {expected}"
                )
            self._chosen[:, layout.start : layout.stop] = given
        bad = kernels.check_actions(self._chosen, self._n_actions, self._team_mask(), active)
        if not bad.any():
            return np.zeros(B, dtype=np.int64)
        if self.strict:
            world, agent = (int(i) for i in np.argwhere(bad)[0])
            raise InvalidActionError(self._explain(world, agent, int(self._chosen[world, agent])))
        A = self.units.n_allies
        self._chosen[bad] = np.where(self.alive[:, :A], 1, 0)[bad]
        counts: I64 = bad.sum(-1).astype(np.int64)
        return counts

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
            else "attackable (visible, alive and in shooting range)"
        )
        return f"{head} ({label!r}): target slot {action - N_BASE_ACTIONS} is not {word}; {_CHOOSE}"
