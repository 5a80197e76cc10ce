"""Rebuilding per-agent transitions (observation, action, reward, next observation, done) from a bag's messages.

A transition of agent i at step t of an episode joins three messages: the observation of (i, t), the action of (i, t)
and the observation of (i, t + 1), which carries the team reward and the done flags of that step. The forward model
also takes the other agents' actions, so a transition needs the whole team's actions at t as well. Messages are
matched by (agent, episode, step), not by order: the recorder's topics arrive interleaved. A transition is only
given up ("dropped") when its parts have not all arrived within ``horizon_s`` of bag time; each drop is counted by
its reason. Observations that end an episode (terminated or truncated) start no transition.

Everything is vectorised over windows of messages, so rebuilding runs close to the bag's raw read rate.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from stsr_ros.bags.errors import BagContentError
from stsr_ros.bags.reader import ActionRows, ObservationRows, TeamBag, Window
from stsr_ros.contract import TeamSpec

__all__ = [
    "DROP_REASONS",
    "TeamSteps",
    "TransitionBatch",
    "TransitionBuilder",
    "TransitionStats",
    "iter_team_steps",
    "iter_transitions",
]

_AGENT_BITS = 12
_STEP_BITS = 28
DROP_REASONS = ("missing_action", "missing_next_observation", "missing_team_action")


@dataclass
class TransitionBatch:
    """Transitions of the agents of one type; row k of every array is one transition."""

    type_name: str
    agent: npt.NDArray[np.int64]  # index into TeamSpec.agent_names
    episode_id: npt.NDArray[np.uint64]
    step: npt.NDArray[np.int64]
    observation: npt.NDArray[np.float32]  # (N, obs_size)
    action_mask: npt.NDArray[np.bool_]  # (N, n_actions), the mask the action was chosen under
    action: npt.NDArray[np.int64]
    reward: npt.NDArray[np.float32]  # team reward of step t -> t + 1
    next_observation: npt.NDArray[np.float32]
    next_action_mask: npt.NDArray[np.bool_]
    terminated: npt.NDArray[np.bool_]
    truncated: npt.NDArray[np.bool_]
    team_actions: npt.NDArray[np.int64]  # (N, n_agents): every agent's action at t, TeamSpec.agent_names order

    def __len__(self) -> int:
        return len(self.action)


@dataclass
class TransitionStats:
    """What a rebuild produced and what it dropped, by reason."""

    transitions: dict[str, int] = field(default_factory=dict)
    dropped: dict[str, int] = field(default_factory=lambda: dict.fromkeys(DROP_REASONS, 0))
    duplicate_messages: int = 0
    actions_without_observation: int = 0
    messages: int = 0

    @property
    def total_transitions(self) -> int:
        return sum(self.transitions.values())

    @property
    def total_dropped(self) -> int:
        return sum(self.dropped.values())

    def merge(self, other: TransitionStats) -> None:
        for name, count in other.transitions.items():
            self.transitions[name] = self.transitions.get(name, 0) + count
        for reason, count in other.dropped.items():
            self.dropped[reason] = self.dropped.get(reason, 0) + count
        self.duplicate_messages += other.duplicate_messages
        self.actions_without_observation += other.actions_without_observation
        self.messages += other.messages

    def as_dict(self) -> dict[str, Any]:
        return {
            "transitions": dict(self.transitions),
            "dropped": dict(self.dropped),
            "duplicate_messages": self.duplicate_messages,
            "actions_without_observation": self.actions_without_observation,
            "messages": self.messages,
        }


def _take(rows: Any, index: npt.NDArray[np.int64]) -> Any:
    return type(rows)(**{name: getattr(rows, name)[index] for name in rows.__dataclass_fields__})


def _join(parts: list[Any]) -> Any:
    cls = type(parts[0])
    return cls(**{name: np.concatenate([getattr(p, name) for p in parts]) for name in parts[0].__dataclass_fields__})


class TransitionBuilder:
    """Joins the windows of one bag into transitions; call :meth:`add` per window, then :meth:`finish`."""

    def __init__(self, spec: TeamSpec, *, horizon_s: float = 5.0, where: str = "bag") -> None:
        if spec.n_agents >= 1 << _AGENT_BITS:
            raise BagContentError(
                f"{where}: {spec.n_agents} agents; the rebuild supports fewer than {1 << _AGENT_BITS}"
            )
        self.spec = spec
        self.where = where
        self.horizon_ns = int(horizon_s * 1e9)
        self.stats = TransitionStats(transitions=dict.fromkeys(spec.type_names, 0))
        self._episodes: dict[int, int] = {}
        self._observations: dict[str, ObservationRows | None] = dict.fromkeys(spec.type_names)
        self._emitted: dict[str, npt.NDArray[np.bool_]] = {t: np.zeros(0, np.bool_) for t in spec.type_names}
        self._actions: ActionRows | None = None

    def _keys(
        self, agent: npt.NDArray[np.int64], episode_id: npt.NDArray[np.uint64], step: npt.NDArray[np.int64]
    ) -> npt.NDArray[np.int64]:
        if len(step) and (int(step.max()) >= 1 << _STEP_BITS):
            raise BagContentError(
                f"{self.where}, field 'step': {int(step.max())!r} is not below {1 << _STEP_BITS}; the bag is damaged"
            )
        unique, inverse = np.unique(episode_id, return_inverse=True)
        dense = np.fromiter(
            (self._episodes.setdefault(int(e), len(self._episodes)) for e in unique), dtype=np.int64, count=len(unique)
        )
        return (dense[inverse] << (_STEP_BITS + _AGENT_BITS)) | (step << _AGENT_BITS) | agent

    def add(self, window: Window) -> list[TransitionBatch]:
        """Join one window's messages with what earlier windows left pending; returns the completed transitions."""
        self.stats.messages += window.message_count
        return self._resolve(window, cutoff=window.end_time - self.horizon_ns)

    def finish(self) -> list[TransitionBatch]:
        """Resolve what can be resolved and drop (counting) everything still pending at the end of the bag."""
        return self._resolve(None, cutoff=np.iinfo(np.int64).max)

    def _resolve(self, window: Window | None, cutoff: int) -> list[TransitionBatch]:
        # Actions: carried + new, one row per (agent, episode, step), sorted by key.
        action_parts = [p for p in (self._actions, window.actions if window else None) if p is not None]
        actions = _join(action_parts) if action_parts else None
        action_keys = np.zeros(0, np.int64)
        if actions is not None and len(actions.action):
            keys = self._keys(actions.agent, actions.episode_id, actions.step)
            action_keys, first = np.unique(keys, return_index=True)
            self.stats.duplicate_messages += len(keys) - len(first)
            actions = _take(actions, first)
        # Team steps whose every agent has acted, and the joint action of each.
        team_keys = action_keys >> _AGENT_BITS
        complete_steps = np.zeros(0, np.int64)
        team_actions = np.zeros((0, self.spec.n_agents), np.int64)
        if actions is not None and len(action_keys):
            steps, start, counts = np.unique(team_keys, return_index=True, return_counts=True)
            full = counts == self.spec.n_agents
            complete_steps = steps[full]
            # Keys sort by agent within a team step, so a complete step's rows are its agents in team order.
            rows = start[full][:, None] + np.arange(self.spec.n_agents)
            team_actions = actions.action[rows] if len(complete_steps) else team_actions

        batches: list[TransitionBatch] = []
        expired_observation_keys: list[npt.NDArray[np.int64]] = []
        for agent_type in self.spec.types:
            name = agent_type.name
            parts = [
                p
                for p in (self._observations[name], window.observations[name] if window else None)
                if p is not None and len(p.step)
            ]
            emitted_parts = [self._emitted[name]]
            if window is not None and len(window.observations[name].step):
                emitted_parts.append(np.zeros(len(window.observations[name].step), np.bool_))
            if not parts:
                continue
            obs = _join(parts)
            emitted = np.concatenate(emitted_parts)
            keys = self._keys(obs.agent, obs.episode_id, obs.step)
            keys, first = np.unique(keys, return_index=True)
            self.stats.duplicate_messages += len(obs.step) - len(first)
            obs, emitted = _take(obs, first), emitted[first]

            candidate = ~emitted & ~obs.terminated & ~obs.truncated
            next_index, has_next = _lookup(keys, keys + (1 << _AGENT_BITS))
            action_index, has_action = _lookup(action_keys, keys)
            team_index, has_team = _lookup(complete_steps, keys >> _AGENT_BITS)
            resolved = candidate & has_next & has_action & has_team
            if np.any(resolved):
                rows = np.flatnonzero(resolved)
                following = next_index[rows]
                assert actions is not None
                batches.append(
                    TransitionBatch(
                        name,
                        obs.agent[rows],
                        obs.episode_id[rows],
                        obs.step[rows],
                        obs.observation[rows],
                        obs.action_mask[rows],
                        actions.action[action_index[rows]],
                        obs.reward[following],
                        obs.observation[following],
                        obs.action_mask[following],
                        obs.terminated[following],
                        obs.truncated[following],
                        team_actions[team_index[rows]],
                    )
                )
                emitted[rows] = True
                self.stats.transitions[name] += len(rows)

            expired = obs.timestamp < cutoff
            lost = expired & candidate & ~resolved
            if np.any(lost):
                self.stats.dropped["missing_action"] += int(np.sum(lost & ~has_action))
                self.stats.dropped["missing_next_observation"] += int(np.sum(lost & has_action & ~has_next))
                self.stats.dropped["missing_team_action"] += int(np.sum(lost & has_action & has_next & ~has_team))
            expired_observation_keys.append(keys)
            keep = np.flatnonzero(~expired)
            self._observations[name] = _take(obs, keep)
            self._emitted[name] = emitted[keep]

        if actions is not None and len(action_keys):
            expired = actions.timestamp < cutoff
            if np.any(expired):
                known = np.concatenate(expired_observation_keys) if expired_observation_keys else np.zeros(0, np.int64)
                _, matched = _lookup(np.sort(known), action_keys[expired])
                self.stats.actions_without_observation += int(np.sum(~matched))
            self._actions = _take(actions, np.flatnonzero(~expired))
        return batches


