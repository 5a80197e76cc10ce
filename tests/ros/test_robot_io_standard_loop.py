"""The team over standard messages only acts exactly as over ours.

Each scenario is played twice over DDS with the same export and seeds, one process per robot plus the simulator:

- the ``stsr`` loop: the simulator publishes ``stsr_msgs/AgentObservation``, the agents answer ``AgentAction``;
- the ``standard`` loop: the simulator publishes only every unit's nav_msgs/Odometry, sensor_msgs/BatteryState and
  sensor_msgs/JointState, each agent builds its observation with the reference provider (``observation_provider:=
  skirmish``) and answers with geometry_msgs/Twist on cmd_vel and geometry_msgs/PoseStamped on target_pose, which the
  simulator decodes back into actions.

At every step of every episode, every robot's observation (to 1e-6; the provided ones are published for this test
with ``publish_provided_observation``) and action mask must be the same in both loops, and so must every action the
simulator stepped with, and every outcome. Two scenarios with different types: 1s1z_vs_1z (the trained tiny run:
stalker, zealot) and 1c3s5z (three types, colossus with splash, from an untrained export).
"""

from __future__ import annotations

import json
import signal
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pytest
import torch

from sim_node.core import SkirmishCore, describe_world
from stsr_train.config import NetworkConfig
from stsr_train.method.networks import AgentNetwork
from stsr_train.robots.export import export_type_policies

if TYPE_CHECKING:
    from conftest import Processes

pytestmark = pytest.mark.ros

LISTENER = """
import json, sys, time
from stsr_ros._rclpy import rclpy
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from stsr_msgs.msg import AgentAction, AgentObservation, EpisodeStatus
from stsr_ros.qos import ACTION_QOS, EPISODE_QOS
from stsr_ros.topics import ACTION, EPISODE, OBSERVATION, robot_topic
rclpy.init()
node = rclpy.node.Node("observation_listener")
out = open(sys.argv[1], "w")
qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                 durability=DurabilityPolicy.VOLATILE)
def keep(msg):
    record = {"agent": msg.agent_id, "episode": msg.episode_id, "step": msg.step}
    record.update(observation=[float(v) for v in msg.observation], mask=[bool(v) for v in msg.action_mask])
    out.write(json.dumps(record) + "\\n")
# A recorder's subscriptions (every robot's observation and action, /episode): the simulator started with
# recorders:=1 waits for them before step 0.
topics = [robot_topic(agent, OBSERVATION) for agent in sys.argv[2:]]
for topic in topics:
    node.create_subscription(AgentObservation, topic, keep, qos)
for agent in sys.argv[2:]:
    node.create_subscription(AgentAction, robot_topic(agent, ACTION), lambda msg: None, ACTION_QOS)
node.create_subscription(EpisodeStatus, EPISODE, lambda msg: None, EPISODE_QOS)
print("listening", flush=True)
matched = False
try:
    while rclpy.ok():
        rclpy.spin_once(node, timeout_sec=0.05)
        if not matched and all(node.count_publishers(topic) for topic in topics):
            matched = True
            print("matched", flush=True)
except KeyboardInterrupt:
    pass
out.close()
"""


def _untrained_export(scenario: str, out: Path) -> Path:
    spec = SkirmishCore(scenario, num_worlds=1).spec
    torch.manual_seed(5)
    network = AgentNetwork(spec, "type", True, NetworkConfig(hidden_size=32), normalize_observations=False).eval()
    policies = {t.name: network.type_policy(t.name) for t in spec.types}
    return export_type_policies(policies, spec, 32, out, source_run="untrained", source_step=0, scenario=scenario)


