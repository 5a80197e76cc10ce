"""Batched rollouts: B worlds step together, one batched forward pass of the agent network per step.

All worlds are reset together and the rollout runs until every world is done or the episode limit is reached; a world
that finished early stays done (env contract) and its steps are not `filled`.

The agent network acts where its parameters are (the trainer's `TrainConfig.device`): each step's observations and
last actions go there and its Q-values come back to the host for the epsilon-greedy choice, which draws from the
numpy RNG on every device.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import ParamSpec, TypeVar

import numpy as np
import numpy.typing as npt
import torch
import torch.nn.functional as F  # noqa: N812 - the torch convention

from stsr_ros.contract import TeamEnv
from stsr_train.method.networks import AgentNetwork
from stsr_train.method.replay_buffer import EpisodeArrays

__all__ = ["RolloutResult", "run_episodes", "select_actions"]

P = ParamSpec("P")
R = TypeVar("R")


@dataclass
class RolloutResult:
    episodes: EpisodeArrays
    returns: npt.NDArray[np.float32]
    won: npt.NDArray[np.bool_]
    lengths: npt.NDArray[np.int64]
    invalid_actions: int

    @property
    def env_steps(self) -> int:
        return int(self.lengths.sum())


def select_actions(
    q_values: torch.Tensor | None, avail: npt.NDArray[np.bool_], epsilon: float, rng: np.random.Generator
) -> npt.NDArray[np.int64]:
    """Epsilon-greedy over the available actions; q_values None means uniformly random available actions."""
    if q_values is not None:
        masked = q_values.masked_fill(~torch.from_numpy(avail), -torch.inf)
        greedy: npt.NDArray[np.int64] = masked.argmax(dim=-1).numpy().astype(np.int64)
        if epsilon <= 0.0:
            return greedy
    # argmax of uniform noise restricted to available actions = uniform choice among them
    random_actions: npt.NDArray[np.int64] = np.argmax(rng.random(avail.shape) * avail + avail * 1e-9, axis=-1)
    if q_values is None:
        return random_actions
    explore = rng.random(avail.shape[:-1]) < epsilon
    return np.where(explore, random_actions, greedy).astype(np.int64)


def _on_one_thread(function: Callable[P, R]) -> Callable[P, R]:
    """Run `function` on one torch thread, then restore the caller's thread count.

    A rollout step's products are too small to split (16 worlds of 3s5z: ~16k env steps/s on one thread, ~10k on
    two), while the learner's updates gain from more threads (TrainConfig.torch_threads).
    """

    @functools.wraps(function)
    def wrapper(*args: P.args, **kwargs: P.kwargs) -> R:
        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            return function(*args, **kwargs)
        finally:
            torch.set_num_threads(threads)

    return wrapper


@_on_one_thread
@torch.inference_mode()  # no autograd bookkeeping at all: what leaves this function is numpy
def run_episodes(
    env: TeamEnv,
    agent: AgentNetwork | None,
    seeds: list[int],
    epsilon: float,
    rng: np.random.Generator,
) -> RolloutResult:
    """Play one episode per world; `agent=None` plays uniformly random available actions (pretraining data)."""
    spec = env.spec
    worlds = env.num_worlds
    episodes = EpisodeArrays.empty(spec, worlds)
    env.reset(seeds)
    device = next(agent.parameters()).device if agent is not None else torch.device("cpu")
    hidden = agent.initial_hidden(worlds) if agent is not None else None
    last_action = {t.name: torch.zeros(worlds, 1, t.n_agents, t.n_actions, device=device) for t in spec.types}
    done = np.zeros(worlds, np.bool_)
    returns = np.zeros(worlds, np.float32)
    invalid = 0
    step = 0
    for step in range(spec.episode_limit):
        obs, avail, state = env.observations(), env.action_masks(), env.state()
        _record(episodes, step, obs, avail, state)
        q_values: dict[str, torch.Tensor] = {}
        if agent is not None and hidden is not None:
            obs_t = {k: torch.from_numpy(v).unsqueeze(1).to(device) for k, v in obs.items()}
            q_step, hidden = agent(obs_t, last_action, hidden)
            q_values = {k: v[:, 0].cpu() for k, v in q_step.items()}
        actions = {t.name: select_actions(q_values.get(t.name), avail[t.name], epsilon, rng) for t in spec.types}
        out = env.step(actions)
        playing = ~done
        for name, a in actions.items():
            episodes.actions[name][:, step] = a
        episodes.reward[:, step] = np.where(playing, out.reward, 0.0)
        episodes.terminated[:, step] = out.terminated & playing
        episodes.filled[:, step] = playing
        episodes.won |= out.won & playing
        returns += np.where(playing, out.reward, 0.0).astype(np.float32)
        invalid += int(out.invalid_actions[playing].sum())
        done |= out.terminated | out.truncated
        last_action = {
            t.name: F.one_hot(torch.from_numpy(actions[t.name]).to(device), t.n_actions).float().unsqueeze(1)
            for t in spec.types
        }
        if done.all():
            break
    _record(episodes, step + 1, env.observations(), env.action_masks(), env.state())
    return RolloutResult(episodes, returns, episodes.won.copy(), episodes.lengths, invalid)


def _record(
    episodes: EpisodeArrays,
    step: int,
    obs: dict[str, npt.NDArray[np.float32]],
    avail: dict[str, npt.NDArray[np.bool_]],
    state: npt.NDArray[np.float32],
) -> None:
    for name in episodes.obs:
        episodes.obs[name][:, step] = obs[name]
        episodes.avail[name][:, step] = avail[name]
    episodes.state[:, step] = state
