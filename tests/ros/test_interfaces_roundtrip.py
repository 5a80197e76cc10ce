"""stsr_msgs round-trips: rclpy publisher process -> rclpy subscriber process -> rosbags bag (mcap and sqlite3).

The subscriber takes the observation as raw CDR off the wire; those bytes must equal what rosbags serializes from the
typestore that stsr_ros.bag_schema builds out of the .msg files, so rclpy (rosidl-generated code) and rosbags agree
on the schema byte for byte. Every stsr_msgs type is also checked against rclpy.serialization.serialize_message.

"Byte for byte" excludes alignment padding: Fast CDR (behind rclpy) leaves padding bytes uninitialised, so they hold
whatever was in memory, while rosbags writes zeros. The comparison walks the CDR layout to know which offsets are
padding, and requires every other byte, and the length, to be equal.
"""

from __future__ import annotations

import json
from dataclasses import fields, is_dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.interfaces import Nodetype
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys.store import Typestore

from stsr_ros.bag_schema import check_bag, stsr_typestore

if TYPE_CHECKING:
    from conftest import Processes

pytestmark = pytest.mark.ros

HEADER = {"stamp": {"sec": 12, "nanosec": 345}, "frame_id": "map"}

# One sample per stsr_msgs type. Floats are exact in float32, integers use the top of their range.
SAMPLES: dict[str, dict[str, Any]] = {
    "stsr_msgs/msg/AgentObservation": {
        "header": HEADER,
        "agent_id": "stalker_0",
        "agent_type": "stalker",
        "episode_id": 2**40 + 3,
        "step": 17,
        "observation": [0.5, -1.25, 3.0, 0.0],
        "action_mask": [False, True, True, False, True],
        "reward": 0.75,
        "terminated": False,
        "truncated": True,
    },
    "stsr_msgs/msg/AgentAction": {
        "header": HEADER,
        "agent_id": "zealot_1",
        "episode_id": 2**64 - 1,
        "step": 2**32 - 1,
        "action": -7,
        "fallback": True,
    },
    "stsr_msgs/msg/EpisodeStatus": {
        "header": HEADER,
        "scenario": "2s3z",
        "episode_id": 9,
        "length": 120,
        "won": True,
        "episode_return": 19.5,
        "missing_actions": 2,
        "done": True,
    },
    "stsr_msgs/msg/AgentDiagnostics": {
        "header": HEADER,
        "agent_id": "medivac_0",
        "counter_names": ["actions_sent", "fallbacks"],
        "counter_values": [2**63 + 1, 0],
        "last_error": "policy_unavailable: sha256 mismatch",
    },
}

# Shared by the helper processes: build an rclpy message from a plain dict, and turn one back into a dict.
_RCLPY_HELPERS = r"""
import importlib, json, sys

def message_class(typename):
    package, _, name = typename.split("/")
    return getattr(importlib.import_module(f"{package}.msg"), name)

def build(cls, values):
    message = cls()
    for key, value in values.items():
        if isinstance(value, dict):
            value = build(type(getattr(message, key)), value)
        setattr(message, key, value)
    return message

def to_plain(message):
    out = {}
    for key in message.get_fields_and_field_types():
        value = getattr(message, key)
        if hasattr(value, "get_fields_and_field_types"):
            value = to_plain(value)
        elif not isinstance(value, (str, bytes, int, float, bool)):
            value = [v.item() if hasattr(v, "item") else v for v in value]
        out[key] = value
    return out
"""

PUBLISHER = (
    _RCLPY_HELPERS
    + r"""
import rclpy
from rclpy.executors import ExternalShutdownException
typename, sample = sys.argv[1], json.loads(sys.argv[2])
rclpy.init()
node = rclpy.create_node("roundtrip_publisher")
cls = message_class(typename)
publisher = node.create_publisher(cls, "/stalker_0/observation", 10)
message = build(cls, sample)
node.create_timer(0.05, lambda: publisher.publish(message))
print("publishing", flush=True)
try:
    rclpy.spin(node)
except (KeyboardInterrupt, ExternalShutdownException):
    pass
"""
)

