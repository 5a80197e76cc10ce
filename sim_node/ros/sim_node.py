"""The simulator as a ROS 2 node: steps the training core (one world) in lock-step with one agent node per robot.

Each step the node publishes every robot's observation on ``/<robot>/observation``, waits for each robot's answer on
``/<robot>/action`` until ``step_timeout_s``, substitutes stop for the answers that did not arrive (counted as missing
actions), and steps the same ``SkirmishCore`` the trainer uses; no game rule lives here. At an episode's end it
publishes the final observations (``terminated``/``truncated`` set, nothing owed) and an ``EpisodeStatus`` on
``/episode``. Episode ``e`` is reset with seed ``seed + e``. At exit it prints a summary (and writes it as JSON to
``summary_file`` when given); ``trace_file`` records every step's actions as JSON lines. Before episode 0 it waits
(up to ``start_timeout_s``) for every robot's agent and for ``recorders`` recorders on every team topic.

Who may speak: an action is taken only from the topic of the robot it names (one naming another robot is refused,
counted as ``foreign_actions`` and logged). A second simulator or a second team in the same ROS domain is detected by
writer counts before episode 0 (this node is the only writer of ``/episode`` and the observation topics, each action
topic has one agent): the node refuses to start with an error naming the topics and exits with code 2. Parameters
out of range (negative episodes, a step timeout <= 0) and unknown scenarios are refused the same way.
"""

from __future__ import annotations

import contextlib
import functools
import json
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, TextIO

from stsr_ros._rclpy import rclpy

import numpy as np
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.utilities import try_shutdown
from stsr_msgs.msg import AgentAction, AgentObservation, EpisodeStatus
from visualization_msgs.msg import MarkerArray

from sim_node.core import SkirmishCore
from sim_node.errors import SimError
from sim_node.ros.markers import WorldMarkers
from sim_node.ros.robot_world import RobotWorld
from sim_node.scenarios import load_scenario
from stsr_ros._params import declare_parameters, help_text, wants_help
from stsr_ros.domain_lock import DomainBusyError, hold_domain_lock
from stsr_ros.errors import ParameterTypeError
from stsr_ros.qos import ACTION_QOS, EPISODE_QOS, MARKERS_QOS, OBSERVATION_QOS
from stsr_ros.sim_parameters import INTERFACES, SIM_PARAMETERS
from stsr_ros.topics import ACTION, EPISODE, MARKERS, OBSERVATION, robot_topic

__all__ = ["RunSummary", "SimNode", "SimNodeConflictError", "SimNodeParameterError", "main"]

_LOG_THROTTLE_S = 5.0
SOLE_SIMULATOR_CHECK_S = 0.5
"""How often (wall seconds) a running simulator checks that it is still the only simulator writing /episode: a second
one that another host started at the same instant (the domain lock is per host) is seen within this plus DDS
discovery, and stops the run."""


class SimNodeParameterError(SimError, ValueError):
    """A simulator node parameter is out of its range; the message names it and the rule."""


class SimNodeConflictError(SimError):
    """Another simulator, or another team's agent, writes on this team's topics in this ROS domain."""


@dataclass
class RunSummary:
    """What a run of the simulator node did, printed at exit."""

    scenario: str
    episodes: int = 0
    wins: int = 0
    steps: int = 0
    agent_steps: int = 0
    missing_actions: int = 0
    steps_with_missing_action: int = 0
    fallback_actions: int = 0
    late_actions: int = 0
    invalid_actions: int = 0
    foreign_actions: int = 0
    """Actions refused because they named another robot than the topic they came on."""
    returns: list[float] = field(default_factory=list)
    lengths: list[int] = field(default_factory=list)
    won: list[bool] = field(default_factory=list)
    round_trip_ms: list[float] = field(default_factory=list)

    def report(self) -> dict[str, Any]:
        trips = np.asarray(self.round_trip_ms) if self.round_trip_ms else np.zeros(1)
        report = asdict(self)
        del report["round_trip_ms"]
        report.update(
            win_rate=self.wins / max(self.episodes, 1),
            mean_return=float(np.mean(self.returns)) if self.returns else 0.0,
            missing_step_fraction=self.steps_with_missing_action / max(self.steps, 1),
            step_round_trip_ms_median=float(np.median(trips)),
            step_round_trip_ms_p99=float(np.percentile(trips, 99)),
        )
        return report


