"""Episode buffer and batched rollout: per-type arrays, filled/terminated/truncated bookkeeping."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import torch

from stsr_train.config import NetworkConfig
from stsr_train.method.networks import AgentNetwork
from stsr_train.method.replay_buffer import EpisodeArrays, EpisodeBatch, EpisodeBuffer
from stsr_train.running.rollout import run_episodes, select_actions
from tests.helpers.toy_env import ToyTeamEnv


def _rollout(worlds: int = 6, seed: int = 0) -> EpisodeArrays:
    env = ToyTeamEnv(worlds, episode_limit=6, win_streak=1)
    return run_episodes(env, None, list(range(seed, seed + worlds)), 1.0, np.random.default_rng(seed)).episodes


def test_arrays_are_per_type_without_padding() -> None:
    episodes = _rollout()
    assert episodes.obs["scout"].shape == (6, 7, 2, 5)
    assert episodes.obs["medic"].shape == (6, 7, 1, 4)
    assert episodes.avail["medic"].shape == (6, 7, 1, 3)
    assert episodes.actions["scout"].shape == (6, 6, 2)


def test_filled_terminated_and_truncated_bookkeeping() -> None:
    episodes = _rollout(worlds=32)
    lengths = episodes.filled.sum(axis=1)
    for e in range(32):
        n = lengths[e]
        assert episodes.filled[e, :n].all()
        assert not episodes.filled[e, n:].any()
        assert episodes.terminated[e].sum() == int(episodes.won[e])  # toy: terminated only by a win
        if episodes.won[e]:
            assert episodes.terminated[e, n - 1]
        else:
            assert n == 6  # truncated at the limit: no terminated flag, so the learner bootstraps
    assert episodes.won.any()
    assert not episodes.won.all()


def test_actions_respect_masks() -> None:
    rng = np.random.default_rng(1)
    avail = np.zeros((50, 3, 5), np.bool_)
    avail[:, :, 2] = True
    avail[:, 0, 4] = True
    actions = select_actions(None, avail, 1.0, rng)
    assert set(np.unique(actions[:, 1:])) == {2}
    assert set(np.unique(actions[:, 0])) == {2, 4}


def test_ring_buffer_overwrites_oldest_and_samples_cut_batches() -> None:
    env_spec = ToyTeamEnv(1, episode_limit=6).spec
    buffer = EpisodeBuffer(env_spec, capacity=10)
    first, second = _rollout(6, seed=0), _rollout(6, seed=100)
    buffer.insert(first)
    buffer.insert(second)
    assert len(buffer) == 10
    # slots 0..1 now hold the last two episodes of the second insert
    kept = buffer.batch_of([0, 1])
    for row, length in enumerate(second.lengths[4:]):
        np.testing.assert_array_equal(
            kept.obs["scout"][row, : length + 1].numpy(), second.obs["scout"][4 + row, : length + 1]
        )
    batch = buffer.sample(4, np.random.default_rng(0))
    assert batch.batch_size == 4
    assert batch.obs["scout"].shape[1] == batch.max_steps + 1
    with pytest.raises(ValueError, match="fewer than batch_size=11"):
        buffer.sample(11, np.random.default_rng(0))


def test_batch_is_cut_to_longest_episode() -> None:
    episodes = _rollout(worlds=8)
    batch = EpisodeBatch.from_arrays(episodes)
    assert batch.max_steps == int(episodes.filled.sum(axis=1).max())


def test_a_rollout_runs_on_one_thread_and_restores_the_update_threads() -> None:
    env = ToyTeamEnv(4, episode_limit=6)
    agent = AgentNetwork(env.spec, "type", True, NetworkConfig())
    seen: list[int] = []
    forward = agent.forward

    def spy(*args: Any, **kwargs: Any) -> Any:
        seen.append(torch.get_num_threads())
        return forward(*args, **kwargs)

    agent.forward = spy  # type: ignore[method-assign]
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        run_episodes(env, agent, [0, 1, 2, 3], 0.5, np.random.default_rng(0))
        assert set(seen) == {1}
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)


def test_a_replay_snapshot_restores_the_buffer_exactly() -> None:
    env = ToyTeamEnv(8, episode_limit=6)
    buffer = EpisodeBuffer(env.spec, 20)
    rng = np.random.default_rng(0)
    for k in range(3):  # 24 episodes into 20 slots: wrapped, next slot 4
        buffer.insert(run_episodes(env, None, list(range(8 * k, 8 * k + 8)), 1.0, rng).episodes)
    restored = EpisodeBuffer(env.spec, 20)
    restored.load_state_tensors(buffer.state_tensors())
    a, b = buffer.sample(10, np.random.default_rng(5)), restored.sample(10, np.random.default_rng(5))
    for name in a.obs:
        assert torch.equal(a.obs[name], b.obs[name])
        assert torch.equal(a.actions[name], b.actions[name])
        assert torch.equal(a.avail[name], b.avail[name])
    assert torch.equal(a.reward, b.reward)
    assert torch.equal(a.filled, b.filled)
    assert torch.equal(a.terminated, b.terminated)
    assert torch.equal(a.state, b.state)
    assert (len(restored), restored._next) == (20, 4)
    with pytest.raises(ValueError, match=r"replay snapshot has capacity 20, this buffer 30"):
        EpisodeBuffer(env.spec, 30).load_state_tensors(buffer.state_tensors())
    partial = {k: v for k, v in buffer.state_tensors().items() if k != "reward"}
    with pytest.raises(ValueError, match=r"replay snapshot lacks \['reward'\]"):
        EpisodeBuffer(env.spec, 20).load_state_tensors(partial)
