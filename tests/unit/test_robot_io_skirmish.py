"""The robot's skirmish observation (stsr_ros.robot_io.skirmish) equals the simulator's, bit for bit.

The provider runs the contract's rule kernels uncompiled on one agent's unit states; the core runs them compiled over
a batch. Over random play of scenarios with one, two and three types (healers, shields, splash), every alive agent's
observation and action mask built from the core's unit arrays must equal the core's own at every step.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from sim_node.__main__ import main as sim_main
from sim_node.core import SkirmishCore, describe_world
from stsr_ros.contract.observation import WorldDescription
from stsr_ros.robot_io.skirmish import SkirmishObservation, UnitStates


@pytest.mark.parametrize("scenario", ["1c3s5z", "MMM2", "2s3z", "3s_vs_5z", "6h_vs_8z", "1s1z_vs_1z"])
def test_the_provider_rules_equal_the_core_at_every_step(scenario: str) -> None:
    core = SkirmishCore(scenario, 2)
    world = WorldDescription.from_dict(json.loads(json.dumps(describe_world(core.scenario).to_dict())))
    builders = {agent: SkirmishObservation(world, agent) for agent in core.spec.agent_names}
    rng = np.random.default_rng(7)
    core.reset([11, 12])
    compared = targets = 0
    for step in range(80):
        observations, masks = core.observations(), core.action_masks()
        for b in range(2):
            if core.done[b]:
                continue
            states = UnitStates(core.positions[b], core.alive[b], core.health[b], core.shield[b], core.cooldown[b])
            for agent_type in core.spec.types:
                for index, agent in enumerate(agent_type.agent_names):
                    observation, mask = builders[agent].build(states)
                    np.testing.assert_array_equal(observation, observations[agent_type.name][b, index], err_msg=agent)
                    np.testing.assert_array_equal(mask, masks[agent_type.name][b, index], err_msg=f"{agent} mask")
                    compared += 1
                    targets += int(mask[6:].any())
        actions = {k: (rng.random(m.shape) * m).argmax(-1).astype(np.int64) for k, m in masks.items()}
        core.step(actions)
        if core.done.all():
            core.reset([100 + step, 200 + step])
    assert compared > 100
    assert targets > 0, "no agent ever had a target: the target rules were not compared"


def test_target_of_names_the_unit_a_target_action_aims_at() -> None:
    core = SkirmishCore("2s3z", 1)
    core.reset([3])
    world = describe_world(core.scenario)
    for _ in range(60):
        masks = core.action_masks()
        states = UnitStates(core.positions[0], core.alive[0], core.health[0], core.shield[0], core.cooldown[0])
        for agent in core.spec.agent_names:
            builder = SkirmishObservation(world, agent)
            _, mask = builder.build(states)
            for action in np.flatnonzero(mask[6:]) + 6:
                assert builder.target_of(int(action)) == int(core._target_unit[0, world.unit_index(agent), action - 6])
            assert builder.target_of(1) is None
        core.step({k: np.ones(m.shape[:2], dtype=np.int64) * 1 for k, m in masks.items()})


def test_the_world_file_round_trips_and_is_refused_with_the_fix(tmp_path: Path) -> None:
    out = tmp_path / "world.json"
    assert sim_main(["world", "1c3s5z", "--out", str(out)]) == 0
    world = WorldDescription.read(out)
    assert [t.name for t in world.types] == list(SkirmishCore("1c3s5z", 1).spec.type_names)
    (tmp_path / "bad.json").write_text("{}")
    with pytest.raises(ValueError, match=r"cannot be read as a world description .*python -m sim_node world"):
        WorldDescription.read(tmp_path / "bad.json")
