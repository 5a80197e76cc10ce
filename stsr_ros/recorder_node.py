"""The recorder: the team's topics into a rosbag2 bag (version 9), serialized bytes straight from the subscriptions.

    ros2 run stsr_ros recorder --ros-args -p output:=bags/run1 -p storage:=mcap
    python -m stsr_ros.recorder_node --ros-args -p output:=bags/run1 -p storage:=sqlite3 -p topics:="['/episode']"

With ``topics`` empty (the default) the node discovers the team's topics, every topic whose type is one of stsr_msgs'
(observation, action, episode, diagnostics), now and as robots join. Subscriptions are raw (``raw=True``): the CDR
bytes go into the bag without being deserialized, stamped with the receive time, as ``ros2 bag record`` does.

Start: ``/episode`` is subscribed last, once every robot's action topic has a matched writer (or once observations
flow, or the topic list holds no action topic). The simulator (``-p recorders:=1``) counts its matched ``/episode``
readers before step 0, so a recorder it counts records the whole loop from the first step. Nothing of ``/episode`` is
lost by the wait: it is transient local.

Crash tolerance: every ``flush_period_s`` the bag is flushed (sqlite3 commit, mcap chunk + file flush), so a kill -9
loses at most that much; ``python -m stsr_ros.bags repair BAG`` then makes the rest readable. SIGINT and SIGTERM close
the bag cleanly (metadata.yaml, mcap summary): the node handles them itself, so the context stays valid while it
drains what is still queued in its subscriptions (up to ``drain_timeout_s``) and closes the bag.
"""

from __future__ import annotations

import signal
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from types import FrameType

from stsr_ros._rclpy import rclpy

from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import HistoryPolicy, QoSProfile
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import try_shutdown
from rosbags.rosbag2 import WriterError
from stsr_msgs.msg import AgentAction, AgentDiagnostics, AgentObservation, EpisodeStatus
from visualization_msgs.msg import MarkerArray

from stsr_ros import bag_schema
from stsr_ros._params import ParameterSpec, declare_parameters, help_text, wants_help
from stsr_ros.bags.writer import STORAGE_PLUGINS, FlushingWriter
from stsr_ros.qos import ACTION_QOS, DIAGNOSTICS_QOS, EPISODE_QOS, MARKERS_QOS, OBSERVATION_QOS
from stsr_ros.topics import (
    ACTION,
    ACTION_TYPE,
    DIAGNOSTICS_TYPE,
    EPISODE_TYPE,
    MARKERS_TYPE,
    OBSERVATION,
    OBSERVATION_TYPE,
)

__all__ = ["RecorderNode", "main"]

_TYPES = {
    OBSERVATION_TYPE: (AgentObservation, OBSERVATION_QOS),
    ACTION_TYPE: (AgentAction, ACTION_QOS),
    EPISODE_TYPE: (EpisodeStatus, EPISODE_QOS),
    DIAGNOSTICS_TYPE: (AgentDiagnostics, DIAGNOSTICS_QOS),
    MARKERS_TYPE: (MarkerArray, MARKERS_QOS),  # the world as RViz / Foxglove draw it (sim_node/ros/markers.py)
}
# The recorder matches each topic's reliability and durability, but keeps a deep queue: a burst that arrives while the
# executor is writing must wait in the subscription, not overwrite older samples (KEEP_LAST 4 would drop them).
_RECORDER_DEPTH = 1000
# A drain ends after this many consecutive executor turns in which no message arrived.
_IDLE_TURNS = 3
_TURN_S = 0.05


# The node's parameters: declared from here and printed by --help, one definition of each default.
PARAMETERS = (
    ParameterSpec("output", "", "Bag directory to create (must not exist yet)."),
    ParameterSpec("storage", "mcap", "Storage plugin of the bag: mcap or sqlite3."),
    ParameterSpec(
        "topics", [""], "Topics to record; empty: discover every topic of an stsr_msgs type and the world's markers."
    ),
    ParameterSpec("discovery_period_s", 0.5, "Seconds between topic discoveries."),
    ParameterSpec("flush_period_s", 1.0, "Seconds between flushes (a kill -9 loses at most this much)."),
    ParameterSpec("drain_timeout_s", 2.0, "At SIGINT/SIGTERM, at most this long to record what is still queued."),
)