def _lookup(
    sorted_keys: npt.NDArray[np.int64], wanted: npt.NDArray[np.int64]
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.bool_]]:
    """Index of each wanted key in ``sorted_keys`` and whether it is there."""
    if len(sorted_keys) == 0:
        return np.zeros(len(wanted), np.int64), np.zeros(len(wanted), np.bool_)
    index = np.searchsorted(sorted_keys, wanted)
    index = np.minimum(index, len(sorted_keys) - 1)
    return index.astype(np.int64), sorted_keys[index] == wanted


def iter_transitions(
    bags: Iterable[Path | str],
    spec: TeamSpec,
    *,
    scenario: str | None = None,
    stats: TransitionStats | None = None,
    horizon_s: float = 5.0,
    window_messages: int = 65536,
    require_episode_topic: bool = True,
) -> Iterator[tuple[Path, TransitionBatch]]:
    """Stream the transitions of every bag as (bag, batch); counts go into ``stats`` when given.

    Each bag is checked (topics, definitions, sizes, scenario) before any of its transitions is yielded.
    """
    for path in bags:
        bag = TeamBag(Path(path), spec, scenario=scenario, require_episode_topic=require_episode_topic)
        builder = TransitionBuilder(spec, horizon_s=horizon_s, where=f"bag {str(bag.path)!r}")
        for window in bag.windows(window_messages):
            for batch in builder.add(window):
                yield bag.path, batch
        for batch in builder.finish():
            yield bag.path, batch
        if stats is not None:
            stats.merge(builder.stats)