SUBSCRIBER = (
    _RCLPY_HELPERS
    + r"""
import time
import rclpy
from rclpy.serialization import deserialize_message, serialize_message
typename = sys.argv[1]
rclpy.init()
node = rclpy.create_node("roundtrip_subscriber")
cls = message_class(typename)
received = []
node.create_subscription(cls, "/stalker_0/observation", received.append, 10, raw=True)
deadline = time.monotonic() + 30.0
while not received and time.monotonic() < deadline:
    rclpy.spin_once(node, timeout_sec=0.1)
if not received:
    sys.exit("no message within 30 s")
message = deserialize_message(received[0], cls)
print(json.dumps({
    "wire": received[0].hex(),
    "reserialized": serialize_message(message).hex(),
    "fields": to_plain(message),
}), flush=True)
"""
)

SERIALIZER = (
    _RCLPY_HELPERS
    + r"""
from rclpy.serialization import serialize_message
samples = json.loads(sys.argv[1])
print(json.dumps({t: serialize_message(build(message_class(t), v)).hex() for t, v in samples.items()}), flush=True)
"""
)

_DTYPES = {"float32": np.float32, "float64": np.float64, "bool": np.bool_, "uint64": np.uint64, "int32": np.int32}


def rosbags_message(typestore: Typestore, typename: str, values: dict[str, Any]) -> object:
    """The rosbags message of ``typename`` with ``values``, nested dicts for nested messages."""
    _, field_defs = typestore.fielddefs[typename]
    kwargs: dict[str, object] = {}
    for name, desc in field_defs:
        value = values[name]
        node_type, args = desc
        if node_type.name == "NAME":
            kwargs[name] = rosbags_message(typestore, str(args), value)
        elif node_type.name == "SEQUENCE":
            (_, (element_type, _)), _ = args
            kwargs[name] = value if element_type == "string" else np.array(value, dtype=_DTYPES[element_type])
        else:
            kwargs[name] = value
    return typestore.types[typename](**kwargs)


_PRIMITIVE_SIZES = {
    **dict.fromkeys(("bool", "byte", "char", "int8", "uint8"), 1),
    **dict.fromkeys(("int16", "uint16"), 2),
    **dict.fromkeys(("int32", "uint32", "float32"), 4),
    **dict.fromkeys(("int64", "uint64", "float64"), 8),
}


def cdr_padding_offsets(typestore: Typestore, typename: str, data: bytes) -> set[int]:
    """Offsets of the alignment padding in the little-endian CDR message ``data`` of ``typename``."""
    offset = 4  # after the encapsulation header, from where alignment counts
    padding: set[int] = set()

    def align(size: int) -> None:
        nonlocal offset
        while (offset - 4) % size:
            padding.add(offset)
            offset += 1

    def length() -> int:
        nonlocal offset
        align(4)
        offset += 4
        return int.from_bytes(data[offset - 4 : offset], "little")

    def primitive(name: str) -> None:
        nonlocal offset
        if name == "string":
            size = length()  # the count includes the terminating NUL
            offset += size
        else:
            align(_PRIMITIVE_SIZES[name])
            offset += _PRIMITIVE_SIZES[name]

    def struct(name: str) -> None:
        for _, (node_type, args) in typestore.fielddefs[name][1]:
            if node_type == Nodetype.BASE:
                primitive(args[0])
            elif node_type == Nodetype.NAME:
                struct(args)
            else:
                assert node_type == Nodetype.SEQUENCE, f"{name}: no arrays in stsr_msgs"
                (element_type, element), _ = args
                for _ in range(length()):
                    primitive(element[0]) if element_type == Nodetype.BASE else struct(element)

    assert data[:4] == b"\x00\x01\x00\x00", "expected a little-endian CDR encapsulation header"
    struct(typename)
    assert offset == len(data), f"{typename}: layout walk ended at {offset}, message has {len(data)} bytes"
    return padding


def assert_same_cdr(typestore: Typestore, typename: str, from_rosbags: bytes, from_rclpy: bytes) -> None:
    """Equal at every offset that is not alignment padding (rosbags' padding being zero).

    A message taken off the wire may also end with padding up to a multiple of 4 bytes (the RTPS payload's).
    """
    padded_length = len(from_rosbags) + (-len(from_rosbags)) % 4
    assert len(from_rclpy) in {len(from_rosbags), padded_length}, typename
    padding = cdr_padding_offsets(typestore, typename, from_rosbags)
    assert all(from_rosbags[i] == 0 for i in padding), typename
    differing = [i for i, (a, b) in enumerate(zip(from_rosbags, from_rclpy, strict=False)) if a != b]
    assert set(differing) <= padding, f"{typename}: data bytes differ at {sorted(set(differing) - padding)}"