def _play(
    processes: Processes,
    tmp: Path,
    *,
    scenario: str,
    export_dir: Path,
    interface: str,
    seed: int,
    episodes: int,
) -> tuple[list[dict[str, object]], dict[tuple[str, int, int], dict[str, object]], dict[str, object]]:
    """One run of the loop: the simulator's trace, the observations every robot acted on, the summary."""
    agents = SkirmishCore(scenario, num_worlds=1).spec.agent_names
    world_file = tmp / "world.json"
    describe_world(SkirmishCore(scenario, 1).scenario).write(world_file)
    run = tmp / interface
    run.mkdir()
    listener = processes.start(
        f"listener-{interface}", [sys.executable, "-c", LISTENER, str(run / "observations.jsonl"), *agents]
    )
    listener.wait_for_output("listening", 120.0)
    for agent in agents:
        argv = [sys.executable, "-m", "stsr_ros.agent_node", "--ros-args", "-r", f"__ns:=/{agent}"]
        argv += ["-p", f"policy:={export_dir}", "-p", "backend:=numpy"]
        if interface == "standard":
            argv += ["-p", "observation_provider:=skirmish", "-p", f"world_file:={world_file}"]
            argv += ["-p", "publish_provided_observation:=true", "-p", "observation_timeout_s:=30.0"]
        processes.start(f"agent-{interface}-{agent}", argv)
    if interface == "standard":  # the agents write the observations: the listener has seen every writer before step 0
        listener.wait_for_output("matched", 120.0)
    sim = processes.start(
        f"sim-{interface}",
        [
            sys.executable,
            "-m",
            "sim_node.ros.sim_node",
            "--ros-args",
            "-p",
            f"scenario:={scenario}",
            "-p",
            f"episodes:={episodes}",
            "-p",
            f"seed:={seed}",
            "-p",
            "step_timeout_s:=20.0",
            "-p",
            "start_timeout_s:=180.0",
            "-p",
            f"recorders:={1 if interface == 'stsr' else 0}",
            "-p",
            f"interface:={interface}",
            "-p",
            f"trace_file:={run / 'trace.jsonl'}",
            "-p",
            f"summary_file:={run / 'summary.json'}",
        ],
    )
    assert sim.wait(600.0) == 0, sim.output()
    listener.popen.send_signal(signal.SIGINT)
    listener.wait(30.0)
    trace = [json.loads(line) for line in (run / "trace.jsonl").read_text().splitlines()]
    observations = {}
    for line in (run / "observations.jsonl").read_text().splitlines():
        record = json.loads(line)
        observations[(record["agent"], record["episode"], record["step"])] = record
    return trace, observations, json.loads((run / "summary.json").read_text())


@pytest.mark.timeout(1500)
@pytest.mark.parametrize(("scenario", "episodes"), [("1s1z_vs_1z", 3), ("1c3s5z", 2)])
def test_the_standard_interface_loop_equals_the_stsr_loop(
    processes: Processes,
    trained_run: tuple[Path, Path],
    tmp_path: Path,
    scenario: str,
    episodes: int,
) -> None:
    export_dir = trained_run[1] if scenario == "1s1z_vs_1z" else _untrained_export(scenario, tmp_path / "export")
    ours_trace, ours_obs, ours_summary = _play(
        processes, tmp_path, scenario=scenario, export_dir=export_dir, interface="stsr", seed=4000, episodes=episodes
    )
    processes.stop_all()
    std_trace, std_obs, std_summary = _play(
        processes,
        tmp_path,
        scenario=scenario,
        export_dir=export_dir,
        interface="standard",
        seed=4000,
        episodes=episodes,
    )
    steps = [line for line in ours_trace if "actions" in line]
    assert len(steps) > 10 * episodes
    assert [line for line in std_trace if "actions" in line] == steps, "the standard loop stepped other actions"
    assert [line for line in std_trace if line.get("done")] == [line for line in ours_trace if line.get("done")]
    assert all(not step["missing"] for step in steps), "a robot missed a step: the comparison would be void"
    assert len({a for step in steps for a in step["actions"].values()}) > 2, "the team barely acts"
    # Every step each robot acted on (the final observation of an episode owes no action and is left out). In the
    # stsr loop the listener is a recorder the simulator waits for (recorders:=1), so it receives every step. In the
    # standard loop the agents write the observations and nothing waits for the listener's match with each of them
    # (the test waits until it has seen every writer): only the first steps of episode 0 may be absent, and every
    # step from its first received one on must be there.
    compared = 0
    for step in steps:
        for agent in step["actions"]:
            key = (agent, step["episode"], step["step"])
            assert key in ours_obs, f"observation {key} of the stsr loop was not received by the listener"
            if key not in std_obs:
                first = min((s for a, e, s in std_obs if a == agent and e == 0), default=None)
                joined_late = step["episode"] == 0 and first is not None and step["step"] < first
                assert joined_late, f"observation {key} of the standard loop was not received by the listener"
                continue
            np.testing.assert_allclose(std_obs[key]["observation"], ours_obs[key]["observation"], atol=1e-6)
            assert std_obs[key]["mask"] == ours_obs[key]["mask"], key
            compared += 1
    assert compared >= 0.9 * sum(len(step["actions"]) for step in steps), "too few steps compared"
    for report in (ours_summary, std_summary):
        assert (report["missing_actions"], report["late_actions"], report["invalid_actions"]) == (0, 0, 0)
