"""A tiny heterogeneous TeamEnv (numpy) for unit tests of the training machinery, independent of the simulator.

Two types with different observation and action sizes. Each agent sees a one-hot cue naming one of its actions
(1..A-1) and the time; choosing the cued action scores. The next cue depends on the action taken, so a forward model
has something to learn. The team wins (and the episode terminates) after `win_streak` consecutive all-correct steps;
otherwise the episode is truncated at the limit. Use it as `--scenario tests.helpers.toy_env:make_toy_env`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from stsr_ros.contract import AgentTypeSpec, StepOutput, TeamSpec

__all__ = ["FaultyToyTeamEnv", "ToyTeamEnv", "make_toy_env"]

_TYPES = (("scout", 2, 4), ("medic", 1, 3))  # name, agents, actions (action 0 = no_op)


class ToyTeamEnv:
    """B worlds of the cue game."""

    def __init__(self, num_worlds: int, episode_limit: int = 10, win_streak: int = 3) -> None:
        self.num_worlds = num_worlds
        self.win_streak = win_streak
        types = []
        for name, count, n_actions in _TYPES:
            names = ("no_op", *(f"act_{k}" for k in range(1, n_actions)))
            types.append(
                AgentTypeSpec(name, tuple(f"{name}_{i}" for i in range(count)), n_actions + 1, n_actions, names)
            )
        total_obs = sum(t.n_agents * t.obs_size for t in types)
        self.spec = TeamSpec(tuple(types), state_size=total_obs, episode_limit=episode_limit)
        self._cue = {t.name: np.ones((num_worlds, t.n_agents), np.int64) for t in types}
        self._time = np.zeros(num_worlds, np.int64)
        self._streak = np.zeros(num_worlds, np.int64)
        self._done = np.zeros(num_worlds, np.bool_)
        self._rngs = [np.random.default_rng(0) for _ in range(num_worlds)]

    def reset(self, seeds: Sequence[int]) -> None:
        if len(seeds) != self.num_worlds:
            raise ValueError(f"reset got {len(seeds)} seeds for {self.num_worlds} worlds; give one seed per world")
        self._rngs = [np.random.default_rng(int(s)) for s in seeds]
        for t in self.spec.types:
            self._cue[t.name] = np.stack([rng.integers(1, t.n_actions, size=t.n_agents) for rng in self._rngs]).astype(
                np.int64
            )
        self._time[:] = 0
        self._streak[:] = 0
        self._done[:] = False

    def observations(self) -> dict[str, npt.NDArray[np.float32]]:
        out = {}
        for t in self.spec.types:
            obs = np.zeros((self.num_worlds, t.n_agents, t.obs_size), np.float32)
            np.put_along_axis(obs, self._cue[t.name][..., None], 1.0, axis=-1)
            obs[..., 0] = 0.0
            obs[..., -1] = (self._time / self.spec.episode_limit)[:, None]
            out[t.name] = obs
        return out

    def action_masks(self) -> dict[str, npt.NDArray[np.bool_]]:
        out = {}
        for t in self.spec.types:
            mask = np.ones((self.num_worlds, t.n_agents, t.n_actions), np.bool_)
            mask[..., 0] = self._done[:, None]
            mask[..., 1:] &= ~self._done[:, None, None]
            out[t.name] = mask
        return out

    def state(self) -> npt.NDArray[np.float32]:
        obs = self.observations()
        return np.concatenate([obs[t.name].reshape(self.num_worlds, -1) for t in self.spec.types], axis=1)

    def step(self, actions: dict[str, npt.NDArray[np.int64]]) -> StepOutput:
        correct = np.zeros(self.num_worlds, np.float32)
        all_correct = np.ones(self.num_worlds, np.bool_)
        for t in self.spec.types:
            a = actions[t.name]
            hit = a == self._cue[t.name]
            correct += hit.sum(axis=1)
            all_correct &= hit.all(axis=1)
            self._cue[t.name] = np.where(
                self._done[:, None], self._cue[t.name], (self._cue[t.name] + a) % (t.n_actions - 1) + 1
            )
        playing = ~self._done
        reward = np.where(playing, correct / self.spec.n_agents, 0.0).astype(np.float32)
        self._streak = np.where(all_correct, self._streak + 1, 0)
        self._time = np.where(playing, self._time + 1, self._time)
        won = playing & (self._streak >= self.win_streak)
        truncated = playing & ~won & (self._time >= self.spec.episode_limit)
        self._done |= won | truncated
        return StepOutput(reward, won.copy(), truncated, won, np.zeros(self.num_worlds, np.int64))


def make_toy_env(num_worlds: int, **kwargs: int) -> ToyTeamEnv:
    """Factory with the `make_env` signature."""
    return ToyTeamEnv(num_worlds, **kwargs)


class FaultyToyTeamEnv(ToyTeamEnv):
    """The cue game, failing at its `fail_at`-th step: raising ("raise") or killing its process ("exit", code 3)."""

    def __init__(self, num_worlds: int, fail_at: int = 3, how: str = "raise") -> None:
        super().__init__(num_worlds)
        self.fail_at, self.how, self.steps = fail_at, how, 0

    def step(self, actions: dict[str, npt.NDArray[np.int64]]) -> StepOutput:
        self.steps += 1
        if self.steps == self.fail_at:
            if self.how == "exit":
                import os

                os._exit(3)
            raise ValueError(f"sensor bus timeout at step {self.steps}")
        return super().step(actions)