def plain(message: object) -> object:
    """A rosbags message as nested dicts and lists, comparable with the samples."""
    if is_dataclass(message):
        return {f.name: plain(getattr(message, f.name)) for f in fields(message) if f.name != "__msgtype__"}
    if isinstance(message, np.ndarray):
        return message.tolist()
    if isinstance(message, list):
        return [plain(v) for v in message]
    return message


def test_observation_crosses_processes_and_matches_rosbags_cdr(processes: Processes, tmp_path: Path) -> None:
    typename = "stsr_msgs/msg/AgentObservation"
    sample = SAMPLES[typename]
    subscriber = processes.start_python("subscriber", SUBSCRIBER, typename)
    publisher = processes.start_python("publisher", PUBLISHER, typename, json.dumps(sample))
    publisher.wait_for_output("publishing", timeout=30)
    assert subscriber.wait(timeout=40) == 0, subscriber.stderr()
    received = json.loads(subscriber.stdout())

    assert received["fields"] == sample
    wire = bytes.fromhex(received["wire"])
    typestore = stsr_typestore()
    ours = bytes(typestore.serialize_cdr(rosbags_message(typestore, typename, sample), typename))
    assert_same_cdr(typestore, typename, ours, wire)
    assert_same_cdr(typestore, typename, ours, bytes.fromhex(received["reserialized"]))
    assert plain(typestore.deserialize_cdr(wire, typename)) == sample

    # The bytes off the wire go into a bag unchanged, as the raw-subscription recorder writes them.
    for storage in (StoragePlugin.MCAP, StoragePlugin.SQLITE3):
        bag = tmp_path / f"bag_{storage.name.lower()}"
        with Writer(bag, version=9, storage_plugin=storage) as writer:
            connection = writer.add_connection("/stalker_0/observation", typename, typestore=typestore)
            writer.write(connection, 1_000, wire)
        check_bag(bag)
        # AnyReader deserializes with the definitions stored in the bag, not with ours.
        with AnyReader([bag]) as reader:
            (connection,) = reader.connections
            assert connection.msgtype == typename
            assert connection.digest == typestore.hash_rihs01(typename)
            messages = list(reader.messages())
            assert len(messages) == 1
            _, timestamp, raw = messages[0]
            assert timestamp == 1_000
            assert bytes(raw) == wire
            assert plain(reader.deserialize(raw, typename)) == sample


def test_padding_walk_finds_the_known_gap() -> None:
    # EpisodeStatus starts: header (stamp 8 bytes, frame_id "map\\0" as 4+4), scenario "2s3z\\0" (4+5), then an
    # 8-byte-aligned uint64: 3 bytes of padding at message offsets 4+25 .. 4+27.
    typestore = stsr_typestore()
    typename = "stsr_msgs/msg/EpisodeStatus"
    data = bytes(typestore.serialize_cdr(rosbags_message(typestore, typename, SAMPLES[typename]), typename))
    assert sorted(cdr_padding_offsets(typestore, typename, data))[:3] == [29, 30, 31]


def test_every_type_serializes_like_rclpy(processes: Processes) -> None:
    serializer = processes.start_python("serializer", SERIALIZER, json.dumps(SAMPLES))
    assert serializer.wait(timeout=60) == 0, serializer.stderr()
    from_rclpy = json.loads(serializer.stdout())

    typestore = stsr_typestore()
    assert set(from_rclpy) == set(SAMPLES)
    for typename, sample in SAMPLES.items():
        ours = bytes(typestore.serialize_cdr(rosbags_message(typestore, typename, sample), typename))
        assert_same_cdr(typestore, typename, ours, bytes.fromhex(from_rclpy[typename]))
        # The walk must see padding where CDR has it: after the 9-byte frame "map" string of the header, at least.
        assert cdr_padding_offsets(typestore, typename, ours)
