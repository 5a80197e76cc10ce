"""`workers` in env_kwargs: the worlds split across env processes give exactly the env without workers."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from stsr_ros.contract import TeamEnv
from stsr_train.envs import EnvAdapterError, make_env
from stsr_train.envs.workers import WorkerTeamEnv, split_worlds

pytestmark = pytest.mark.slow  # env worker processes and a training run through them: make test-fast skips this file

WORLD_COMM = "mpe2.simple_world_comm_v3:parallel_env"
TOY = "tests.helpers.toy_env:ToyTeamEnv"
FAULTY = "tests.helpers.toy_env:FaultyToyTeamEnv"


def _trace(env: TeamEnv, steps: int) -> list[tuple[object, ...]]:
    """Observations, masks, state and step outputs of `steps` random steps, resetting finished batches."""
    rng = np.random.default_rng(4)
    env.reset(list(range(10, 10 + env.num_worlds)))
    trace: list[tuple[object, ...]] = []
    for _ in range(steps):
        masks = env.action_masks()
        actions = {k: np.argmax(np.where(m, rng.random(m.shape), -1.0), -1) for k, m in masks.items()}
        out = env.step(actions)
        trace.append((env.observations(), masks, env.state(), out))
        if (out.terminated | out.truncated).all():
            env.reset([int(s) for s in rng.integers(0, 1000, env.num_worlds)])
    return trace


def _assert_same(a: object, b: object) -> None:
    if isinstance(a, dict):
        assert isinstance(b, dict)
        assert a.keys() == b.keys()
        for key in a:
            _assert_same(a[key], b[key])
    elif hasattr(a, "__dataclass_fields__"):
        for name in a.__dataclass_fields__:  # type: ignore[attr-defined]
            _assert_same(getattr(a, name), getattr(b, name))
    else:
        np.testing.assert_array_equal(a, b)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("factory", "kwargs"),
    [(WORLD_COMM, {"max_cycles": 7, "reward": "sum"}), (TOY, {"builds": "team_env"})],
    ids=["pettingzoo", "team_env"],
)
def test_two_workers_step_exactly_like_one_process(factory: str, kwargs: dict[str, object]) -> None:
    alone = make_env(factory, 5, kwargs)
    split = make_env(factory, 5, {**kwargs, "workers": 2})  # 3 + 2 worlds
    try:
        assert isinstance(split, WorkerTeamEnv)
        assert split.spec == alone.spec
        assert split.num_worlds == 5
        for got, want in zip(_trace(split, 30), _trace(alone, 30), strict=True):
            for a, b in zip(got, want, strict=True):
                _assert_same(a, b)
    finally:
        split.close()


def test_split_worlds_is_contiguous_and_balanced() -> None:
    assert split_worlds(5, 2) == [(0, 3), (3, 5)]
    assert split_worlds(8, 3) == [(0, 3), (3, 6), (6, 8)]
    assert split_worlds(2, 4) == [(0, 1), (1, 2)]  # a pool larger than the batch: one worker per world
    assert split_worlds(3, 1) == [(0, 3)]


@pytest.mark.parametrize("workers", [0, -1, True, "2", 1.5])
def test_a_bad_worker_count_names_the_value_and_the_rule(workers: object) -> None:
    with pytest.raises(EnvAdapterError, match=r"workers=.* must be an integer >= 1"):
        make_env(TOY, 4, {"builds": "team_env", "workers": workers})


def test_one_worker_or_one_world_runs_in_this_process() -> None:
    assert not isinstance(make_env(TOY, 4, {"builds": "team_env", "workers": 1}), WorkerTeamEnv)
    assert not isinstance(make_env(TOY, 1, {"builds": "team_env", "workers": 3}), WorkerTeamEnv)


def test_an_error_in_a_worker_names_the_worker_its_worlds_and_the_error() -> None:
    env = make_env(FAULTY, 4, {"builds": "team_env", "workers": 2, "fail_at": 2})
    try:
        env.reset([0, 1, 2, 3])
        actions = {t.name: np.ones((4, t.n_agents), np.int64) for t in env.spec.types}
        env.step(actions)
        with pytest.raises(EnvAdapterError, match=r"env worker 0 \(worlds 0\.\.1 .*sensor bus timeout at step 2"):
            env.step(actions)
    finally:
        env.close()  # type: ignore[attr-defined]


def test_a_worker_that_dies_is_reported_not_waited_for() -> None:
    env = make_env(FAULTY, 4, {"builds": "team_env", "workers": 2, "fail_at": 1, "how": "exit"})
    try:
        env.reset([0, 1, 2, 3])
        actions = {t.name: np.ones((4, t.n_agents), np.int64) for t in env.spec.types}
        with pytest.raises(
            EnvAdapterError, match=r"env worker 0 \(worlds 0\.\.1 .*(exited with code 3|closed its pipe)"
        ):
            env.step(actions)
    finally:
        env.close()  # type: ignore[attr-defined]


def _worker_children() -> list[int]:
    """Pids of this process's children that are env workers (read from /proc)."""
    found = []
    for entry in Path("/proc").iterdir():
        try:
            ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            cmdline = (entry / "cmdline").read_bytes()
        except (OSError, ValueError, IndexError):
            continue
        if ppid == os.getpid() and b"serve_fd" in cmdline:
            found.append(int(entry.name))
    return found


def test_a_worker_that_cannot_build_its_env_says_why_and_leaves_no_process() -> None:
    refused = r"env worker 0 .*failed: EnvAdapterError: --env-kwargs key 'no_such_argument'"
    with pytest.raises(EnvAdapterError, match=refused):
        make_env(TOY, 4, {"builds": "team_env", "workers": 2, "no_such_argument": 1})
    assert _worker_children() == []


def test_a_closed_env_refuses_to_step() -> None:
    env = make_env(TOY, 2, {"builds": "team_env", "workers": 2})
    assert isinstance(env, WorkerTeamEnv)
    processes = list(env._processes)
    env.close()
    assert all(p.poll() is not None for p in processes)
    with pytest.raises(EnvAdapterError, match="closed"):
        env.reset([0, 1])


def test_training_through_workers_is_the_same_run(tmp_path: Path) -> None:
    from safetensors.numpy import load_file

    from stsr_train.config import TrainConfig
    from stsr_train.running.trainer import train

    finals, weights = [], []
    for name, extra in (("alone", {}), ("split", {"workers": 2})):
        config = TrainConfig(
            scenario=TOY,
            env_kwargs={"builds": "team_env", "episode_limit": 8, **extra},
            budget_steps=600,
            run_dir=str(tmp_path / name),  # type: ignore[arg-type]
            num_worlds=4,
            eval_interval_steps=600,
            eval_episodes=4,
            progress=False,
        )
        config.learner.batch_size = 4
        config.forward_model.pretrain_episodes = 8
        config.forward_model.pretrain_updates = 2
        result = train(config)
        finals.append(json.loads((result.run_dir / "final_eval.json").read_text())["final_eval"])
        checkpoint = json.loads((result.run_dir / "checkpoints" / "latest.json").read_text())
        weights.append(load_file(result.run_dir / "checkpoints" / checkpoint["dir"] / "weights.safetensors"))
    assert finals[0] == finals[1]
    assert weights[0].keys() == weights[1].keys()
    for key in weights[0]:  # the learner saw the same experience in the same order: the same weights, bit for bit
        np.testing.assert_array_equal(weights[0][key], weights[1][key], err_msg=key)
    assert _worker_children() == []  # the trainer closed its envs
