"""Episode replay buffer with per-type arrays (pymarl semantics, no padding of heterogeneous observations).

An episode of a team with types t holds, for T = episode_limit steps:

- obs[t] (T+1, n_t, obs_t), avail[t] (T+1, n_t, A_t): step T+1 is the observation after the last step, kept so that a
  truncated episode bootstraps from it;
- actions[t] (T, n_t); state (T+1, S); reward, terminated, filled (T,).

`terminated[k]` is true only when the game ended at step k (no bootstrap); an episode cut by the time limit has
`terminated` false everywhere and bootstraps from step k+1. `filled[k]` marks the steps that were played.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import torch

from stsr_ros.contract import TeamSpec

__all__ = ["EpisodeArrays", "EpisodeBatch", "EpisodeBuffer"]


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


class EpisodeBuffer:
    """Ring buffer of whole episodes; uniform sampling without replacement inside a batch."""

    def __init__(self, spec: TeamSpec, capacity: int) -> None:
        self.spec = spec
        self.capacity = capacity
        self.storage = EpisodeArrays.empty(spec, capacity)
        self.size = 0
        self._next = 0

    def __len__(self) -> int:
        return self.size

    def insert(self, episodes: EpisodeArrays) -> None:
        count = episodes.num_episodes
        if count > self.capacity:
            raise ValueError(
                f"inserting {count} episodes into a buffer of capacity {self.capacity}; "
                "raise learner.buffer_episodes above num_worlds"
            )
        slots = (self._next + np.arange(count)) % self.capacity
        store = self.storage
        for name in store.obs:
            store.obs[name][slots] = episodes.obs[name]
            store.avail[name][slots] = episodes.avail[name]
            store.actions[name][slots] = episodes.actions[name]
        store.state[slots] = episodes.state
        store.reward[slots] = episodes.reward
        store.terminated[slots] = episodes.terminated
        store.filled[slots] = episodes.filled
        store.won[slots] = episodes.won
        self._next = int((self._next + count) % self.capacity)
        self.size = min(self.capacity, self.size + count)

    # ----- snapshot for checkpoints -----
    def state_tensors(self) -> dict[str, torch.Tensor]:
        """The stored episodes as flat tensors, each episode cut to its own length (steps, plus the final observation).

        Slots keep their ring positions (sampling draws slot indices); what a rollout wrote past an episode's end is
        not kept and comes back as zeros, which no loss reads (those steps are masked by `filled`).
        """
        size, store = self.size, self.storage
        lengths = store.filled[:size].sum(axis=1)
        step_rows = np.arange(store.reward.shape[1])[None, :] < lengths[:, None]  # (size, T)
        obs_rows = np.arange(store.reward.shape[1] + 1)[None, :] <= lengths[:, None]  # (size, T + 1)
        tensors = {
            "size": torch.tensor([size, self._next, self.capacity], dtype=torch.int64),
            "filled": torch.from_numpy(store.filled[:size].copy()),
            "won": torch.from_numpy(store.won[:size].copy()),
            "state": torch.from_numpy(store.state[:size][obs_rows]),
            "reward": torch.from_numpy(store.reward[:size][step_rows]),
            "terminated": torch.from_numpy(store.terminated[:size][step_rows]),
        }
        for name in store.obs:
            tensors[f"obs.{name}"] = torch.from_numpy(store.obs[name][:size][obs_rows])
            tensors[f"avail.{name}"] = torch.from_numpy(store.avail[name][:size][obs_rows])
            tensors[f"actions.{name}"] = torch.from_numpy(store.actions[name][:size][step_rows])
        return tensors

    def load_state_tensors(self, tensors: dict[str, torch.Tensor]) -> None:
        """Restore a snapshot of `state_tensors`; refuses one of another capacity or team (ValueError names it)."""
        missing = sorted({"size", "filled", "won", "state", "reward", "terminated"} - set(tensors))
        if missing or tensors["size"].numel() != 3:
            what = missing or ["a 3-value size"]
            raise ValueError(f"replay snapshot lacks {what!r}; it was not written by this trainer")
        size, next_slot, capacity = (int(x) for x in tensors["size"])
        if capacity != self.capacity:
            raise ValueError(
                f"replay snapshot has capacity {capacity}, this buffer {self.capacity} (learner.buffer_episodes)"
            )
        expected = {f"obs.{t.name}" for t in self.spec.types}
        found = {k for k in tensors if k.startswith("obs.")}
        if found != expected:
            raise ValueError(f"replay snapshot holds types {sorted(found)!r}, this team {sorted(expected)!r}")
        fresh = EpisodeArrays.empty(self.spec, self.capacity)
        filled = tensors["filled"].numpy()
        lengths = filled.sum(axis=1)
        step_rows = np.arange(fresh.reward.shape[1])[None, :] < lengths[:, None]
        obs_rows = np.arange(fresh.reward.shape[1] + 1)[None, :] <= lengths[:, None]
        try:
            fresh.filled[:size] = filled
            fresh.won[:size] = tensors["won"].numpy()
            fresh.state[:size][obs_rows] = tensors["state"].numpy()
            fresh.reward[:size][step_rows] = tensors["reward"].numpy()
            fresh.terminated[:size][step_rows] = tensors["terminated"].numpy()
            for name in fresh.obs:
                fresh.obs[name][:size][obs_rows] = tensors[f"obs.{name}"].numpy()
                fresh.avail[name][:size][obs_rows] = tensors[f"avail.{name}"].numpy()
                fresh.actions[name][:size][step_rows] = tensors[f"actions.{name}"].numpy()
        except (ValueError, KeyError) as error:
            raise ValueError(f"replay snapshot does not fit this team's episode arrays: {error}") from error
        self.storage, self.size, self._next = fresh, size, next_slot

    def can_sample(self, batch_size: int) -> bool:
        return self.size >= batch_size

    def sample(self, batch_size: int, rng: np.random.Generator) -> EpisodeBatch:
        if not self.can_sample(batch_size):
            raise ValueError(f"buffer holds {self.size} episodes, fewer than batch_size={batch_size}")
        index = rng.choice(self.size, size=batch_size, replace=False).astype(np.int64)
        return EpisodeBatch.from_arrays(self.storage, np.sort(index))
