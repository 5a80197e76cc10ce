"""A load generator for recorder tests and benchmarks: a team's observation and action topics at a fixed rate.

    python -m tests.helpers.load_publisher --scenario 27m_vs_30m --rate-hz 20 --seconds 4 --count-file sent.json

Publishes per step one AgentObservation and one AgentAction per robot (with the team's QoS), then writes how many it
sent. It waits until every topic has a subscriber (the recorder) before it starts.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from stsr_ros._rclpy import rclpy

import numpy as np
from stsr_msgs.msg import AgentAction, AgentObservation

from sim_node.core import SkirmishCore
from stsr_ros.qos import ACTION_QOS, OBSERVATION_QOS


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--scenario", default="27m_vs_30m")
    parser.add_argument("--rate-hz", type=float, default=20.0)
    parser.add_argument("--seconds", type=float, default=4.0)
    parser.add_argument("--count-file", type=Path, required=True)
    parser.add_argument("--wait-s", type=float, default=20.0)
    args = parser.parse_args()
    spec = SkirmishCore(args.scenario, num_worlds=1).spec
    rclpy.init()
    node = rclpy.node.Node("load_publisher")
    observation_publishers = {
        a: node.create_publisher(AgentObservation, f"/{a}/observation", OBSERVATION_QOS) for a in spec.agent_names
    }
    action_publishers = {a: node.create_publisher(AgentAction, f"/{a}/action", ACTION_QOS) for a in spec.agent_names}
    deadline = time.monotonic() + args.wait_s
    publishers = [*observation_publishers.values(), *action_publishers.values()]
    while any(p.get_subscription_count() == 0 for p in publishers):
        if time.monotonic() > deadline:
            print("load_publisher: no subscriber on every topic", file=sys.stderr)
            return 2
        rclpy.spin_once(node, timeout_sec=0.05)
    time.sleep(0.5)  # let the recorder finish matching
    period = 1.0 / args.rate_hz
    steps = int(args.seconds * args.rate_hz)
    sent = 0
    start = time.monotonic()
    for step in range(steps):
        for agent in spec.agent_names:
            agent_type = spec.type_of(agent)
            observation = AgentObservation()
            observation.agent_id, observation.agent_type = agent, agent_type.name
            observation.episode_id, observation.step = 0, step
            observation.observation = np.full(agent_type.obs_size, step, np.float32)
            observation.action_mask = [True] * agent_type.n_actions
            observation_publishers[agent].publish(observation)
            action = AgentAction()
            action.agent_id, action.episode_id, action.step, action.action = agent, 0, step, 1
            action_publishers[agent].publish(action)
            sent += 2
        rest = start + (step + 1) * period - time.monotonic()
        if rest > 0:
            time.sleep(rest)
    elapsed = time.monotonic() - start
    time.sleep(1.0)  # reliable delivery of the tail
    args.count_file.write_text(json.dumps({"sent": sent, "elapsed_s": elapsed, "steps": steps}))
    node.destroy_node()
    rclpy.try_shutdown()  # type: ignore[attr-defined]
    return 0


if __name__ == "__main__":
    sys.exit(main())