@dataclass
class TeamSteps:
    """Transitions grouped by team step (episode, step), the layout the forward model trains on.

    ``valid[s, i]`` says whether agent i (team order) has a transition in row s; its observation rows are zeros
    otherwise. ``actions`` holds every agent's action (a transition exists only when the whole team's are known).
    """

    episode_id: npt.NDArray[np.uint64]  # (S,)
    step: npt.NDArray[np.int64]
    obs: dict[str, npt.NDArray[np.float32]]  # type -> (S, n_t, obs_size)
    action_mask: dict[str, npt.NDArray[np.bool_]]  # type -> (S, n_t, n_actions)
    next_obs: dict[str, npt.NDArray[np.float32]]
    actions: npt.NDArray[np.int64]  # (S, N)
    reward: npt.NDArray[np.float32]  # (S,)
    terminated: npt.NDArray[np.bool_]
    valid: npt.NDArray[np.bool_]  # (S, N)

    def __len__(self) -> int:
        return len(self.step)

    def take(self, rows: npt.NDArray[np.int64]) -> TeamSteps:
        return TeamSteps(
            self.episode_id[rows],
            self.step[rows],
            {k: v[rows] for k, v in self.obs.items()},
            {k: v[rows] for k, v in self.action_mask.items()},
            {k: v[rows] for k, v in self.next_obs.items()},
            self.actions[rows],
            self.reward[rows],
            self.terminated[rows],
            self.valid[rows],
        )


