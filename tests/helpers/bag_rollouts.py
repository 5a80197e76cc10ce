"""Simulator rollouts written as team bags, message for message what the ROS simulator node publishes.

Per step: every robot's observation (step t, carrying the reward and done flags of the step that led to it), then every
robot's action for step t; the episode ends with the final observations (nothing owed) and one ``EpisodeStatus``.
Timestamps advance by ``step_period_s`` per step, as a recording at that rate would show them. No ROS runs here: this
is how tests and benchmarks get bags quickly, and how offline rollouts become data for ``retrain-model``.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np
import numpy.typing as npt

from sim_node.core import SkirmishCore
from sim_node.scenarios import Scenario, load_scenario
from stsr_ros.bags.writer import TeamBagWriter

__all__ = ["Policy", "random_policy", "write_rollout_bag"]

Policy = Callable[
    [Mapping[str, npt.NDArray[np.float32]], Mapping[str, npt.NDArray[np.bool_]]], dict[str, npt.NDArray[np.int64]]
]
"""(observations, masks) of one world, type -> (1, n_agents, ...) -> actions, type -> int64 (1, n_agents)."""


def random_policy(seed: int) -> Policy:
    """Uniformly random among each agent's allowed actions."""
    rng = np.random.default_rng(seed)

    def act(
        _: Mapping[str, npt.NDArray[np.float32]], masks: Mapping[str, npt.NDArray[np.bool_]]
    ) -> dict[str, npt.NDArray[np.int64]]:
        actions = {}
        for name, mask in masks.items():
            scores = rng.random(mask.shape) * mask
            actions[name] = np.argmax(scores, axis=-1).astype(np.int64)
        return actions

    return act


def write_rollout_bag(
    path: Path | str,
    scenario: Scenario | str | Path,
    *,
    episodes: int,
    seed: int = 0,
    policy: Policy | None = None,
    storage: str = "mcap",
    step_period_s: float = 0.05,
    scenario_label: str | None = None,
    start_time_ns: int = 1_700_000_000 * 10**9,
) -> int:
    """Roll ``episodes`` episodes of ``scenario`` (seeds ``seed``, ``seed + 1``, ...) into a new bag; returns steps.

    ``scenario_label`` is the name written in ``EpisodeStatus.scenario`` (the simulator node writes the name it was
    started with); it defaults to the scenario's own name.
    """
    loaded = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    core = SkirmishCore(loaded, num_worlds=1)
    spec = core.spec
    act = policy or random_policy(seed)
    period_ns = int(step_period_s * 1e9)
    time_ns = start_time_ns
    total_steps = 0
    with TeamBagWriter(path, spec, scenario_label or loaded.name, storage=storage) as writer:
        for episode in range(episodes):
            core.reset([seed + episode])
            step, reward, terminated, truncated, won, episode_return = 0, 0.0, False, False, False, 0.0
            while True:
                observations, masks = core.observations(), core.action_masks()
                for agent_type in spec.types:
                    for index, agent in enumerate(agent_type.agent_names):
                        writer.observation(
                            time_ns,
                            agent,
                            episode_id=episode,
                            step=step,
                            observation=observations[agent_type.name][0, index],
                            action_mask=masks[agent_type.name][0, index],
                            reward=reward,
                            terminated=terminated,
                            truncated=truncated,
                        )
                if terminated or truncated:
                    break
                actions = act(observations, masks)
                for agent_type in spec.types:
                    for index, agent in enumerate(agent_type.agent_names):
                        writer.action(
                            time_ns + period_ns // 10,
                            agent,
                            episode_id=episode,
                            step=step,
                            action=int(actions[agent_type.name][0, index]),
                        )
                out = core.step(actions)
                reward = float(out.reward[0])
                terminated, truncated, won = bool(out.terminated[0]), bool(out.truncated[0]), bool(out.won[0])
                episode_return += reward
                step += 1
                total_steps += 1
                time_ns += period_ns
            writer.episode(
                time_ns + period_ns // 5,
                episode_id=episode,
                length=step,
                won=won,
                episode_return=episode_return,
                missing_actions=0,
                done=True,
            )
            time_ns += period_ns
    return total_steps
