"""The agent node's standard-message loop: provider in, the node's own answer, adapter out.

Attached by the agent node at configure when ``observation_provider`` (or ``--observation-provider-import``) is set.
Each observation the provider delivers becomes an ``AgentObservation`` in the process (never published, unless
``publish_provided_observation``) and goes through the node's ``handle_observation``, so the episode and step rules,
the counted faults and the fallbacks are the same as over our own messages; the answer goes to the command adapter.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol, cast

from stsr_msgs.msg import AgentObservation

from stsr_ros import topics
from stsr_ros.qos import OBSERVATION_QOS
from stsr_ros.robot_io.commands import CommandAdapter
from stsr_ros.robot_io.provider import ProvidedObservation, load_provider_factory

if TYPE_CHECKING:
    from collections import Counter

    from rclpy.lifecycle import LifecycleNode, LifecyclePublisher
    from rclpy.timer import Timer
    from stsr_msgs.msg import AgentAction


class AgentNode(Protocol):
    """What the loop uses of ``stsr_ros.agent_node.AgentNode`` (a protocol: robot_io does not import the nodes)."""

    agent_id: str
    counters: Counter[str]

    def handle_observation(self, msg: AgentObservation) -> AgentAction | None: ...


__all__ = ["StandardLoop"]


class StandardLoop:
    """One robot's provider and command adapter, driven by its agent node."""

    def __init__(self, node: LifecycleNode, provider_name: str, provider_import: str, agent_type: str) -> None:
        self.node = node
        self.agent = cast("AgentNode", node)
        self.agent_type = agent_type
        factory = load_provider_factory(provider_name, provider_import)
        self.provider = factory(node, self.agent.agent_id)
        self.adapter = CommandAdapter(
            node,
            self.provider,
            max_linear_speed=float(node.get_parameter("max_linear_speed").value),
            observation_timeout_s=float(node.get_parameter("observation_timeout_s").value),
        )
        self._observation_publisher: LifecyclePublisher | None = None
        if node.get_parameter("publish_provided_observation").value:
            self._observation_publisher = node.create_lifecycle_publisher(
                AgentObservation, topics.OBSERVATION, OBSERVATION_QOS
            )
        self._timer: Timer | None = None
        self.agent.counters["observation_timeouts"] = 0

    def activate(self) -> None:
        self.provider.start(self._on_provided)
        period = max(self.adapter.observation_timeout_s / 4, 0.01)
        self._timer = self.node.create_timer(period, self._check_timeout)

    def deactivate(self) -> None:
        """Stop the base first (the publisher is still active), then stop listening."""
        self.adapter.stop()
        self.provider.stop()
        if self._timer is not None:
            self.node.destroy_timer(self._timer)
            self._timer = None

    def release(self) -> None:
        self.provider.stop()
        self.adapter.destroy(self.node)
        if self._observation_publisher is not None:
            self.node.destroy_lifecycle_publisher(self._observation_publisher)
            self._observation_publisher = None

    def _check_timeout(self) -> None:
        if self.adapter.check_timeout():
            self.agent.counters["observation_timeouts"] += 1
            self.node.get_logger().warning(
                f"no observation for {self.adapter.observation_timeout_s} s: sent a zero twist on cmd_vel"
            )

    def _on_provided(self, provided: ProvidedObservation) -> None:
        msg = AgentObservation()
        msg.header.stamp = provided.stamp
        msg.header.frame_id = self.agent.agent_id
        msg.agent_id = self.agent.agent_id
        msg.agent_type = self.agent_type
        msg.episode_id = provided.episode_id
        msg.step = provided.step
        msg.observation = provided.observation
        msg.action_mask = provided.action_mask.tolist()
        if self._observation_publisher is not None:
            self._observation_publisher.publish(msg)
        answer = self.agent.handle_observation(msg)
        if answer is not None:
            self.adapter.send(int(answer.action), bool(answer.fallback), provided.stamp)