class RecorderNode(rclpy.node.Node):
    """Records the team's topics into one bag; see the module doc."""

    def __init__(self) -> None:
        super().__init__("recorder")
        declare_parameters(self, PARAMETERS)
        output = str(self.get_parameter("output").value)
        storage = str(self.get_parameter("storage").value)
        if not output:
            raise ValueError("parameter output='' is empty; give the bag directory: --ros-args -p output:=bags/run1")
        if storage not in STORAGE_PLUGINS:
            raise ValueError(f"parameter storage={storage!r} is not one of {sorted(STORAGE_PLUGINS)!r}")
        if Path(output).exists():
            # Checked before anything is opened, so a bag already there is never touched.
            raise ValueError(
                f"parameter output={output!r} already exists; a bag is never overwritten or appended to: give a new "
                "directory (or remove that one)"
            )
        for name in ("flush_period_s", "discovery_period_s"):
            period = float(self.get_parameter(name).value)
            if not period > 0:
                raise ValueError(f"parameter {name}={period!r} must be > 0 (a zero period busy-loops a core)")
        self.fixed_topics = [t for t in self.get_parameter("topics").value or [] if t]
        self.typestore = bag_schema.stsr_typestore()
        self.writer = FlushingWriter(output, storage=storage)
        self.writer.open()
        self.output = output
        self.received = 0
        self.observations_received = 0
        self._recorded_topics: dict[str, rclpy.subscription.Subscription] = {}
        self._observation_topics: list[str] = []
        self._closed = False
        self.create_timer(float(self.get_parameter("flush_period_s").value), self.writer.flush)
        self.create_timer(float(self.get_parameter("discovery_period_s").value), self.discover)
        self.discover()
        self.get_logger().info(f"recording into {output} ({storage})")

    def discover(self) -> None:
        """Subscribe to every (new) team topic: the fixed list, or every topic of an stsr_msgs type; /episode last."""
        found = []
        for topic, types in self.get_topic_names_and_types():
            if topic in self._recorded_topics or (self.fixed_topics and topic not in self.fixed_topics):
                continue
            known = [t for t in types if t in _TYPES]
            if known:
                found.append((topic, known[0]))
        for topic, msgtype in sorted(found, key=lambda item: item[1] == EPISODE_TYPE):
            if msgtype == EPISODE_TYPE and not self._loop_recorded():
                continue  # the next discovery looks again
            self._record(topic, msgtype)

    def _loop_recorded(self) -> bool:
        """Every robot's action topic (of those to record) has a matched writer, or observations already flow."""
        if self.observations_received:
            return True  # the simulator did not wait for this recorder: take /episode's history now
        actions = [topic.removesuffix("/" + OBSERVATION) + "/" + ACTION for topic in self._observation_topics]
        required = [topic for topic in actions if not self.fixed_topics or topic in self.fixed_topics]
        return all(t in self._recorded_topics and self._recorded_topics[t].get_publisher_count() > 0 for t in required)

    def _record(self, topic: str, msgtype: str) -> None:
        message_class, profile = _TYPES[msgtype]
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=_RECORDER_DEPTH,
            reliability=profile.reliability,
            durability=profile.durability,
        )
        connection = self.writer.add_connection(topic, msgtype, typestore=self.typestore)
        is_observation = msgtype == OBSERVATION_TYPE

        def write(data: bytes, connection: object = connection) -> None:
            self.writer.write(connection, time.time_ns(), data)  # type: ignore[arg-type]
            self.received += 1
            self.observations_received += is_observation

        self._recorded_topics[topic] = self.create_subscription(message_class, topic, write, qos, raw=True)
        if is_observation:
            self._observation_topics.append(topic)
        self.get_logger().info(f"recording {topic} ({msgtype})")

    def drain(self, executor: SingleThreadedExecutor) -> None:
        """Record what is still queued in the subscriptions: spin until a few turns bring nothing, or the timeout."""
        deadline = time.monotonic() + float(self.get_parameter("drain_timeout_s").value)
        idle_turns = 0
        while idle_turns < _IDLE_TURNS and time.monotonic() < deadline:
            before = self.received
            executor.spin_once(timeout_sec=_TURN_S)
            idle_turns = idle_turns + 1 if self.received == before else 0

    def close(self) -> None:
        """Close the bag: metadata.yaml and the mcap summary are written. Safe to call twice."""
        if not self._closed:
            self._closed = True
            self.writer.close()
            self.get_logger().info(f"closed bag {self.output} after {self.received} messages")


def main(args: Sequence[str] | None = None) -> int:
    """Entry point of ``ros2 run stsr_ros recorder`` and ``python -m stsr_ros.recorder_node``."""
    # Not rclpy's signal handlers: they shut the context down at once, which would drop what is still queued in the
    # subscriptions and leave the closing log line no /rosout to go to ("Failed to publish log message to rosout").
    argv = list(args) if args is not None else sys.argv
    if wants_help(argv):
        print(help_text("ros2 run stsr_ros recorder", __doc__.split("\n\n")[0], PARAMETERS))
        return 0
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    stop_signals: list[int] = []

    def request_stop(signum: int, frame: FrameType | None) -> None:
        stop_signals.append(signum)

    signal.signal(signal.SIGINT, request_stop)
    signal.signal(signal.SIGTERM, request_stop)
    try:
        node = RecorderNode()
    except (ValueError, WriterError) as error:
        print(f"recorder: {error}", file=sys.stderr)
        try_shutdown()
        return 2
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        while not stop_signals:
            executor.spin_once(timeout_sec=2 * _TURN_S)  # a signal is seen at the next turn
        node.drain(executor)
    finally:
        node.close()
        executor.shutdown()
        node.destroy_node()
        try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
