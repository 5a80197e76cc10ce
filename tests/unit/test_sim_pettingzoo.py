"""The PettingZoo face over one world."""

from __future__ import annotations

import numpy as np
from pettingzoo.test import parallel_api_test

import sim_node
from sim_node.core import SkirmishCore
from sim_node.heuristic import HeuristicPolicy


def test_passes_pettingzoo_parallel_api_test() -> None:
    parallel_api_test(sim_node.parallel_env(scenario="MMM2"), num_cycles=200)


def test_infos_spaces_state_and_sparse_win() -> None:
    env = sim_node.parallel_env(scenario="1s1z_vs_1z")
    obs, infos = env.reset(seed=3)
    assert env.observation_space("stalker_0") is env.observation_space("stalker_0")
    assert env.observation_space("stalker_0").shape != env.observation_space("zealot_0").shape
    assert infos["zealot_0"]["agent_type"] == "zealot"
    assert infos["stalker_0"]["action_mask"].shape == (env.action_space("stalker_0").n,)
    assert env.state().shape == (env.spec.state_size,)
    policy = HeuristicPolicy(env.core.layouts)
    won = False
    while env.agents:
        masks = {
            t.name: np.stack([infos[a]["action_mask"].astype(bool) for a in t.agent_names])[None]
            for t in env.spec.types
        }
        batched = {t.name: np.stack([obs[a] for a in t.agent_names])[None] for t in env.spec.types}
        actions = policy(batched, masks)
        flat = {a: int(actions[t.name][0, i]) for t in env.spec.types for i, a in enumerate(t.agent_names)}
        obs, _rewards, _terminations, _truncations, infos = env.step(flat)
        won = infos["stalker_0"]["won"]
    assert won


def test_single_env_equals_core_world_with_the_same_seed() -> None:
    env = sim_node.parallel_env(scenario="2s3z")
    obs, _ = env.reset(seed=11)
    core = SkirmishCore("2s3z", 2)
    core.reset([4, 11])
    np.testing.assert_array_equal(env.state(), core.state()[1])
    np.testing.assert_array_equal(obs["zealot_2"], core.observations()["zealot"][1, 2])
