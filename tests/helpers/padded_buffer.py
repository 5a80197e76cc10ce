"""The padded replay buffer of commit 87e2762, verbatim: the reference the compact `EpisodeBuffer` is checked against.

Used by tests/unit/test_train_buffer_compact.py (bit-identical runs) and bench/bench_buffer.py (bytes and sampling
time against it); the product never imports it. Every episode is stored padded to the episode limit.
"""

from __future__ import annotations

import numpy as np
import torch

from stsr_ros.contract import TeamSpec
from stsr_train.method.replay_buffer import EpisodeArrays, EpisodeBatch

__all__ = ["PaddedEpisodeBuffer"]


class PaddedEpisodeBuffer:
    """The buffer as it was before the compact layout (commit 87e2762), verbatim: every episode padded to the limit."""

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