# The node's parameters: declared from here and printed by --help, one definition of each default.
PARAMETERS = SIM_PARAMETERS  # stsr_ros/sim_parameters.py: the launchers read the same table


class SimNode(Node):
    """Steps one world of the skirmish core against the team's agent nodes."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("sim", **kwargs)
        declare_parameters(self, PARAMETERS)
        self._check_parameters()
        self._interface = str(self.get_parameter("interface").value)
        if self._interface not in INTERFACES:
            raise SimNodeParameterError(
                f"parameter interface={self._interface!r} is not one of {INTERFACES!r}; pass -p interface:=standard "
                "for standard messages only"
            )
        self.scenario_name = str(self.get_parameter("scenario").value)
        self.core = SkirmishCore(load_scenario(self.scenario_name), num_worlds=1)
        self.spec = self.core.spec
        self.summary = RunSummary(scenario=self.scenario_name)
        self._stop_action = {t.name: t.safe_action for t in self.spec.types}
        # interface:=standard (sim_node/ros/robot_world.py): the same loop over standard messages only.
        self._world = RobotWorld(self, self.core, self._on_action) if self._interface == "standard" else None
        self._markers = WorldMarkers(self.core, self.scenario_name) if self.get_parameter("markers").value else None
        self._marker_publisher = self.create_publisher(MarkerArray, MARKERS, MARKERS_QOS) if self._markers else None
        if self._world is not None:
            self._observation_publishers = self._world.observation_publishers()
            self._action_subscriptions = self._world.target_subscriptions
        else:
            self._observation_publishers = {
                agent: self.create_publisher(AgentObservation, robot_topic(agent, OBSERVATION), OBSERVATION_QOS)
                for agent in self.spec.agent_names
            }
            # Each robot's action topic accepts that robot's actions only: the callback knows whose topic it serves.
            self._action_subscriptions = [
                self.create_subscription(
                    AgentAction, robot_topic(agent, ACTION), functools.partial(self._on_action, agent), ACTION_QOS
                )
                for agent in self.spec.agent_names
            ]
        self._foreign_logged_at = -math.inf
        self._next_sole_check = -math.inf
        self._episode_publisher = self.create_publisher(EpisodeStatus, EPISODE, EPISODE_QOS)
        self._pending: dict[str, AgentAction] = {}
        self._awaited: tuple[int, int] = (-1, -1)  # (episode_id, step) whose actions are being collected
        self._executor = SingleThreadedExecutor(context=self.context)
        self._executor.add_node(self)

    def _check_parameters(self) -> None:
        """Refuse values that would make the run meaningless or spin a core, before anything is built."""
        # name: (the lowest allowed value, whether it is allowed itself)
        rules = {
            "episodes": (0, True),
            "seed": (0, True),
            "step_timeout_s": (0, False),
            "step_period_s": (0, True),
            "start_timeout_s": (0, True),
            "recorders": (0, True),
        }
        for name, (lowest, inclusive) in rules.items():
            value = float(self.get_parameter(name).value)
            if not (math.isfinite(value) and (value >= lowest if inclusive else value > lowest)):
                rule = f"{'>=' if inclusive else '>'} {lowest}"
                shown = self.get_parameter(name).value
                raise SimNodeParameterError(f"parameter {name}={shown!r} must be {rule}; pass e.g. -p {name}:=1")

    def _on_action(self, topic_agent: str, msg: AgentAction) -> None:
        if msg.agent_id != topic_agent:
            self.summary.foreign_actions += 1
            now = time.monotonic()
            if now - self._foreign_logged_at >= _LOG_THROTTLE_S:
                self._foreign_logged_at = now
                self.get_logger().error(
                    f"refused an action for agent {msg.agent_id!r} on /{topic_agent}/action: a robot's topic carries "
                    f"only its own actions ({self.summary.foreign_actions} refused so far); a misconfigured or rogue "
                    "node publishes there"
                )
            return
        if (int(msg.episode_id), int(msg.step)) != self._awaited or msg.agent_id not in self._observation_publishers:
            self.summary.late_actions += 1
            return
        self._pending[msg.agent_id] = msg

    def _not_connected(self, recorders: int) -> tuple[list[str], list[str]]:
        """The robots whose agent is not connected yet, and the topics that lack a recorder's subscription."""
        if self._world is not None:  # interface:=standard: readers of every unit's state, writers of the commands
            return self._world.not_connected(recorders)
        agents = [
            agent
            for (agent, publisher), subscription in zip(
                self._observation_publishers.items(), self._action_subscriptions, strict=True
            )
            if publisher.get_subscription_count() == 0 or subscription.get_publisher_count() == 0
        ]
        if recorders == 0:
            return agents, []
        # Readers beyond the robot's agent (observation), the simulator itself (action) and none (/episode).
        readers = {
            robot_topic(agent, OBSERVATION): publisher.get_subscription_count() - 1
            for agent, publisher in self._observation_publishers.items()
        }
        readers.update(
            {
                robot_topic(agent, ACTION): self.count_subscribers(robot_topic(agent, ACTION)) - 1
                for agent in self._observation_publishers
            }
        )
        readers[EPISODE] = self._episode_publisher.get_subscription_count()
        return agents, sorted(topic for topic, count in readers.items() if count < recorders)

    def foreign_writers(self) -> dict[str, int]:
        """Topics of this team with writers that cannot be ours, and how many writers each has.

        This node is the only writer of ``/episode`` and of every ``/<robot>/observation``; each ``/<robot>/action``
        has one writer, the robot's agent. More means a second simulator or a second team on this domain.
        """
        counts = {EPISODE: self.count_publishers(EPISODE) - 1}
        for agent in self._observation_publishers:
            counts[robot_topic(agent, OBSERVATION)] = self.count_publishers(robot_topic(agent, OBSERVATION)) - 1
            counts[robot_topic(agent, ACTION)] = self.count_publishers(robot_topic(agent, ACTION)) - 1
        return {topic: count + 1 for topic, count in counts.items() if count > 0}

    def other_simulators(self) -> int:
        """How many other simulators write /episode: writers of it from a node with this node's name (``sim``).

        Only a simulator writes /episode. A writer there under another name (or on a robot's topics) is left to the
        checks that already meet it (a rogue node can steer a robot without SROS2, docs/DEPLOYMENT.md): stopping the
        run for any writer would let any node on the domain stop a team by creating one.
        """
        name = self.get_name()
        return int(sum(info.node_name == name for info in self.get_publishers_info_by_topic(EPISODE))) - 1

    def check_sole_simulator(self, episode_id: int, step: int) -> None:
        """Raise SimNodeConflictError if another simulator writes /episode (checked while running, at most every
        ``SOLE_SIMULATOR_CHECK_S``): two teams started at the same instant on two hosts of one domain pass the start
        check and the per-host lock together, and would answer each other's robots."""
        now = time.monotonic()
        if now < self._next_sole_check:
            return
        self._next_sole_check = now + SOLE_SIMULATOR_CHECK_S
        others = self.other_simulators()
        if others > 0:
            raise SimNodeConflictError(
                f"{others} other simulator(s) write {EPISODE} (seen at episode {episode_id} step {step}): "
                f"two teams run in ROS_DOMAIN_ID={self.context.get_domain_id()}, whose robots would answer both; the "
                "run stops here. Give each team its own ROS_DOMAIN_ID"
            )

    def wait_for_agents(self) -> bool:
        """Spin until every robot's agent and the expected recorders are connected, or ``start_timeout_s``.

        An agent is connected when its observation topic has a reader and its action topic a writer (in
        ``interface:=standard``: :meth:`RobotWorld.not_connected`, its commands' writers and all unit states' readers).
        With
        ``recorders`` = n, every observation topic also needs n readers besides the agent, every action topic n besides
        the simulator, and /episode n, so the bag starts at step 0 of episode 0. Writers that are not ours
        (:meth:`foreign_writers`) must be gone by then too, else ``SimNodeConflictError``: two simulators or two teams
        on one domain would answer each other's robots.
        """
        recorders = int(self.get_parameter("recorders").value)
        deadline = time.monotonic() + float(self.get_parameter("start_timeout_s").value)
        while time.monotonic() < deadline:
            agents, unrecorded = self._not_connected(recorders)
            if not agents and not unrecorded and not self.foreign_writers():
                return True
            self._executor.spin_once(timeout_sec=0.05)
        foreign = self.foreign_writers()
        if foreign:
            raise SimNodeConflictError(
                f"other writers on this team's topics {foreign!r} for {self.get_parameter('start_timeout_s').value} "
                f"s: another simulator or another team runs in ROS_DOMAIN_ID={self.context.get_domain_id()}; give each "
                "team its own ROS_DOMAIN_ID (a simulator killed just now leaves its writers for up to a lease "
                "duration: start again after it)"
            )
        agents, unrecorded = self._not_connected(recorders)
        if agents:
            self.get_logger().warning(f"starting without agents for {agents!r}; their actions will be stop")
        if unrecorded:
            self.get_logger().warning(
                f"starting with fewer than recorders={recorders} subscriptions on {unrecorded!r}; the bag may miss "
                "the first steps (start the recorder before the simulator, or lower recorders)"
            )
        return False

    def run(self) -> RunSummary:
        episodes = int(self.get_parameter("episodes").value)
        seed = int(self.get_parameter("seed").value)
        trace_path = str(self.get_parameter("trace_file").value)
        with contextlib.ExitStack() as stack:
            trace = stack.enter_context(Path(trace_path).open("w")) if trace_path else None
            self.wait_for_agents()
            for episode in range(episodes):
                self.run_episode(episode, seed + episode, trace)
        self.wait_for_delivery()
        return self.summary

    def wait_for_delivery(self, timeout_s: float = 5.0) -> bool:
        """Block until every reader (agents, recorders) has acknowledged what this node published, or `timeout_s`.

        A reliable sample that a slow reader (a recorder writing its bag) has not yet acknowledged is lost if the
        process exits first: the last observations and the last /episode status would be missing from the bag.
        """
        deadline = time.monotonic() + timeout_s
        publishers = [*self._observation_publishers.values(), self._episode_publisher]
        for publisher in publishers:
            left = max(deadline - time.monotonic(), 0.0)
            if not publisher.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))):
                self.get_logger().warning(
                    f"{publisher.topic_name}: not every reader acknowledged the last messages within {timeout_s} s; "
                    "a recorder may miss the end of the run"
                )
                return False
        return True

    def _publish_observations(
        self, episode_id: int, step: int, reward: float, terminated: bool, truncated: bool
    ) -> None:
        stamp = self.get_clock().now().to_msg()
        # Markers only while someone subscribes (a recorder, RViz, Foxglove): converting them costs ms per step.
        if self._markers is not None and self._marker_publisher and self._marker_publisher.get_subscription_count():
            self._marker_publisher.publish(self._markers.array(episode_id, step, stamp))
        if self._world is not None:
            self._world.publish(episode_id, step)
            return
        observations, masks = self.core.observations(), self.core.action_masks()
        for agent_type in self.spec.types:
            for index, agent in enumerate(agent_type.agent_names):
                msg = AgentObservation()
                msg.header.stamp = stamp
                msg.header.frame_id = agent
                msg.agent_id = agent
                msg.agent_type = agent_type.name
                msg.episode_id = episode_id
                msg.step = step
                msg.observation = observations[agent_type.name][0, index].astype(np.float32)
                msg.action_mask = masks[agent_type.name][0, index].tolist()
                msg.reward = reward
                msg.terminated = terminated
                msg.truncated = truncated
                self._observation_publishers[agent].publish(msg)

    def _collect_actions(self, deadline: float) -> None:
        while len(self._pending) < self.spec.n_agents:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return
            self._executor.spin_once(timeout_sec=remaining)

    def run_episode(self, episode_id: int, seed: int, trace: TextIO | None) -> None:
        self.core.reset([seed])
        timeout = float(self.get_parameter("step_timeout_s").value)
        period = float(self.get_parameter("step_period_s").value)
        episode_return, missing_in_episode, step = 0.0, 0, 0
        reward, terminated, truncated, won = 0.0, False, False, False
        while True:
            self._pending.clear()
            self._awaited = (episode_id, step)
            started = time.monotonic()
            self._publish_observations(episode_id, step, reward, terminated, truncated)
            self.check_sole_simulator(episode_id, step)
            if terminated or truncated:
                break
            self._collect_actions(started + timeout)
            answered = time.monotonic()
            actions: dict[str, np.ndarray] = {}
            record: dict[str, int] = {}
            missing: list[str] = []
            for agent_type in self.spec.types:
                chosen = np.empty((1, agent_type.n_agents), dtype=np.int64)
                for index, agent in enumerate(agent_type.agent_names):
                    answer = self._pending.get(agent)
                    if answer is None:
                        missing.append(agent)
                        chosen[0, index] = self._stop_action[agent_type.name]
                    else:
                        chosen[0, index] = answer.action
                        self.summary.fallback_actions += int(answer.fallback)
                    record[agent] = int(chosen[0, index])
                actions[agent_type.name] = chosen
            if not missing:
                self.summary.round_trip_ms.append((answered - started) * 1e3)
            out = self.core.step(actions)
            reward = float(out.reward[0])
            terminated, truncated, won = bool(out.terminated[0]), bool(out.truncated[0]), bool(out.won[0])
            episode_return += reward
            missing_in_episode += len(missing)
            self.summary.steps += 1
            self.summary.agent_steps += self.spec.n_agents
            self.summary.missing_actions += len(missing)
            self.summary.steps_with_missing_action += int(bool(missing))
            self.summary.invalid_actions += int(out.invalid_actions[0])
            if trace is not None:
                line = {"episode": episode_id, "seed": seed, "step": step, "actions": record, "missing": missing}
                trace.write(json.dumps(line) + "\n")
            step += 1
            if period > 0:
                # Hold the step rate; late answers that arrive meanwhile are drained and counted.
                self._executor.spin_once(timeout_sec=0.0)
                while (rest := started + period - time.monotonic()) > 0:
                    self._executor.spin_once(timeout_sec=rest)
        status = EpisodeStatus()
        status.header.stamp = self.get_clock().now().to_msg()
        status.scenario = self.scenario_name
        status.episode_id = episode_id
        status.length = step
        status.won = won
        status.episode_return = episode_return
        status.missing_actions = missing_in_episode
        status.done = True
        self._episode_publisher.publish(status)
        self.summary.episodes += 1
        self.summary.wins += int(won)
        self.summary.returns.append(episode_return)
        self.summary.lengths.append(step)
        self.summary.won.append(won)
        if trace is not None:
            line = {
                "episode": episode_id,
                "seed": seed,
                "done": True,
                "won": won,
                "return": episode_return,
                "length": step,
            }
            trace.write(json.dumps(line) + "\n")
        self.get_logger().info(
            f"episode {episode_id} (seed {seed}): won={won} return={episode_return:.3f} length={step} "
            f"missing_actions={missing_in_episode}"
        )


