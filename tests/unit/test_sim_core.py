"""The batched skirmish core: contract shapes, determinism, batch == single, invalid actions, game rules."""

from __future__ import annotations

import numpy as np
import pytest

from sim_node.core import SkirmishCore
from sim_node.errors import InvalidActionError, SimError
from sim_node.heuristic import HeuristicPolicy, RandomPolicy
from sim_node.scenarios import available_scenarios


def _run(core: SkirmishCore, policy: RandomPolicy | HeuristicPolicy, steps: int) -> list[dict[str, np.ndarray]]:
    frames = []
    for _ in range(steps):
        obs, masks = core.observations(), core.action_masks()
        frames.append({"state": core.state(), **obs})
        core.step(policy(obs, masks))
    return frames


@pytest.mark.parametrize("name", available_scenarios())
def test_every_scenario_steps_with_contract_shapes(name: str) -> None:
    core = SkirmishCore(name, 3)
    core.reset([0, 1, 2])
    spec = core.spec
    obs, masks = core.observations(), core.action_masks()
    assert set(obs) == set(masks) == set(spec.type_names)
    for t in spec.types:
        assert obs[t.name].shape == (3, t.n_agents, t.obs_size)
        assert obs[t.name].dtype == np.float32
        assert masks[t.name].shape == (3, t.n_agents, t.n_actions)
        assert masks[t.name].dtype == np.bool_
        assert t.agent_names[0] == f"{t.name}_0"
        assert t.action_names[:6] == ("no_op", "stop", "north", "south", "east", "west")
    assert core.state().shape == (3, spec.state_size)
    out = core.step(RandomPolicy(0)(obs, masks))
    assert out.reward.shape == (3,)
    assert out.reward.dtype == np.float32
    assert out.invalid_actions.tolist() == [0, 0, 0]


def test_same_seed_same_trajectory_and_batch_world_equals_single_world() -> None:
    batch = SkirmishCore("MMM2", 4)
    batch.reset([5, 6, 7, 8])
    trajectory = _run(batch, HeuristicPolicy(batch.layouts), 40)
    single = SkirmishCore("MMM2", 1)
    single.reset([7])
    alone = _run(single, HeuristicPolicy(single.layouts), 40)
    for with_others, by_itself in zip(trajectory, alone, strict=True):
        for key in by_itself:
            np.testing.assert_array_equal(with_others[key][2], by_itself[key][0])
    again = SkirmishCore("MMM2", 4)
    again.reset([5, 6, 7, 8])
    for first, second in zip(trajectory, _run(again, HeuristicPolicy(again.layouts), 40), strict=True):
        for key in first:
            np.testing.assert_array_equal(first[key], second[key])
    assert not np.array_equal(trajectory[0]["state"][0], trajectory[0]["state"][1])  # seeds differ -> spawns differ


def test_done_worlds_stay_frozen_until_reset() -> None:
    core = SkirmishCore("1s1z_vs_1z", 8)
    core.reset(list(range(8)))
    policy = HeuristicPolicy(core.layouts)
    while not core.done.any():
        core.step(policy(core.observations(), core.action_masks()))
    done = np.flatnonzero(core.done)[0]
    frozen_obs = {k: v[done].copy() for k, v in core.observations().items()}
    frozen_state = core.state()[done].copy()
    out = core.step(policy(core.observations(), core.action_masks()))
    assert out.reward[done] == 0.0
    assert not out.extras["stepped"][done]
    assert out.terminated[done] or out.truncated[done]
    for name, mask in core.action_masks().items():
        assert mask[done, :, 0].all()
        assert not mask[done, :, 1:].any()
        np.testing.assert_array_equal(core.observations()[name][done], frozen_obs[name])
    np.testing.assert_array_equal(core.state()[done], frozen_state)
    core.reset([99], worlds=[int(done)])
    assert not core.done[done]


