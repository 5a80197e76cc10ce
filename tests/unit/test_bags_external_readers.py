"""Team bags read by other tools: the mcap library's own ROS 2 decoder (``mcap`` + ``mcap-ros2-support``, what
Foxglove-style tools use) for mcap, rosbags' ``AnyReader`` for sqlite3, and metadata.yaml with every field that
rosbag2 (Jazzy, version 9) writes."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader

from sim_node.core import SkirmishCore
from stsr_ros.bags.writer import TeamBagWriter

SCENARIO = "1s1z_vs_1z"

# The keys rosbag2's YAML encoder (rosbag2_storage/yaml.hpp, convert<BagMetadata/TopicInformation/TopicMetadata/
# FileInformation>::encode) writes in a version 9 metadata.yaml.
BAG_FIELDS = {
    "version",
    "storage_identifier",
    "duration",
    "starting_time",
    "message_count",
    "topics_with_message_count",
    "compression_format",
    "compression_mode",
    "relative_file_paths",
    "files",
    "custom_data",
    "ros_distro",
}
TOPIC_INFORMATION_FIELDS = {"topic_metadata", "message_count"}
TOPIC_FIELDS = {"name", "type", "serialization_format", "offered_qos_profiles", "type_description_hash"}
FILE_FIELDS = {"path", "starting_time", "duration", "message_count"}


def _published(spec: Any) -> list[tuple[str, int, dict[str, Any]]]:
    """Two short episodes of every kind of team message, with values that differ from message to message."""
    rng = np.random.default_rng(7)
    messages: list[tuple[str, int, dict[str, Any]]] = []
    time_ns = 1_700_000_000_123_456_789
    for episode_id in (11, 12):
        for step in range(3):
            for agent in spec.agent_names:
                kind = spec.type_of(agent)
                time_ns += 1_000_003
                mask = rng.random(kind.n_actions) < 0.6
                mask[0] = True
                messages.append(
                    (
                        "observation",
                        time_ns,
                        dict(
                            agent=agent,
                            episode_id=episode_id,
                            step=step,
                            observation=rng.standard_normal(kind.obs_size).astype(np.float32),
                            action_mask=mask,
                            reward=float(np.float32(rng.standard_normal())),
                            terminated=False,
                            truncated=step == 2,
                        ),
                    )
                )
                time_ns += 517
                messages.append(
                    (
                        "action",
                        time_ns,
                        dict(
                            agent=agent,
                            episode_id=episode_id,
                            step=step,
                            action=int(rng.integers(kind.n_actions)),
                            fallback=bool(step % 2),
                        ),
                    )
                )
        time_ns += 999
        messages.append(
            (
                "episode",
                time_ns,
                dict(
                    episode_id=episode_id,
                    length=3,
                    won=episode_id == 12,
                    episode_return=float(np.float32(1.25 * episode_id)),
                    missing_actions=episode_id - 11,
                    done=episode_id == 12,
                ),
            )
        )
    return messages


def _write(bag: Path, storage: str) -> list[tuple[str, int, dict[str, Any]]]:
    spec = SkirmishCore(SCENARIO, num_worlds=1).spec
    messages = _published(spec)
    with TeamBagWriter(bag, spec, SCENARIO, storage=storage) as writer:
        for kind, time_ns, fields in messages:
            getattr(writer, kind)(time_ns, **fields)
    return messages


def _expected(kind: str, time_ns: int, fields: dict[str, Any], spec: Any) -> tuple[str, dict[str, Any]]:
    """The topic and the message fields as ROS sees them, from what was handed to the writer."""
    header = {"sec": time_ns // 10**9, "nanosec": time_ns % 10**9, "frame_id": ""}
    if kind == "observation":
        agent = fields["agent"]
        return f"/{agent}/observation", {
            **header,
            "agent_id": agent,
            "agent_type": spec.type_of(agent).name,
            "episode_id": fields["episode_id"],
            "step": fields["step"],
            "observation": [float(x) for x in fields["observation"]],
            "action_mask": [bool(x) for x in fields["action_mask"]],
            "reward": fields["reward"],
            "terminated": fields["terminated"],
            "truncated": fields["truncated"],
        }
    if kind == "action":
        agent = fields["agent"]
        return f"/{agent}/action", {
            **header,
            "agent_id": agent,
            "episode_id": fields["episode_id"],
            "step": fields["step"],
            "action": fields["action"],
            "fallback": fields["fallback"],
        }
    return "/episode", {**header, "scenario": SCENARIO, **fields}


def _fields(message: Any) -> dict[str, Any]:
    """The fields of a decoded message (mcap_ros2 or rosbags object), flattened like :func:`_expected`."""
    names = [name for name in dir(message) if not name.startswith("_") and name not in {"header", "__msgtype__"}]
    out: dict[str, Any] = {
        "sec": message.header.stamp.sec,
        "nanosec": message.header.stamp.nanosec,
        "frame_id": message.header.frame_id,
    }
    for name in names:
        value = getattr(message, name)
        if callable(value):
            continue
        if isinstance(value, np.ndarray | list):
            value = [v.item() if isinstance(v, np.generic) else v for v in value]
        out[name] = value.item() if isinstance(value, np.generic) else value
    return out


def test_mcap_library_decodes_every_message_as_written(tmp_path: Path) -> None:
    spec = SkirmishCore(SCENARIO, num_worlds=1).spec
    bag = tmp_path / "bag"
    written = _write(bag, "mcap")
    with next(bag.glob("*.mcap")).open("rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        decoded = [
            (channel.topic, message.log_time, schema.name, _fields(ros_message))
            for schema, channel, message, ros_message in reader.iter_decoded_messages(log_time_order=True)
        ]
    assert len(decoded) == len(written) == 2 * (3 * 2 * 2 + 1)
    for (kind, time_ns, fields), (topic, log_time, schema_name, got) in zip(written, decoded, strict=True):
        want_topic, want = _expected(kind, time_ns, fields, spec)
        assert (topic, log_time) == (want_topic, time_ns)
        assert schema_name.startswith("stsr_msgs/msg/")
        assert got == want, (topic, time_ns)


def test_rosbags_anyreader_reads_every_sqlite3_message_as_written(tmp_path: Path) -> None:
    spec = SkirmishCore(SCENARIO, num_worlds=1).spec
    bag = tmp_path / "bag"
    written = _write(bag, "sqlite3")
    with AnyReader([bag]) as reader:
        decoded = [
            (connection.topic, timestamp, _fields(reader.deserialize(raw, connection.msgtype)))
            for connection, timestamp, raw in reader.messages()
        ]
    assert len(decoded) == len(written)
    for (kind, time_ns, fields), (topic, timestamp, got) in zip(written, decoded, strict=True):
        want_topic, want = _expected(kind, time_ns, fields, spec)
        assert (topic, timestamp) == (want_topic, time_ns)
        assert got == want, (topic, time_ns)


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_metadata_has_every_field_rosbag2_v9_writes(tmp_path: Path, storage: str) -> None:
    bag = tmp_path / "bag"
    written = _write(bag, storage)
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert set(info) == BAG_FIELDS
    assert info["version"] == 9
    assert info["storage_identifier"] == storage
    assert info["ros_distro"] == "jazzy"  # rosbags alone writes "rosbags" here
    assert info["message_count"] == len(written)
    assert info["starting_time"] == {"nanoseconds_since_epoch": written[0][1]}
    assert info["duration"] == {"nanoseconds": written[-1][1] - written[0][1]}
    for topic in info["topics_with_message_count"]:
        assert set(topic) == TOPIC_INFORMATION_FIELDS
        assert set(topic["topic_metadata"]) == TOPIC_FIELDS
        assert topic["topic_metadata"]["type_description_hash"].startswith("RIHS01_")
        assert topic["topic_metadata"]["serialization_format"] == "cdr"
    assert sum(t["message_count"] for t in info["topics_with_message_count"]) == len(written)
    assert [set(f) for f in info["files"]] == [FILE_FIELDS]
    assert info["files"][0]["path"] == info["relative_file_paths"][0]


def test_mcap_metadata_record_matches_metadata_yaml(tmp_path: Path) -> None:
    bag = tmp_path / "bag"
    _write(bag, "mcap")
    with next(bag.glob("*.mcap")).open("rb") as stream:
        records = {record.name: record.metadata for record in make_reader(stream).iter_metadata()}
    embedded = yaml.safe_load(records["rosbag2"]["serialized_metadata"])
    on_disk = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert embedded["ros_distro"] == on_disk["ros_distro"] == "jazzy"
    assert embedded["message_count"] == on_disk["message_count"]