def main(args: Sequence[str] | None = None) -> int:
    """Entry point of ``ros2 run sim_node sim`` and ``python -m sim_node.ros.sim_node``."""
    argv = list(args) if args is not None else sys.argv
    if wants_help(argv):
        print(help_text("ros2 run sim_node sim", __doc__.split("\n\n")[0], PARAMETERS))
        return 0
    try:  # one simulator per domain on this host, before it joins DDS (stsr_ros.domain_lock)
        domain_lock = hold_domain_lock("sim")
    except DomainBusyError as error:
        print(f"sim: {error}", file=sys.stderr, flush=True)
        return 2
    rclpy.init(args=argv)
    try:
        node = SimNode()
    except (SimError, ParameterTypeError) as error:  # a bad scenario or parameter: say so, no traceback
        print(f"sim: {error}", file=sys.stderr, flush=True)
        try_shutdown()
        return 2
    exit_code = 0
    try:
        summary = node.run()
        report = summary.report()
        print("sim summary: " + json.dumps(report), flush=True)
        summary_path = str(node.get_parameter("summary_file").value)
        if summary_path:
            Path(summary_path).write_text(json.dumps(report, indent=2) + "\n")
    except SimNodeConflictError as error:
        print(f"sim: {error}", file=sys.stderr, flush=True)
        exit_code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        exit_code = 130  # interrupted before the requested episodes were done
        print("sim summary (interrupted): " + json.dumps(node.summary.report()), flush=True)
    finally:
        node.destroy_node()
        try_shutdown()
        domain_lock.release()
    return exit_code


if __name__ == "__main__":
    sys.exit(main())
