"""Team bags without ROS: columnar decoding, transition rebuilding, bad input, repair after a kill."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from stsr_ros import bag_schema
from stsr_ros.bags import (
    BagContentError,
    BagFormatError,
    BagSchemaError,
    TeamBagWriter,
    TransitionStats,
    iter_transitions,
    repair_bag,
)
from stsr_ros.bags._cdr import _decode_with_rosbags, decode_columns
from stsr_ros.bags.writer import FlushingWriter
from stsr_ros.contract import AgentTypeSpec, TeamSpec

ROOT = Path(__file__).resolve().parents[2]
SPEC = TeamSpec(
    (
        AgentTypeSpec("scout", ("scout_0", "scout_1"), 5, 3, ("no_op", "stop", "north")),
        AgentTypeSpec("medic", ("medic_0",), 4, 2, ("no_op", "stop")),
    ),
    state_size=10,
    episode_limit=20,
)


def write_team_bag(
    path: Path,
    *,
    episodes: int = 3,
    length: int = 6,
    skip: tuple[int, int, str] | None = None,
    storage: str = "mcap",
    scenario: str = "tiny",
    obs_extra: int = 0,
) -> None:
    """Observation value = 100 * episode + step; reward of step t -> t + 1 is t + 1; action = step % 2."""
    with TeamBagWriter(path, SPEC, scenario, storage=storage) as writer:
        time_ns = 10**9
        for episode in range(episodes):
            for step in range(length + 1):
                for agent in SPEC.agent_names:
                    size = SPEC.type_of(agent).obs_size + obs_extra
                    writer.observation(
                        time_ns,
                        agent,
                        episode_id=episode,
                        step=step,
                        observation=np.full(size, 100 * episode + step, np.float32),
                        action_mask=np.ones(SPEC.type_of(agent).n_actions, bool),
                        reward=float(step),
                        terminated=step == length,
                        truncated=False,
                    )
                if step < length:
                    for agent in SPEC.agent_names:
                        if skip != (episode, step, agent):
                            writer.action(time_ns + 1000, agent, episode_id=episode, step=step, action=step % 2)
                time_ns += 50_000_000
            writer.episode(
                time_ns, episode_id=episode, length=length, won=True, episode_return=1.0, missing_actions=0, done=True
            )


def rebuild(path: Path, scenario: str | None = "tiny") -> tuple[int, TransitionStats]:
    stats = TransitionStats()
    total = 0
    for _, batch in iter_transitions([path], SPEC, scenario=scenario, stats=stats):
        assert np.all(batch.next_observation[:, 0] == batch.observation[:, 0] + 1)
        assert np.all(batch.reward == batch.step + 1)
        assert np.all(batch.action == batch.step % 2)
        assert np.all(batch.team_actions == (batch.step % 2)[:, None])
        total += len(batch)
    return total, stats


def test_columnar_decoder_matches_rosbags() -> None:
    store = bag_schema.stsr_typestore()
    types = store.types
    rng = np.random.default_rng(0)
    name = "stsr_msgs/msg/AgentObservation"
    messages = [
        store.serialize_cdr(
            types[name](
                types["std_msgs/msg/Header"](types["builtin_interfaces/msg/Time"](i, 7), "f" * (i % 3)),
                f"a_{i % 11}",
                "scout",
                2**40 + i,
                i,
                rng.random(i % 4 + 3).astype(np.float32),
                rng.random(i % 5) > 0.5,
                0.5,
                bool(i % 2),
                False,
            ),
            name,
        )
        for i in range(40)
    ]
    ours, reference = decode_columns(store, name, messages, "x"), _decode_with_rosbags(store, name, messages, "x")
    assert set(ours) == set(reference)
    for field, expected in reference.items():
        got = ours[field]
        if expected.dtype == object and isinstance(expected[0], np.ndarray):
            assert all(np.array_equal(a, b) and a.dtype == b.dtype for a, b in zip(got, expected, strict=True))
        else:
            assert np.array_equal(got, expected), field


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_rebuild_matches_agent_episode_and_step(tmp_path: Path, storage: str) -> None:
    write_team_bag(tmp_path / "bag", storage=storage)
    total, stats = rebuild(tmp_path / "bag")
    assert total == 3 * 6 * 3
    assert stats.transitions == {"scout": 36, "medic": 18}
    assert stats.total_dropped == 0


def test_missing_action_drops_and_counts(tmp_path: Path) -> None:
    write_team_bag(tmp_path / "bag", skip=(1, 2, "medic_0"))
    total, stats = rebuild(tmp_path / "bag")
    assert total == 3 * 6 * 3 - 3
    assert stats.dropped == {"missing_action": 1, "missing_next_observation": 0, "missing_team_action": 2}


def test_wrong_observation_size_names_bag_topic_and_field(tmp_path: Path) -> None:
    write_team_bag(tmp_path / "bag", obs_extra=2)
    with pytest.raises(
        BagContentError,
        match=r"bag '.*bag', topic '/scout_0/observation', field 'observation': "
        r"length 7 where type 'scout' of the run has obs_size=5",
    ):
        rebuild(tmp_path / "bag")


def test_other_scenario_names_bag_topic_and_field(tmp_path: Path) -> None:
    write_team_bag(tmp_path / "bag", scenario="other")
    with pytest.raises(BagContentError, match=r"topic '/episode', field 'scenario': 'other' where 'tiny'"):
        rebuild(tmp_path / "bag")


def test_missing_topics_are_named(tmp_path: Path) -> None:
    small = TeamSpec((SPEC.types[0],), 10, 20)
    with TeamBagWriter(tmp_path / "bag", small, "tiny") as writer:
        writer.episode(1, episode_id=0, length=1, won=False, episode_return=0.0, missing_actions=0, done=True)
    with pytest.raises(BagContentError, match=r"no observation topic for robots \['medic_0'\]"):
        rebuild(tmp_path / "bag")


def test_robot_outside_the_team_is_named(tmp_path: Path) -> None:
    bigger = TeamSpec((*SPEC.types, AgentTypeSpec("tank", ("tank_0",), 3, 2, ("no_op", "stop"))), 10, 20)
    with TeamBagWriter(tmp_path / "bag", bigger, "tiny") as writer:
        writer.episode(1, episode_id=0, length=1, won=False, episode_return=0.0, missing_actions=0, done=True)
    with pytest.raises(BagContentError, match=r"topic '/tank_0/observation' is robot 'tank_0', which is not in"):
        rebuild(tmp_path / "bag")


def test_team_topic_of_unknown_type_is_named(tmp_path: Path) -> None:
    store = bag_schema.stsr_typestore()
    with FlushingWriter(tmp_path / "bag", storage="mcap") as writer:
        writer.add_connection("/scout_0/observation", "std_msgs/msg/String", typestore=store)
    with pytest.raises(BagSchemaError, match=r"topic '/scout_0/observation' has message type 'std_msgs/msg/String'"):
        rebuild(tmp_path / "bag")


def test_mismatched_stored_definition_is_named(tmp_path: Path) -> None:
    store = bag_schema.stsr_typestore()
    definition, _ = store.generate_msgdef("stsr_msgs/msg/AgentAction", ros_version=2)
    with FlushingWriter(tmp_path / "bag", storage="mcap") as writer:
        writer.add_connection(
            "/scout_0/action",
            "stsr_msgs/msg/AgentAction",
            msgdef=definition.replace("int32 action", "int64 action"),
            rihs01="unknown",
        )
    with pytest.raises(BagSchemaError, match=r"bag '.*bag': topic '/scout_0/action'.*'stsr_msgs/msg/AgentAction'"):
        rebuild(tmp_path / "bag")


def test_corrupted_storage_is_a_format_error(tmp_path: Path) -> None:
    write_team_bag(tmp_path / "bag")
    storage = tmp_path / "bag" / "bag.mcap"
    storage.write_bytes(storage.read_bytes()[: storage.stat().st_size // 2])
    with pytest.raises(BagFormatError, match=r"bag '.*bag' cannot be opened .*repair"):
        rebuild(tmp_path / "bag")


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_repair_recovers_the_flushed_part_after_kill_9(tmp_path: Path, storage: str) -> None:
    script = textwrap.dedent(f"""
        import os, numpy as np
        from stsr_ros.contract import AgentTypeSpec, TeamSpec
        from stsr_ros.bags import TeamBagWriter
        spec = TeamSpec((AgentTypeSpec("scout", ("scout_0",), 5, 3, ("no_op", "stop", "north")),), 10, 20)
        writer = TeamBagWriter({str(tmp_path / "bag")!r}, spec, "tiny", storage={storage!r})
        for step in range(1000):
            writer.observation(10**9 + step, "scout_0", episode_id=0, step=step, observation=np.zeros(5, np.float32),
                               action_mask=np.ones(3, bool), reward=0.0, terminated=False, truncated=False)
            if step == 600:
                writer.writer.flush()
            if step == 900:
                os.kill(os.getpid(), 9)
    """)
    result = subprocess.run(
        [sys.executable, "-c", script], cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)), check=False
    )
    assert result.returncode == -9
    assert not (tmp_path / "bag" / "metadata.yaml").exists()
    report = repair_bag(tmp_path / "bag")
    assert report.messages == 601
    assert report.topics == {"/scout_0/observation": 601}
    assert not (tmp_path / "bag" / ".repair").exists()
    assert repair_bag(tmp_path / "bag").already_complete


def test_repair_refuses_an_unreadable_storage(tmp_path: Path) -> None:
    (tmp_path / "bag").mkdir()
    (tmp_path / "bag" / "bag.mcap").write_bytes(b"not an mcap file at all")
    with pytest.raises(BagFormatError, match=r"does not start with the MCAP magic"):
        repair_bag(tmp_path / "bag")
    assert sorted(p.name for p in (tmp_path / "bag").iterdir()) == ["bag.mcap"]
    shutil.rmtree(tmp_path / "bag")
