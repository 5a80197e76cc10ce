"""Episode replay buffer with per-type arrays (pymarl semantics, no padding of heterogeneous observations).

A rollout writes E episodes as `EpisodeArrays`, each padded to T = episode_limit steps:

- obs[t] (T+1, n_t, obs_t), avail[t] (T+1, n_t, A_t): step T+1 is the observation after the last step, kept so that a
  truncated episode bootstraps from it;
- actions[t] (T, n_t); state (T+1, S); reward, terminated, filled (T,).

`terminated[k]` is true only when the game ended at step k (no bootstrap); an episode cut by the time limit has
`terminated` false everywhere and bootstraps from step k+1. `filled[k]` marks the steps that were played.

`EpisodeBuffer` keeps only what was played: an episode of length L holds obs, avail and state at L+1 rows (its steps
and the observation after the last), actions at L rows in the smallest unsigned integer type that holds the type's
actions, reward at L rows, and three scalars (L, terminated at its last step, won): `filled` and `terminated` are
derived from them, never stored. A sampled `EpisodeBatch` is what it always was: float32/bool/int64 tensors cut to the
longest episode of the batch, zeros past each episode's end (which every loss masks out by `filled`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import torch

from stsr_ros.contract import TeamSpec
from stsr_train.errors import ReplayBufferError

__all__ = ["EpisodeArrays", "EpisodeBatch", "EpisodeBuffer", "action_dtype"]


@dataclass
class EpisodeArrays:
    """E episodes as numpy arrays (what a batched rollout writes)."""

    obs: dict[str, npt.NDArray[np.float32]]
    avail: dict[str, npt.NDArray[np.bool_]]
    actions: dict[str, npt.NDArray[np.int64]]
    state: npt.NDArray[np.float32]
    reward: npt.NDArray[np.float32]
    terminated: npt.NDArray[np.bool_]
    filled: npt.NDArray[np.bool_]
    won: npt.NDArray[np.bool_]

    @classmethod
    def empty(cls, spec: TeamSpec, episodes: int) -> EpisodeArrays:
        steps = spec.episode_limit
        return cls(
            obs={t.name: np.zeros((episodes, steps + 1, t.n_agents, t.obs_size), np.float32) for t in spec.types},
            avail={t.name: np.zeros((episodes, steps + 1, t.n_agents, t.n_actions), np.bool_) for t in spec.types},
            actions={t.name: np.zeros((episodes, steps, t.n_agents), np.int64) for t in spec.types},
            state=np.zeros((episodes, steps + 1, spec.state_size), np.float32),
            reward=np.zeros((episodes, steps), np.float32),
            terminated=np.zeros((episodes, steps), np.bool_),
            filled=np.zeros((episodes, steps), np.bool_),
            won=np.zeros((episodes,), np.bool_),
        )

    @property
    def num_episodes(self) -> int:
        return int(self.reward.shape[0])

    @property
    def lengths(self) -> npt.NDArray[np.int64]:
        lengths: npt.NDArray[np.int64] = self.filled.sum(axis=1).astype(np.int64)
        return lengths


@dataclass
class EpisodeBatch:
    """A batch of episodes as torch tensors, cut to the longest episode L in the batch (obs-like arrays have L+1)."""

    obs: dict[str, torch.Tensor]
    avail: dict[str, torch.Tensor]
    actions: dict[str, torch.Tensor]
    state: torch.Tensor
    reward: torch.Tensor
    terminated: torch.Tensor
    filled: torch.Tensor

    @property
    def batch_size(self) -> int:
        return int(self.reward.shape[0])

    @property
    def max_steps(self) -> int:
        return int(self.reward.shape[1])

    def to(self, device: torch.device) -> EpisodeBatch:
        """The batch on `device` (itself when it is there already, as on the CPU)."""
        if self.reward.device == device:
            return self

        def move(x: torch.Tensor) -> torch.Tensor:
            return x.to(device)

        return EpisodeBatch(
            obs={k: move(v) for k, v in self.obs.items()},
            avail={k: move(v) for k, v in self.avail.items()},
            actions={k: move(v) for k, v in self.actions.items()},
            state=move(self.state),
            reward=move(self.reward),
            terminated=move(self.terminated),
            filled=move(self.filled),
        )

    @classmethod
    def from_arrays(cls, arrays: EpisodeArrays, index: npt.NDArray[np.int64] | None = None) -> EpisodeBatch:
        rows = np.arange(arrays.num_episodes) if index is None else index
        length = max(1, int(arrays.filled[rows].sum(axis=1).max(initial=0)))

        def cut(a: npt.NDArray[np.generic], steps: int) -> torch.Tensor:
            return torch.from_numpy(np.ascontiguousarray(a[rows, :steps]))

        return cls(
            obs={k: cut(v, length + 1) for k, v in arrays.obs.items()},
            avail={k: cut(v, length + 1) for k, v in arrays.avail.items()},
            actions={k: cut(v, length) for k, v in arrays.actions.items()},
            state=cut(arrays.state, length + 1),
            reward=cut(arrays.reward, length),
            terminated=cut(arrays.terminated, length),
            filled=cut(arrays.filled, length),
        )


def action_dtype(n_actions: int) -> np.dtype[np.unsignedinteger[Any]]:
    """The smallest unsigned integer type that holds every action index 0 .. n_actions - 1 exactly."""
    dtype: np.dtype[np.unsignedinteger[Any]] = np.min_scalar_type(max(n_actions - 1, 0))
    return dtype


class _StoredEpisode:
    """One episode as the buffer keeps it: its L played steps, and obs/avail/state at the L+1 rows they saw."""

    __slots__ = ("actions", "avail", "length", "obs", "reward", "state", "terminated", "won")

    def __init__(
        self,
        *,
        length: int,
        terminated: bool,
        won: bool,
        obs: dict[str, npt.NDArray[np.float32]],
        avail: dict[str, npt.NDArray[np.bool_]],
        actions: dict[str, npt.NDArray[np.unsignedinteger[Any]]],
        state: npt.NDArray[np.float32],
        reward: npt.NDArray[np.float32],
    ) -> None:
        self.length, self.terminated, self.won = length, terminated, won
        self.obs, self.avail, self.actions = obs, avail, actions
        self.state, self.reward = state, reward

    @property
    def nbytes(self) -> int:
        arrays = [*self.obs.values(), *self.avail.values(), *self.actions.values(), self.state, self.reward]
        return sum(a.nbytes for a in arrays) + _SCALAR_BYTES


# length (int32 would do; counted as 4 bytes) + terminated + won (one byte each)
_SCALAR_BYTES = 6
_SNAPSHOT_KEYS = ("size", "filled", "won", "state", "reward", "terminated")


class EpisodeBuffer:
    """Ring buffer of whole episodes, each kept at its own length; uniform sampling without replacement in a batch."""

    def __init__(self, spec: TeamSpec, capacity: int) -> None:
        self.spec = spec
        self.capacity = capacity
        self.size = 0
        self._next = 0
        self._slots: list[_StoredEpisode | None] = [None] * capacity
        self._action_dtypes = {t.name: action_dtype(t.n_actions) for t in spec.types}

    def __len__(self) -> int:
        return self.size

    @property
    def nbytes(self) -> int:
        """Bytes of the stored episodes' arrays and scalars (not counting Python's per-object overhead)."""
        return sum(episode.nbytes for episode in self._slots if episode is not None)

    def insert(self, episodes: EpisodeArrays) -> None:
        count = episodes.num_episodes
        if count > self.capacity:
            raise ReplayBufferError(
                f"inserting {count} episodes into a buffer of capacity {self.capacity}; "
                "raise learner.buffer_episodes above num_worlds"
            )
        lengths = self._check_played(episodes.filled, episodes.terminated)
        played = np.arange(episodes.filled.shape[1])[None, :] < lengths[:, None]
        for name, actions in episodes.actions.items():
            self._check_actions(name, actions[played])
        for row in range(count):
            length = int(lengths[row])
            stored = _StoredEpisode(
                length=length,
                terminated=bool(length > 0 and episodes.terminated[row, length - 1]),
                won=bool(episodes.won[row]),
                obs={k: v[row, : length + 1].copy() for k, v in episodes.obs.items()},
                avail={k: v[row, : length + 1].copy() for k, v in episodes.avail.items()},
                actions={k: v[row, :length].astype(self._action_dtypes[k]) for k, v in episodes.actions.items()},
                state=episodes.state[row, : length + 1].copy(),
                reward=episodes.reward[row, :length].copy(),
            )
            self._slots[(self._next + row) % self.capacity] = stored
        self._next = int((self._next + count) % self.capacity)
        self.size = min(self.capacity, self.size + count)

    def _check_played(self, filled: npt.NDArray[np.bool_], terminated: npt.NDArray[np.bool_]) -> npt.NDArray[np.int64]:
        """Each episode's length, after checking that what the buffer derives is exact: `filled` is a prefix of the
        steps and `terminated` is set at most at the last played one (a rollout writes episodes so)."""
        lengths: npt.NDArray[np.int64] = filled.sum(axis=1).astype(np.int64)
        steps = np.arange(filled.shape[1])
        played = steps[None, :] < lengths[:, None]
        if not np.array_equal(played, filled):
            row = int(np.flatnonzero((played != filled).any(axis=1))[0])
            raise ReplayBufferError(
                f"episode {row} has filled={filled[row].astype(int).tolist()!r}: the played steps must come first "
                "and end at the episode's end (a world that is done stays done); write episodes as run_episodes does"
            )
        late = terminated & (steps[None, :] != lengths[:, None] - 1)
        if late.any():
            row = int(np.flatnonzero(late.any(axis=1))[0])
            raise ReplayBufferError(
                f"episode {row} has terminated={terminated[row].astype(int).tolist()!r} with {int(lengths[row])} "
                "played steps: the game can end only at the last played step; write episodes as run_episodes does"
            )
        return lengths

    def _check_actions(self, type_name: str, played: npt.NDArray[np.integer[Any]]) -> None:
        """Every played action of the type fits the type's action range, so storing it narrowed loses nothing."""
        n_actions = self.spec[type_name].n_actions
        outside = played[(played < 0) | (played >= n_actions)]
        if outside.size:
            raise ReplayBufferError(
                f"type {type_name!r} played action {int(outside[0])!r}, outside 0..{n_actions - 1} (its "
                f"n_actions={n_actions}); the env or the policy chose an action the type does not have"
            )

    # ----- sampling -----
    def can_sample(self, batch_size: int) -> bool:
        return self.size >= batch_size

    def sample(self, batch_size: int, rng: np.random.Generator) -> EpisodeBatch:
        if not self.can_sample(batch_size):
            raise ReplayBufferError(f"buffer holds {self.size} episodes, fewer than batch_size={batch_size}")
        index = rng.choice(self.size, size=batch_size, replace=False).astype(np.int64)
        return self.batch_of(np.sort(index).tolist())

    def batch_of(self, slots: Sequence[int]) -> EpisodeBatch:
        """The episodes of ring slots `slots` as a batch cut to its longest episode, zeros past each one's end."""
        episodes = [self._stored(slot) for slot in slots]
        rows = len(episodes)
        lengths = np.array([e.length for e in episodes], np.int64)
        steps = max(1, int(lengths.max(initial=0)))

        def gather(pick: Any, shape: tuple[int, ...], dtype: type[np.generic], extra: int) -> torch.Tensor:
            out = np.zeros((rows, steps + extra, *shape), dtype)
            for row, episode in enumerate(episodes):
                part = pick(episode)
                out[row, : len(part)] = part
            return torch.from_numpy(out)

        spec = self.spec
        filled = np.arange(steps)[None, :] < lengths[:, None]
        terminated = np.zeros((rows, steps), np.bool_)
        ended = np.array([e.terminated for e in episodes], np.bool_)
        terminated[np.flatnonzero(ended), lengths[ended] - 1] = True
        return EpisodeBatch(
            obs={
                t.name: gather(lambda e, k=t.name: e.obs[k], (t.n_agents, t.obs_size), np.float32, 1)
                for t in spec.types
            },
            avail={
                t.name: gather(lambda e, k=t.name: e.avail[k], (t.n_agents, t.n_actions), np.bool_, 1)
                for t in spec.types
            },
            actions={t.name: gather(lambda e, k=t.name: e.actions[k], (t.n_agents,), np.int64, 0) for t in spec.types},
            state=gather(lambda e: e.state, (spec.state_size,), np.float32, 1),
            reward=gather(lambda e: e.reward, (), np.float32, 0),
            terminated=torch.from_numpy(terminated),
            filled=torch.from_numpy(filled),
        )

    def _stored(self, slot: int) -> _StoredEpisode:
        episode = self._slots[slot] if 0 <= slot < self.size else None
        if episode is None:
            raise ReplayBufferError(f"slot {slot!r} holds no episode; the buffer holds slots 0..{self.size - 1}")
        return episode

    # ----- snapshot for checkpoints -----
    def state_tensors(self) -> dict[str, torch.Tensor]:
        """The stored episodes as flat tensors, each episode cut to its own length (steps, plus the final observation).

        Slots keep their ring positions (sampling draws slot indices). The layout is the one the padded buffer wrote
        (per-step `filled` and `terminated`, int64 actions), so checkpoints of either buffer load in both.
        """
        episodes = [self._stored(slot) for slot in range(self.size)]
        limit = self.spec.episode_limit
        lengths = np.array([e.length for e in episodes], np.int64)
        filled = np.arange(limit)[None, :] < lengths[:, None]
        terminated = [
            np.arange(e.length) == e.length - 1 if e.terminated else np.zeros(e.length, np.bool_) for e in episodes
        ]

        def flat(parts: list[npt.NDArray[Any]], shape: tuple[int, ...], dtype: type[np.generic]) -> torch.Tensor:
            joined = np.concatenate(parts) if parts else np.zeros((0, *shape), dtype)
            return torch.from_numpy(joined.astype(dtype, copy=False))

        spec = self.spec
        tensors = {
            "size": torch.tensor([self.size, self._next, self.capacity], dtype=torch.int64),
            "filled": torch.from_numpy(filled),
            "won": torch.from_numpy(np.array([e.won for e in episodes], np.bool_)),
            "state": flat([e.state for e in episodes], (spec.state_size,), np.float32),
            "reward": flat([e.reward for e in episodes], (), np.float32),
            "terminated": flat(terminated, (), np.bool_),
        }
        for t in spec.types:
            name = t.name
            tensors[f"obs.{name}"] = flat([e.obs[name] for e in episodes], (t.n_agents, t.obs_size), np.float32)
            tensors[f"avail.{name}"] = flat([e.avail[name] for e in episodes], (t.n_agents, t.n_actions), np.bool_)
            tensors[f"actions.{name}"] = flat([e.actions[name] for e in episodes], (t.n_agents,), np.int64)
        return tensors

    def load_state_tensors(self, tensors: dict[str, torch.Tensor]) -> None:
        """Restore a snapshot of `state_tensors`; refuses one of another capacity or team (ReplayBufferError, a
        ValueError, names it)."""
        missing = sorted(set(_SNAPSHOT_KEYS) - set(tensors))
        if missing or tensors["size"].numel() != 3:
            what = missing or ["a 3-value size"]
            raise ReplayBufferError(f"replay snapshot lacks {what!r}; it was not written by this trainer")
        size, next_slot, capacity = (int(x) for x in tensors["size"])
        if capacity != self.capacity:
            raise ReplayBufferError(
                f"replay snapshot has capacity {capacity}, this buffer {self.capacity} (learner.buffer_episodes)"
            )
        expected = {f"obs.{t.name}" for t in self.spec.types}
        found = {k for k in tensors if k.startswith("obs.")}
        if found != expected:
            raise ReplayBufferError(f"replay snapshot holds types {sorted(found)!r}, this team {sorted(expected)!r}")
        try:
            slots = self._episodes_of_snapshot(tensors, size)
        except (ValueError, KeyError, IndexError) as error:
            raise ReplayBufferError(f"replay snapshot does not fit this team's episode arrays: {error}") from error
        self._slots = slots + [None] * (self.capacity - size)
        self.size, self._next = size, next_slot

    def _episodes_of_snapshot(self, tensors: dict[str, torch.Tensor], size: int) -> list[_StoredEpisode]:
        """The snapshot's episodes, checked as `insert` checks them, each in its own compact arrays."""
        limit = self.spec.episode_limit
        filled = tensors["filled"].numpy()
        if filled.shape != (size, limit):
            raise ValueError(f"filled has shape {tuple(filled.shape)!r}, not (size, episode_limit) = {(size, limit)!r}")
        lengths = filled.sum(axis=1).astype(np.int64)
        step_rows = np.arange(limit)[None, :] < lengths[:, None]
        terminated = np.zeros((size, limit), np.bool_)
        terminated[step_rows] = tensors["terminated"].numpy()
        self._check_played(filled, terminated)
        won = tensors["won"].numpy()
        obs_end, step_end = np.cumsum(lengths + 1), np.cumsum(lengths)

        def rows(key: str, per_step: bool) -> list[npt.NDArray[Any]]:
            flat = tensors[key].numpy()
            ends = step_end if per_step else obs_end
            if flat.shape[0] != (int(ends[-1]) if size else 0):
                raise ValueError(f"{key} holds {flat.shape[0]} rows, the episodes' lengths say {int(ends[-1])}")
            return [part.copy() for part in np.split(flat, ends[:-1])] if size else []

        obs = {t.name: rows(f"obs.{t.name}", False) for t in self.spec.types}
        avail = {t.name: rows(f"avail.{t.name}", False) for t in self.spec.types}
        actions = {}
        for t in self.spec.types:
            played = rows(f"actions.{t.name}", True)
            self._check_actions(t.name, np.concatenate(played) if played else np.zeros(0, np.int64))
            actions[t.name] = [a.astype(self._action_dtypes[t.name]) for a in played]
        state, reward = rows("state", False), rows("reward", True)
        return [
            _StoredEpisode(
                length=int(lengths[k]),
                terminated=bool(terminated[k].any()),
                won=bool(won[k]),
                obs={name: obs[name][k] for name in obs},
                avail={name: avail[name][k] for name in avail},
                actions={name: actions[name][k] for name in actions},
                state=state[k],
                reward=reward[k],
            )
            for k in range(size)
        ]