def test_a_truncated_world_ignores_every_action_and_its_opponents_stand_still() -> None:
    core = SkirmishCore("3s5z", 2)
    core.reset([0, 1])
    core.t[:] = core.spec.episode_limit - 1
    out = core.step(RandomPolicy(0)(core.observations(), core.action_masks()))
    assert out.truncated.all()
    assert not out.terminated.any()
    frozen = core.positions.copy(), core.health.copy(), core.cooldown.copy()
    moves = {t.name: np.full((2, t.n_agents), 4, dtype=np.int64) for t in core.spec.types}
    out = core.step(moves)
    assert out.invalid_actions.tolist() == [0, 0]  # actions in done worlds are not checked, only ignored
    for before, after in zip(frozen, (core.positions, core.health, core.cooldown), strict=True):
        np.testing.assert_array_equal(before, after)
    assert core.t.tolist() == [core.spec.episode_limit] * 2


def test_heuristic_wins_and_shaped_return_is_about_twenty_on_a_win() -> None:
    core = SkirmishCore("1s1z_vs_1z", 16)
    core.reset(list(range(16)))
    policy = HeuristicPolicy(core.layouts)
    total = np.zeros(16)
    while not core.done.all():
        total += core.step(policy(core.observations(), core.action_masks())).reward
    assert core.won.all()
    np.testing.assert_allclose(total, 20.0, atol=1e-3)  # all damage + the kill + the win bonus, nothing else


def test_random_policy_does_not_win_a_hard_map() -> None:
    core = SkirmishCore("3s5z_vs_3s6z", 32)
    core.reset(list(range(32)))
    policy = RandomPolicy(1)
    while not core.done.all():
        core.step(policy(core.observations(), core.action_masks()))
    assert not core.won.any()
    assert core.terminated.all() or core.truncated.any()


def test_invalid_action_is_stop_and_counted_when_not_strict() -> None:
    core = SkirmishCore("1s1z_vs_1z", 2)
    core.reset([0, 1])
    core.positions[:, :2] = [[2, 2], [2, 6]]  # apart, so soft collision does not move them
    core._refresh()
    before = core.positions.copy()
    out = core.step({"stalker": np.array([[0], [99]]), "zealot": np.array([[1], [1]])})
    assert out.invalid_actions.tolist() == [1, 1]
    np.testing.assert_allclose(core.positions[:, :2], before[:, :2])  # both treated as stop


@pytest.mark.parametrize(
    ("action", "message"),
    [
        (99, r"agent 'stalker_0' chose action 99, out of range \[0, 11\)"),
        (0, r"agent 'stalker_0' chose action 0 \('no_op'\) but the agent is alive"),
        (6, r"agent 'stalker_0' chose action 6 \('attack_0'\): target slot 0 is not attackable"),
    ],
)
def test_strict_mode_names_agent_action_and_rule(action: int, message: str) -> None:
    core = SkirmishCore("1s1z_vs_1z", 1, strict=True)
    core.reset([0])
    with pytest.raises(InvalidActionError, match=message):
        core.step({"stalker": np.array([[action]]), "zealot": np.array([[1]])})


def test_bad_calls_raise_package_errors() -> None:
    core = SkirmishCore("1s1z_vs_1z", 2)
    with pytest.raises(SimError, match="has not been reset"):
        core.observations()
    with pytest.raises(SimError, match="got 1 seeds for 2 worlds"):
        core.reset([0])
    core.reset([0, 1])
    with pytest.raises(InvalidActionError, match=r"actions lack types \['zealot'\]"):
        core.step({"stalker": np.ones((2, 1), dtype=np.int64)})
    with pytest.raises(InvalidActionError, match=r"actions\['zealot'\] has shape \(1,\)"):
        core.step({"stalker": np.ones((2, 1), dtype=np.int64), "zealot": np.ones(1, dtype=np.int64)})


def _two_units(core: SkirmishCore, ally_xy: tuple[float, float], enemy_xy: tuple[float, float]) -> None:
    core.reset([0])
    core.positions[0, 0] = ally_xy
    core.positions[0, -1] = enemy_xy
    core._refresh()


