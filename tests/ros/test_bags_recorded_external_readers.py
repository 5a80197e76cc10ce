"""A bag recorded by the recorder node from real DDS traffic, read back by another reader (mcap: the mcap library's
own ROS 2 decoder, ``mcap`` + ``mcap-ros2-support``; sqlite3: rosbags' ``AnyReader``) and compared field by field
with what a publisher process sent; the metadata's ``type_description_hash`` of each topic is the one rclpy reports
for the publisher's type."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader

pytestmark = [pytest.mark.ros, pytest.mark.timeout(180)]

RELIABLE_TOPICS = ("/stalker_0/observation", "/stalker_0/action", "/episode")
DIAGNOSTICS_TOPIC = "/stalker_0/diagnostics"

# Publishes a few messages of every team type with distinct values (all exactly representable in float32), once the
# recorder subscribes to every topic; prints one JSON line per message sent, then one with rclpy's type hashes.
_PUBLISHER = """
import json, sys, time
from stsr_ros._rclpy import rclpy
from stsr_msgs.msg import AgentAction, AgentDiagnostics, AgentObservation, EpisodeStatus
from stsr_ros.qos import ACTION_QOS, DIAGNOSTICS_QOS, EPISODE_QOS, OBSERVATION_QOS

def fields(msg):
    out = {"sec": msg.header.stamp.sec, "nanosec": msg.header.stamp.nanosec, "frame_id": msg.header.frame_id}
    for name in msg.get_fields_and_field_types():
        if name != "header":
            value = getattr(msg, name)
            out[name] = value.tolist() if hasattr(value, "tolist") else value
    return out

rclpy.init()
node = rclpy.node.Node("bag_source")
topics = {
    "/stalker_0/observation": (AgentObservation, OBSERVATION_QOS), "/stalker_0/action": (AgentAction, ACTION_QOS),
    "/episode": (EpisodeStatus, EPISODE_QOS), "/stalker_0/diagnostics": (AgentDiagnostics, DIAGNOSTICS_QOS),
}
publishers = {topic: node.create_publisher(kind, topic, qos) for topic, (kind, qos) in topics.items()}
deadline = time.monotonic() + 60
while any(p.get_subscription_count() == 0 for p in publishers.values()):
    if time.monotonic() > deadline:
        sys.exit("the recorder never subscribed to " + repr([t for t, p in publishers.items()
                                                            if not p.get_subscription_count()]))
    rclpy.spin_once(node, timeout_sec=0.05)
time.sleep(0.5)
for i in range(5):
    stamp = {"sec": 1_700_000_000 + i, "nanosec": 250_000_000 * (i % 4) + i}
    messages = {
        "/stalker_0/observation": AgentObservation(agent_id="stalker_0", agent_type="stalker", episode_id=7, step=i,
            observation=[0.5 * i, -1.25, 3.0 + i], action_mask=[True, i % 2 == 0, False], reward=0.25 * i,
            terminated=False, truncated=i == 4),
        "/stalker_0/action": AgentAction(agent_id="stalker_0", episode_id=7, step=i, action=i % 3, fallback=i == 2),
        "/episode": EpisodeStatus(scenario="1s1z_vs_1z", episode_id=i, length=10 + i, won=i % 2 == 1,
            episode_return=1.5 * i, missing_actions=i, done=i == 4),
        "/stalker_0/diagnostics": AgentDiagnostics(agent_id="stalker_0", counter_names=["observations", "fallbacks"],
            counter_values=[10 * i, i], last_error="" if i < 3 else f"error {i}"),
    }
    for topic, msg in messages.items():
        msg.header.stamp.sec, msg.header.stamp.nanosec = stamp["sec"], stamp["nanosec"]
        msg.header.frame_id = f"frame_{i}"
        publishers[topic].publish(msg)
        print(json.dumps({"topic": topic, "fields": fields(msg)}), flush=True)
    time.sleep(0.05)
hashes = {topic: str(node.get_publishers_info_by_topic(topic)[0].topic_type_hash) for topic in topics}
print(json.dumps({"hashes": hashes}), flush=True)
time.sleep(1.0)
"""


def _decoded_fields(message: Any, names: list[str]) -> dict[str, Any]:
    out: dict[str, Any] = {
        "sec": message.header.stamp.sec,
        "nanosec": message.header.stamp.nanosec,
        "frame_id": message.header.frame_id,
    }
    for name in names:
        if name != "header":
            value = getattr(message, name)
            out[name] = (
                [v.item() if isinstance(v, np.generic) else v for v in value]
                if isinstance(value, list | np.ndarray)
                else value
            )
    return out


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_recorded_bag_decodes_field_by_field_with_another_reader(tmp_path: Path, ros_domain: Any, storage: str) -> None:
    bag = tmp_path / "bag"
    env = ros_domain.env()
    recorder = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "stsr_ros.recorder_node",
            "--ros-args",
            "-p",
            f"output:={bag}",
            "-p",
            f"storage:={storage}",
        ],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        source = subprocess.run(
            [sys.executable, "-c", _PUBLISHER], env=env, capture_output=True, text=True, timeout=120, check=False
        )
        recorder.send_signal(signal.SIGINT)
        recorder_output, _ = recorder.communicate(timeout=30)
    finally:
        if recorder.poll() is None:
            recorder.kill()
            recorder.wait()
    assert source.returncode == 0, source.stdout + source.stderr
    assert recorder.returncode == 0, recorder_output
    lines = [json.loads(line) for line in source.stdout.splitlines()]
    hashes = lines.pop()["hashes"]
    published: dict[str, list[dict[str, Any]]] = {}
    for line in lines:
        published.setdefault(line["topic"], []).append(line["fields"])

    decoded: dict[str, list[dict[str, Any]]] = {}
    if storage == "mcap":
        with next(bag.glob("*.mcap")).open("rb") as stream:
            reader = make_reader(stream, decoder_factories=[DecoderFactory()])
            for _, channel, _, message in reader.iter_decoded_messages(log_time_order=True):
                # __slots__: the fields of mcap_ros2's message classes, in definition order
                decoded.setdefault(channel.topic, []).append(_decoded_fields(message, list(message.__slots__)))
    else:
        with AnyReader([bag]) as any_reader:
            for connection, _, raw in any_reader.messages():
                message = any_reader.deserialize(raw, connection.msgtype)
                names = [name for name in message.__dataclass_fields__ if name != "__msgtype__"]
                decoded.setdefault(connection.topic, []).append(_decoded_fields(message, names))

    for topic in RELIABLE_TOPICS:
        assert decoded.get(topic) == published[topic], topic  # every message, every field, in order
    # Diagnostics are best effort (keep last 1): whatever the bag holds was sent, in order.
    diagnostics = decoded.get(DIAGNOSTICS_TOPIC, [])
    assert diagnostics, decoded.keys()
    sent = published[DIAGNOSTICS_TOPIC]
    assert [sent.index(message) for message in diagnostics] == sorted(sent.index(m) for m in diagnostics)
    assert set(decoded) == {*RELIABLE_TOPICS, DIAGNOSTICS_TOPIC}

    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    recorded_hashes = {
        t["topic_metadata"]["name"]: t["topic_metadata"]["type_description_hash"]
        for t in info["topics_with_message_count"]
    }
    assert recorded_hashes == hashes  # what `ros2 bag play` checks a type against
    assert info["ros_distro"] == "jazzy"