def group_team_steps(spec: TeamSpec, batches: list[TransitionBatch]) -> TeamSteps | None:
    """The per-type batches of one rebuild call as team-step rows (None when empty)."""
    batches = [b for b in batches if len(b)]
    if not batches:
        return None
    episode = np.concatenate([b.episode_id for b in batches])
    step = np.concatenate([b.step for b in batches])
    pairs, inverse = np.unique(np.stack([episode.astype(np.int64), step]), axis=1, return_inverse=True)
    inverse = inverse.reshape(-1)
    rows = len(pairs[0])
    offsets = {}
    start = 0
    for agent_type in spec.types:
        offsets[agent_type.name] = start
        start += agent_type.n_agents
    obs = {t.name: np.zeros((rows, t.n_agents, t.obs_size), np.float32) for t in spec.types}
    mask = {t.name: np.zeros((rows, t.n_agents, t.n_actions), np.bool_) for t in spec.types}
    next_obs = {t.name: np.zeros((rows, t.n_agents, t.obs_size), np.float32) for t in spec.types}
    actions = np.zeros((rows, spec.n_agents), np.int64)
    reward = np.zeros(rows, np.float32)
    terminated = np.zeros(rows, np.bool_)
    valid = np.zeros((rows, spec.n_agents), np.bool_)
    position = 0
    for batch in batches:
        row = inverse[position : position + len(batch)]
        position += len(batch)
        local = batch.agent - offsets[batch.type_name]
        obs[batch.type_name][row, local] = batch.observation
        mask[batch.type_name][row, local] = batch.action_mask
        next_obs[batch.type_name][row, local] = batch.next_observation
        actions[row] = batch.team_actions
        reward[row] = batch.reward
        terminated[row] = batch.terminated
        valid[row, batch.agent] = True
    return TeamSteps(pairs[0].astype(np.uint64), pairs[1], obs, mask, next_obs, actions, reward, terminated, valid)


def iter_team_steps(
    bags: Iterable[Path | str],
    spec: TeamSpec,
    *,
    scenario: str | None = None,
    stats: TransitionStats | None = None,
    horizon_s: float = 5.0,
    window_messages: int = 65536,
) -> Iterator[tuple[Path, TeamSteps]]:
    """Like :func:`iter_transitions`, grouped into team steps per window."""
    for path in bags:
        bag = TeamBag(Path(path), spec, scenario=scenario)
        builder = TransitionBuilder(spec, horizon_s=horizon_s, where=f"bag {str(bag.path)!r}")
        for window in bag.windows(window_messages):
            grouped = group_team_steps(spec, builder.add(window))
            if grouped is not None:
                yield bag.path, grouped
        grouped = group_team_steps(spec, builder.finish())
        if grouped is not None:
            yield bag.path, grouped
        if stats is not None:
            stats.merge(builder.stats)