def test_targets_are_masked_by_range_and_sorted_by_distance() -> None:
    core = SkirmishCore("3s_vs_5z", 1)
    core.reset([0])
    A = core.units.n_allies
    core.positions[0, :A] = [[5, 16], [5, 14], [5, 18]]
    core.positions[0, A:] = [[20, 16], [13, 16], [11.5, 16], [30, 30], [5, 2]]
    core._refresh()
    mask = core.action_masks()["stalker"][0, 0]
    # stalker_0 at (5,16): nearest visible enemies are at 6.5 (edge 5.375 <= range 6) then 8 (edge 6.875, too far)
    assert mask[6]
    assert not mask[7]
    obs = core.observations()["stalker"][0, 0]
    layout = core.layouts[0]
    enemy0 = layout.own_size + layout.k_allies * layout.ally_slot_size
    slot = obs[enemy0 : enemy0 + layout.enemy_slot_size]
    assert slot[0] == 1.0
    assert slot[-1] == 1.0
    np.testing.assert_allclose(slot[1:4], [6.5 / 10, 6.5 / 10, 0.0], rtol=1e-6)
    assert not mask[8:].any()  # the two far enemies are outside sight 10


def test_shields_absorb_damage_first_and_regenerate_after_the_delay() -> None:
    core = SkirmishCore("1s1z_vs_1z", 1)
    core.reset([0])
    core.shield[0, 0] = 10.0
    core.health[0, 0] = 80.0
    zealot_hit = core.units.damage[-1, 0]  # enemy zealot on the stalker
    core.positions[0, 0] = [8, 8]
    core.positions[0, 1] = [2, 14]
    core.positions[0, -1] = [8, 9.2]
    core._refresh()
    core.step({"stalker": np.array([[1]]), "zealot": np.array([[1]])})
    assert core.shield[0, 0] == 0.0
    assert core.health[0, 0] == pytest.approx(80.0 - (zealot_hit - 10.0))
    core.positions[0, -1] = [15, 15]
    core.positions[0, 0] = [1, 1]
    core._refresh()
    steps_until_regen = int(np.ceil(core.scenario.shield_regen_delay / core.scenario.step_seconds)) + 1
    for _ in range(steps_until_regen):
        mask = core.action_masks()
        core.step({"stalker": np.array([[1]]), "zealot": np.where(mask["zealot"][..., 0], 0, 1)})
    assert core.shield[0, 0] > 0.0


def test_healer_heals_a_hurt_ally_and_cannot_attack() -> None:
    core = SkirmishCore("MMM2", 1)
    core.reset([0])
    spec = core.spec
    assert all(name.startswith("heal_") for name in spec["medivac"].action_names[6:])
    marine = core.layouts[2].start
    core.health[0, marine] = 20.0
    core.positions[0, 0] = [9, 16]
    core.positions[0, marine] = [10, 16]
    core._refresh()
    mask = core.action_masks()["medivac"][0, 0]
    assert mask[6]
    actions = {t.name: np.where(core.action_masks()[t.name][..., 0], 0, 1) for t in spec.types}
    actions["medivac"] = np.array([[6]])
    core.step(actions)
    assert core.health[0, marine] == pytest.approx(20.0 + 12.6 * core.scenario.step_seconds)


def test_baneling_explodes_and_splashes_every_enemy_around() -> None:
    core = SkirmishCore("bane_vs_bane", 1)
    core.reset([0])
    A, U = core.units.n_allies, core.units.n_units
    far = np.stack([np.linspace(1, 31, A), np.full(A, 1.0)], axis=1)
    core.positions[0, :A] = far
    bane = core.layouts[1].start
    core.positions[0, bane] = [16, 16]
    core.positions[0, A:] = np.stack([np.linspace(1, 31, U - A), np.full(U - A, 31.0)], axis=1)
    core.positions[0, A : A + 3] = [[16.5, 16.5], [16.9, 15.5], [15.2, 16.3]]
    core._refresh()
    core.alive[0, A + 3 :] = True
    actions = {t.name: np.where(core.action_masks()[t.name][..., 0], 0, 1) for t in core.spec.types}
    assert core.action_masks()["baneling"][0, 0, 6]
    actions["baneling"][0, 0] = 6
    core.step(actions)
    assert not core.alive[0, bane]
    assert not core.alive[0, A : A + 3].any()  # 16 + 19 vs light = 35 >= zergling health 35


def test_moves_off_the_map_are_masked() -> None:
    core = SkirmishCore("1s1z_vs_1z", 1)
    core.reset([0])
    core.positions[0, 0] = [0.7, 15.5]
    core._refresh()
    mask = core.action_masks()["stalker"][0, 0]
    assert not mask[2]
    assert mask[3]
    assert mask[4]
    assert not mask[5]
