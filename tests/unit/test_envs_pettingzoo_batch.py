"""PettingZoo ParallelEnvs behind the TeamEnv contract, on mpe2 and on a small env whose agents die."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import pytest
from gymnasium import spaces
from pettingzoo import ParallelEnv

from sim_node.core import SkirmishCore
from stsr_train.envs import EnvAdapterError, PettingZooBatch, make_env

WORLD_COMM = "mpe2.simple_world_comm_v3:parallel_env"


def _random(masks: dict[str, np.ndarray], rng: np.random.Generator) -> dict[str, np.ndarray]:
    return {k: np.argmax(np.where(m, rng.random(m.shape), -1.0), -1) for k, m in masks.items()}


def test_world_comm_has_three_types_of_different_sizes_and_matches_a_single_env() -> None:
    batch = PettingZooBatch(WORLD_COMM, kwargs={"max_cycles": 10}, num_worlds=3)
    spec = batch.spec
    assert spec.agent_types() == {
        "leadadversary": ["leadadversary_0"],
        "adversary": ["adversary_0", "adversary_1", "adversary_2"],
        "agent": ["agent_0", "agent_1"],
    }
    assert [(t.obs_size, t.n_actions) for t in spec.types] == [(34, 20), (34, 5), (28, 5)]
    assert spec.episode_limit == 10
    assert spec.state_size == 192
    batch.reset([1, 2, 3])
    from mpe2 import simple_world_comm_v3

    single = simple_world_comm_v3.parallel_env(max_cycles=10)
    obs, _ = single.reset(seed=2)
    np.testing.assert_array_equal(batch.observations()["agent"][1, 1], obs["agent_1"])
    rng = np.random.default_rng(0)
    steps = 0
    while True:
        out = batch.step(_random(batch.action_masks(), rng))
        steps += 1
        assert batch.state().shape == (3, 192)
        if (out.terminated | out.truncated).all():
            break
    assert steps == 10
    assert out.truncated.all()
    assert not out.won.any()


def test_speaker_listener_types_from_prefix_and_concatenated_state_where_needed() -> None:
    env = make_env("mpe2.simple_speaker_listener_v4:parallel_env", 2, {"max_cycles": 5})
    assert isinstance(env, PettingZooBatch)
    assert env.spec.type_names == ("speaker", "listener")
    env.reset([0, 1])
    out = env.step({"speaker": np.zeros((2, 1), dtype=np.int64), "listener": np.zeros((2, 1), dtype=np.int64)})
    assert out.reward.shape == (2,)


def test_make_env_gives_the_skirmish_core_for_scenario_names() -> None:
    assert isinstance(make_env("1s1z_vs_1z", 2), SkirmishCore)
    with pytest.raises(EnvAdapterError, match="'nope' is not a skirmish scenario"):
        make_env("nope", 1)


class _Dwindling(ParallelEnv[str, np.ndarray, int]):  # type: ignore[misc]
    """robot_0 leaves after step 1; masks from infos; team ends after 3 steps; robot_1 'wins'."""

    metadata: ClassVar[dict[str, str]] = {"name": "dwindling"}

    def __init__(self, typed: bool = True) -> None:
        self.possible_agents = ["robot_0", "robot_1"] if typed else ["alice", "bob"]
        self.agents: list[str] = []
        self.t = 0
        self.seen: list[dict[str, int]] = []

    def observation_space(self, agent: str) -> spaces.Box:
        return spaces.Box(-10, 10, (2,), np.float32)

    def action_space(self, agent: str) -> spaces.Discrete:
        return spaces.Discrete(3)

    def reset(self, seed: int | None = None, options: Any = None) -> tuple[dict[str, Any], dict[str, Any]]:
        self.agents, self.t = list(self.possible_agents), 0
        return self._obs(), self._infos()

    def _obs(self) -> dict[str, np.ndarray]:
        return {a: np.full(2, self.t + i, dtype=np.float32) for i, a in enumerate(self.agents)}

    def _infos(self) -> dict[str, Any]:
        return {a: {"action_mask": np.array([1, 0, 1], dtype=np.int8), "won": self.t == 3} for a in self.agents}

    def step(self, actions: dict[str, int]) -> tuple[Any, ...]:
        self.seen.append(dict(actions))
        self.t += 1
        done = self.t == 3
        rewards = dict.fromkeys(self.agents, 1.0)
        terminations = {a: done or (a == self.agents[0] and self.t == 1 and len(self.agents) == 2) for a in self.agents}
        truncations = dict.fromkeys(self.agents, False)
        observations, infos = self._obs(), self._infos()
        self.agents = [a for a in self.agents if not terminations[a]]
        return observations, rewards, terminations, truncations, infos


def _dwindling(typed: bool = True) -> _Dwindling:
    return _Dwindling(typed)


def test_agents_that_leave_get_zero_obs_only_noop_and_their_actions_are_ignored() -> None:
    batch = PettingZooBatch(f"{__name__}:_dwindling", num_worlds=1, episode_limit=3, reward="sum")
    batch.reset([0])
    assert batch.action_masks()["robot"][0].tolist() == [[True, False, True]] * 2
    out = batch.step({"robot": np.array([[2, 1]])})
    assert out.invalid_actions.tolist() == [1]  # robot_1's action 1 is masked -> first valid action (0)
    assert batch.envs[0].seen[-1] == {"robot_0": 2, "robot_1": 0}
    assert out.reward.tolist() == [2.0]  # reward="sum": both agents' 1.0
    masks, obs = batch.action_masks()["robot"][0], batch.observations()["robot"][0]
    assert masks[0].tolist() == [True, False, False]
    assert not obs[0].any()
    batch.step({"robot": np.array([[2, 2]])})
    assert "robot_0" not in batch.envs[0].seen[-1]
    out = batch.step({"robot": np.array([[0, 2]])})
    assert out.terminated.tolist() == [True]
    assert out.won.tolist() == [True]
    assert batch.state().shape == (1, 4)  # no state(): concatenated observations


def test_agents_without_a_type_prefix_need_a_mapping() -> None:
    with pytest.raises(EnvAdapterError, match=r"agents \['alice', 'bob'\] have no type prefix .*give agent_types="):
        PettingZooBatch(f"{__name__}:_dwindling", kwargs={"typed": False}, episode_limit=3)
    batch = PettingZooBatch(
        f"{__name__}:_dwindling", kwargs={"typed": False}, episode_limit=3, agent_types={"robot": ["alice", "bob"]}
    )
    assert batch.spec.agent_types() == {"robot": ["alice", "bob"]}


def test_strict_mode_and_bad_factory_paths() -> None:
    batch = PettingZooBatch(f"{__name__}:_dwindling", episode_limit=3, strict=True)
    batch.reset([0])
    with pytest.raises(EnvAdapterError, match=r"agent 'robot_1' chose action 1, which its mask forbids"):
        batch.step({"robot": np.array([[0, 1]])})
    with pytest.raises(EnvAdapterError, match=r"must look like 'package.module:factory'"):
        PettingZooBatch("nocolon")
    with pytest.raises(EnvAdapterError, match=r"cannot import 'nothing' from 'mpe2'"):
        PettingZooBatch("mpe2:nothing")


class _Typed(_Dwindling):
    """Agents named alike (ally_0, ally_1) whose reset infos say their unit type, with individual rewards."""

    def __init__(self) -> None:
        super().__init__()
        self.possible_agents = ["ally_0", "ally_1", "ally_2"]

    def _infos(self) -> dict[str, Any]:
        kinds = {"ally_0": "stalker", "ally_1": "zealot", "ally_2": "zealot"}
        return {a: {"unit_type": kinds[a]} for a in self.agents}

    def step(self, actions: dict[str, int]) -> tuple[Any, ...]:
        observations, rewards, *rest = super().step(actions)
        return (observations, {a: float(i) for i, a in enumerate(rewards)}, *rest)


def _typed() -> _Typed:
    return _Typed()


def test_types_come_from_the_env_infos_before_name_prefixes(caplog: pytest.LogCaptureFixture) -> None:
    batch = PettingZooBatch(f"{__name__}:_typed", num_worlds=1, episode_limit=3)
    assert batch.spec.agent_types() == {"stalker": ["ally_0"], "zealot": ["ally_1", "ally_2"]}
    batch.reset([0])
    out = batch.step({"stalker": np.array([[0]]), "zealot": np.array([[0, 0]])})
    assert out.reward.tolist() == [0.0 + 1.0 + 2.0]  # individual rewards differ: 'auto' sums them
    assert "differ (individual rewards)" in caplog.text


def test_a_shared_team_reward_counts_once_and_one_type_warns(caplog: pytest.LogCaptureFixture) -> None:
    with pytest.warns(UserWarning, match=r"every agent .* is of one type 'robot', so the team is trained as homog"):
        batch = PettingZooBatch(f"{__name__}:_dwindling", num_worlds=1, episode_limit=3)
    batch.reset([0])
    assert batch.step({"robot": np.array([[0, 0]])}).reward.tolist() == [1.0]  # not 2.0: one team reward
    assert "are equal (a shared team reward)" in caplog.text
    with pytest.raises(EnvAdapterError, match=r"reward='total' must be one of .*--env-kwargs"):
        PettingZooBatch(f"{__name__}:_dwindling", reward="total")


def test_a_missing_episode_length_names_the_flag_that_carries_it() -> None:
    with pytest.raises(EnvAdapterError, match=r"give it with --env-kwargs '\{\"episode_limit\": N\}'"):
        PettingZooBatch(f"{__name__}:_dwindling")


def _worlds(num_worlds: int) -> list[_Typed]:
    shared = _Typed()  # what an expensive env would share: here, the same spaces object
    worlds = [_Typed() for _ in range(num_worlds)]
    for world in worlds:
        world.observation_space = shared.observation_space  # type: ignore[method-assign]
    return worlds


def _worlds_short(num_worlds: int) -> list[_Typed]:
    return _worlds(num_worlds - 1)


def _native(num_worlds: int) -> PettingZooBatch:
    return PettingZooBatch(f"{__name__}:_typed", num_worlds=num_worlds, episode_limit=3)


def test_a_factory_can_build_all_worlds_at_once_or_be_a_batched_team_env() -> None:
    batch = make_env(f"{__name__}:_worlds", 3, {"builds": "worlds", "episode_limit": 3})
    assert isinstance(batch, PettingZooBatch)
    assert len(batch.envs) == 3
    assert len({id(env) for env in batch.envs}) == 3
    native = make_env(f"{__name__}:_native", 2, {"builds": "team_env"})
    assert isinstance(native, PettingZooBatch)
    assert native.num_worlds == 2
    with pytest.raises(EnvAdapterError, match=r"builds='worlds' is called as factory\(num_worlds=B, \*\*kwargs\)"):
        make_env(f"{__name__}:_typed", 2, {"builds": "worlds", "episode_limit": 3})
    with pytest.raises(EnvAdapterError, match=r"builds='worlds' must return a sequence of num_worlds=3"):
        make_env(f"{__name__}:_worlds_short", 3, {"builds": "worlds", "episode_limit": 3})


def test_mpe_state_is_the_concatenated_observations_without_calling_env_state() -> None:
    batch = make_env("mpe2.simple_world_comm_v3:parallel_env", 1, {"max_cycles": 5})
    assert isinstance(batch, PettingZooBatch)
    assert not batch._state_from_env  # auto: state() equals the observations concatenated at reset
    batch.reset([3])
    actions = {t.name: np.zeros((1, t.n_agents), dtype=np.int64) for t in batch.spec.types}
    batch.step(actions)
    expected = np.asarray(batch.envs[0].state(), dtype=np.float32)
    np.testing.assert_allclose(batch.state()[0], expected, atol=1e-6)
    forced = make_env("mpe2.simple_world_comm_v3:parallel_env", 1, {"max_cycles": 5, "state": "env"})
    assert isinstance(forced, PettingZooBatch)
    assert forced._state_from_env
