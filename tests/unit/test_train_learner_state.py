"""The Learner keeps its own invariants: it freezes its own parts for the RL phase and saves and loads its state."""

from __future__ import annotations

import json

from stsr_train.config import TrainConfig
from stsr_train.method.learner import Learner
from tests.helpers.toy_env import ToyTeamEnv


def test_entering_the_rl_phase_freezes_the_representation_only_for_no_repr_update() -> None:
    spec = ToyTeamEnv(2).spec
    frozen = Learner(spec, TrainConfig(scenario="toy", ablations=("no-repr-update",)))
    frozen.enter_rl_phase()
    optimizer = frozen.optimizer
    assert not any(p.requires_grad for p in frozen.representation_parameters())
    in_optimizer = {id(p) for group in optimizer.param_groups for p in group["params"]}
    assert not in_optimizer & {id(p) for p in frozen.representation_parameters()}
    frozen.enter_rl_phase()
    assert frozen.optimizer is optimizer  # entering twice changes nothing
    for config in (TrainConfig(scenario="toy"), TrainConfig(scenario="toy", method="qmix")):
        learner = Learner(spec, config)
        before = learner.optimizer
        learner.enter_rl_phase()
        assert learner.optimizer is before
        assert all(p.requires_grad for p in learner.agent.parameters())


def test_the_learners_state_goes_through_json_and_back() -> None:
    spec = ToyTeamEnv(2).spec
    learner = Learner(spec, TrainConfig(scenario="toy"))
    learner.updates, learner.q_warned = 17, True
    learner.novelty.load_state({**learner.novelty.state(), "mean": 0.25})
    restored = Learner(spec, TrainConfig(scenario="toy"))
    restored.load_state(json.loads(json.dumps(learner.state())))
    assert restored.state() == learner.state()
    old = {k: v for k, v in learner.state().items() if k not in ("reward_scale", "q_warned")}  # an older checkpoint
    older = Learner(spec, TrainConfig(scenario="toy"))
    older.load_state(old)
    assert (older.updates, older.q_warned) == (17, False)
