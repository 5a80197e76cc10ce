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

Each array's rows of every episode sit in one pool (`_RowPool`), one episode after the other in a ring (`_RowRing`),
so that a batch is one gather per array. A pool reserves the rows of a full buffer of episodes at the limit, as the
padded layout did, but the OS commits memory only where rows are written, and the ring hands an evicted episode's rows
back: the resident memory is that of the rows stored.
"""

from __future__ import annotations

import mmap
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


class _RowPool:
    """One array's rows for every stored episode: `rows` rows, then one row of zeros that is never written (what a
    batch reads past an episode's end), in anonymous memory that the OS commits only where a row is written."""

    def __init__(self, rows: int, row_shape: tuple[int, ...], dtype: np.dtype[Any]) -> None:
        total = rows + 1
        self.row_bytes = int(np.prod(row_shape, dtype=np.int64)) * dtype.itemsize
        # private: MADV_DONTNEED frees private anonymous pages (a shared mapping would keep them)
        self._memory = mmap.mmap(-1, max(total * self.row_bytes, 1), flags=mmap.MAP_PRIVATE)
        # huge pages where the kernel gives them on request, as numpy asks for its own large arrays: a batch reads
        # rows from all over the pool
        if hasattr(mmap, "MADV_HUGEPAGE"):
            self._memory.madvise(mmap.MADV_HUGEPAGE)
        flat = np.frombuffer(self._memory, dtype, count=total * self.row_bytes // dtype.itemsize)
        self.rows: npt.NDArray[Any] = flat.reshape(total, *row_shape)
        self.zero_row = rows

    def release(self, start: int, stop: int, live_below: int) -> None:
        """Hand back the memory pages that hold dead rows only: rows [start, stop) are dead, and so is every row
        from `live_below` up to `start`. Released rows read as zeros."""
        page = mmap.PAGESIZE
        first = max(start * self.row_bytes // page * page, -(-live_below * self.row_bytes // page) * page)
        last = stop * self.row_bytes // page * page
        if last > first:
            self._memory.madvise(mmap.MADV_DONTNEED, first, last - first)


class _RowRing:
    """Where each episode's rows go in the pools of one kind (obs-like: L+1 rows, step-like: L rows).

    Episodes are placed one after the other, and a placement that would pass the end starts again at row 0; they are
    evicted in the order they came (the buffer is a ring of episodes). Room for C + 2 episodes at the limit is enough
    for C: the stored rows span at most C - 1 episodes and one skipped end of the ring when the next is placed, which
    leaves more than one episode at the limit free after the head. Evicting hands back the pages of the dead rows, so
    at most one page of them per pool stays resident.
    """

    def __init__(self, rows: int, pools: list[_RowPool]) -> None:
        self.size = rows
        self.pools = pools
        self.head = 0  # the next placement starts here
        self._freed = 0  # every row before this one, back to the last wrap, is dead and handed back

    def place(self, count: int) -> int:
        start = self.head if self.head + count <= self.size else 0
        self.head = start + count
        return start

    def evict(self, start: int, count: int) -> None:
        """The oldest stored episode, at rows [start, start + count), is dead."""
        if start < self._freed:  # it was placed after a wrap: the skipped end of the ring is dead too
            self._release(self._freed, self.size)
            self._freed = 0
        self._release(self._freed, start + count)
        self._freed = start + count

    def _release(self, start: int, stop: int) -> None:
        # below `start`, the rows are dead down to the newest stored ones: those before the head once it wrapped
        live_below = self.head if self.head <= start else 0
        for pool in self.pools:
            pool.release(start, stop, live_below)


_SNAPSHOT_KEYS = ("size", "filled", "won", "state", "reward", "terminated")


class EpisodeBuffer:
    """Ring buffer of whole episodes, each kept at its own length; uniform sampling without replacement in a batch."""

    def __init__(self, spec: TeamSpec, capacity: int) -> None:
        self.spec = spec
        self.capacity = capacity
        self.size = 0
        self._next = 0
        limit = spec.episode_limit
        obs_rows, step_rows = (capacity + 2) * (limit + 1), (capacity + 2) * limit
        f32, boolean = np.dtype(np.float32), np.dtype(np.bool_)
        self._obs = {t.name: _RowPool(obs_rows, (t.n_agents, t.obs_size), f32) for t in spec.types}
        self._avail = {t.name: _RowPool(obs_rows, (t.n_agents, t.n_actions), boolean) for t in spec.types}
        self._state = _RowPool(obs_rows, (spec.state_size,), f32)
        self._actions = {t.name: _RowPool(step_rows, (t.n_agents,), action_dtype(t.n_actions)) for t in spec.types}
        self._reward = _RowPool(step_rows, (), f32)
        self._obs_ring = _RowRing(obs_rows, [*self._obs.values(), *self._avail.values(), self._state])
        self._step_ring = _RowRing(step_rows, [*self._actions.values(), self._reward])
        # per slot: where its rows start in each ring, its length, and the two flags
        self._obs_start = np.zeros(capacity, np.int64)
        self._step_start = np.zeros(capacity, np.int64)
        self._length = np.zeros(capacity, np.int64)
        self._terminated = np.zeros(capacity, np.bool_)
        self._won = np.zeros(capacity, np.bool_)

    def __len__(self) -> int:
        return self.size

    @property
    def nbytes(self) -> int:
        """Bytes of the stored episodes' rows, plus the bookkeeping of every slot (where its rows start, its length
        and two flags: 26 bytes a slot)."""
        lengths = self._length[: self.size]
        obs_row = sum(p.row_bytes for p in self._obs_ring.pools)
        step_row = sum(p.row_bytes for p in self._step_ring.pools)
        slots = (self._obs_start, self._step_start, self._length, self._terminated, self._won)
        return int((lengths + 1).sum() * obs_row + lengths.sum() * step_row + sum(a.nbytes for a in slots))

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
            obs_start, step_start = self._place(self._next, length, evict=self._next < self.size)
            obs_rows, step_rows = slice(obs_start, obs_start + length + 1), slice(step_start, step_start + length)
            for name, pool in self._obs.items():
                pool.rows[obs_rows] = episodes.obs[name][row, : length + 1]
            for name, pool in self._avail.items():
                pool.rows[obs_rows] = episodes.avail[name][row, : length + 1]
            self._state.rows[obs_rows] = episodes.state[row, : length + 1]
            for name, pool in self._actions.items():
                pool.rows[step_rows] = episodes.actions[name][row, :length]  # checked to fit above
            self._reward.rows[step_rows] = episodes.reward[row, :length]
            self._terminated[self._next] = length > 0 and episodes.terminated[row, length - 1]
            self._won[self._next] = episodes.won[row]
            self.size = max(self.size, self._next + 1)
            self._next = (self._next + 1) % self.capacity

    def _place(self, slot: int, length: int, *, evict: bool) -> tuple[int, int]:
        """Place an episode of `length` steps in `slot` (with `evict`: evicting the one there, the oldest)."""
        if evict:
            old = int(self._length[slot])
            self._obs_ring.evict(int(self._obs_start[slot]), old + 1)
            self._step_ring.evict(int(self._step_start[slot]), old)
        self._obs_start[slot] = self._obs_ring.place(length + 1)
        self._step_start[slot] = self._step_ring.place(length)
        self._length[slot] = length
        return int(self._obs_start[slot]), int(self._step_start[slot])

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
        return self.batch_of(np.sort(index))

    def batch_of(self, slots: Sequence[int] | npt.NDArray[np.int64]) -> EpisodeBatch:
        """The episodes of ring slots `slots` as a batch cut to its longest episode, zeros past each one's end."""
        chosen = np.asarray(slots, np.int64)
        if chosen.size and (chosen.min() < 0 or chosen.max() >= self.size):
            raise ReplayBufferError(f"slots {chosen.tolist()!r} reach outside the stored slots 0..{self.size - 1}")
        lengths = self._length[chosen]
        steps = max(1, int(lengths.max(initial=0)))
        offsets = np.arange(steps + 1)
        seen = offsets[None, :] <= lengths[:, None]  # (B, L + 1): the played steps and the observation after
        filled = seen[:, :-1] & (offsets[None, :-1] < lengths[:, None])
        terminated = np.zeros(filled.shape, np.bool_)
        ended = np.flatnonzero(self._terminated[chosen])
        terminated[ended, lengths[ended] - 1] = True
        # one gather per array: each episode's rows, then the pool's row of zeros past its end
        obs_rows = np.where(seen, self._obs_start[chosen, None] + offsets, self._state.zero_row)
        step_rows = np.where(filled, self._step_start[chosen, None] + offsets[:-1], self._reward.zero_row)

        def gather(pool: _RowPool, obs_like: bool, dtype: type[np.generic] | None = None) -> torch.Tensor:
            taken = np.take(pool.rows, obs_rows if obs_like else step_rows, axis=0)  # faster than pool.rows[rows]
            return torch.from_numpy(taken if dtype is None else taken.astype(dtype))

        return EpisodeBatch(
            obs={k: gather(pool, True) for k, pool in self._obs.items()},
            avail={k: gather(pool, True) for k, pool in self._avail.items()},
            actions={k: gather(pool, False, np.int64) for k, pool in self._actions.items()},
            state=gather(self._state, True),
            reward=gather(self._reward, False),
            terminated=torch.from_numpy(terminated),
            filled=torch.from_numpy(filled),
        )

    # ----- snapshot for checkpoints -----
    def state_tensors(self) -> dict[str, torch.Tensor]:
        """The stored episodes as flat tensors in slot order, each cut to its own length (steps, plus the final
        observation).

        Slots keep their ring positions (sampling draws slot indices). The layout is the one the padded buffer wrote
        (per-step `filled` and `terminated`, int64 actions), so checkpoints of either buffer load in both.
        """
        size, limit = self.size, self.spec.episode_limit
        lengths = self._length[:size]
        filled = np.arange(limit)[None, :] < lengths[:, None]
        obs_rows = _ranges(self._obs_start[:size], lengths + 1)
        step_rows = _ranges(self._step_start[:size], lengths)
        terminated = np.zeros(int(lengths.sum()), np.bool_)
        ends = np.cumsum(lengths) - 1
        terminated[ends[self._terminated[:size]]] = True
        tensors = {
            "size": torch.tensor([size, self._next, self.capacity], dtype=torch.int64),
            "filled": torch.from_numpy(filled),
            "won": torch.from_numpy(self._won[:size].copy()),
            "state": torch.from_numpy(self._state.rows[obs_rows]),
            "reward": torch.from_numpy(self._reward.rows[step_rows]),
            "terminated": torch.from_numpy(terminated),
        }
        for t in self.spec.types:
            tensors[f"obs.{t.name}"] = torch.from_numpy(self._obs[t.name].rows[obs_rows])
            tensors[f"avail.{t.name}"] = torch.from_numpy(self._avail[t.name].rows[obs_rows])
            tensors[f"actions.{t.name}"] = torch.from_numpy(self._actions[t.name].rows[step_rows].astype(np.int64))
        return tensors

    def load_state_tensors(self, tensors: dict[str, torch.Tensor]) -> None:
        """Restore a snapshot of `state_tensors` (of this buffer or of the padded one before it) into this empty
        buffer; refuses one of another capacity or team (ReplayBufferError, a ValueError, names it)."""
        missing = sorted(set(_SNAPSHOT_KEYS) - set(tensors))
        if missing or tensors["size"].numel() != 3:
            what = missing or ["a 3-value size"]
            raise ReplayBufferError(f"replay snapshot lacks {what!r}; it was not written by this trainer")
        size, next_slot, capacity = (int(x) for x in tensors["size"])
        if capacity != self.capacity:
            raise ReplayBufferError(
                f"replay snapshot has capacity {capacity}, this buffer {self.capacity} (learner.buffer_episodes)"
            )
        if self.size:
            raise ReplayBufferError(f"this buffer holds {self.size} episodes; restore a snapshot into an empty one")
        expected = {f"obs.{t.name}" for t in self.spec.types}
        found = {k for k in tensors if k.startswith("obs.")}
        if found != expected:
            raise ReplayBufferError(f"replay snapshot holds types {sorted(found)!r}, this team {sorted(expected)!r}")
        if not (0 <= size <= capacity and 0 <= next_slot < capacity and size in (capacity, next_slot)):
            raise ReplayBufferError(
                f"replay snapshot has size {size}, next slot {next_slot} and capacity {capacity}: a ring of episodes "
                "that is not full continues at its size; the snapshot is damaged"
            )
        fresh = EpisodeBuffer(self.spec, self.capacity)  # nothing half-restored stays in this one
        try:
            fresh._restore(tensors, size, next_slot)
        except (ValueError, KeyError, IndexError) as error:
            raise ReplayBufferError(f"replay snapshot does not fit this team's episode arrays: {error}") from error
        self.__dict__.update(fresh.__dict__)

    def _restore(self, tensors: dict[str, torch.Tensor], size: int, next_slot: int) -> None:
        """Store the snapshot's episodes from the oldest to the newest, checked as `insert` checks them."""
        limit = self.spec.episode_limit
        filled = tensors["filled"].numpy()
        if filled.shape != (size, limit):
            raise ValueError(f"filled has shape {tuple(filled.shape)!r}, not (size, episode_limit) = {(size, limit)!r}")
        lengths = filled.sum(axis=1).astype(np.int64)
        step_mask = np.arange(limit)[None, :] < lengths[:, None]
        terminated = np.zeros((size, limit), np.bool_)
        terminated[step_mask] = tensors["terminated"].numpy()
        self._check_played(filled, terminated)
        obs_end, step_end = np.cumsum(lengths + 1), np.cumsum(lengths)

        def flat(key: str, per_step: bool) -> npt.NDArray[Any]:
            array: npt.NDArray[Any] = tensors[key].numpy()
            rows = int(step_end[-1] if per_step else obs_end[-1]) if size else 0
            if array.shape[0] != rows:
                raise ValueError(f"{key} holds {array.shape[0]} rows, the episodes' lengths say {rows}")
            return array

        obs = {k: flat(f"obs.{k}", False) for k in self._obs}
        avail = {k: flat(f"avail.{k}", False) for k in self._avail}
        actions = {k: flat(f"actions.{k}", True) for k in self._actions}
        for name, played in actions.items():
            self._check_actions(name, played)
        state, reward, won = flat("state", False), flat("reward", True), tensors["won"].numpy()
        oldest = next_slot if size == self.capacity else 0
        for slot in [(oldest + k) % self.capacity for k in range(size)]:  # the rings take them in age order
            length = int(lengths[slot])
            obs_from, step_from = int(obs_end[slot]) - length - 1, int(step_end[slot]) - length
            obs_start, step_start = self._place(slot, length, evict=False)
            obs_rows, step_rows = slice(obs_start, obs_start + length + 1), slice(step_start, step_start + length)
            for name, pool in self._obs.items():
                pool.rows[obs_rows] = obs[name][obs_from : obs_from + length + 1]
            for name, pool in self._avail.items():
                pool.rows[obs_rows] = avail[name][obs_from : obs_from + length + 1]
            self._state.rows[obs_rows] = state[obs_from : obs_from + length + 1]
            for name, pool in self._actions.items():
                pool.rows[step_rows] = actions[name][step_from : step_from + length]
            self._reward.rows[step_rows] = reward[step_from : step_from + length]
            self._terminated[slot] = bool(terminated[slot].any())
            self._won[slot] = bool(won[slot])
        self.size, self._next = size, next_slot


def _ranges(starts: npt.NDArray[np.int64], counts: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
    """The row indices start, start + 1, ..., start + count - 1 of every (start, count), one after the other."""
    total = int(counts.sum())
    offsets = np.arange(total) - np.repeat(np.cumsum(counts) - counts, counts)
    rows: npt.NDArray[np.int64] = np.repeat(starts, counts) + offsets
    return rows
