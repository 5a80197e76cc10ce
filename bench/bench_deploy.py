"""Deployment benchmark: the agent node against a bare rclpy echo, its footprint, a 27-robot team at 10 Hz, and the
win rate over DDS against offline evaluation.

    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID=77 python bench/bench_deploy.py \
        --export runs/<run>/export [--team-export <export with a 'marine' type>] [--run runs/<run>] [--episodes 20] \
        [--busy-processes 1] [--backend numpy]

1. Round trip observation -> action between two processes: the agent node (policy included) against a bare rclpy
   echo of the same messages with the same QoS (the floor), in alternating blocks in the same run; median and p99.
   With ``--busy-processes N`` it is measured a second time while N CPU-bound processes (a Python busy loop each)
   run, as on a robot whose cores do other work.
2. Agent node resident memory after warm-up, and cold start: process start to the first action received; both
   against the echo's, measured in the same blocks.
3. 27m_vs_30m: one agent process per robot plus the simulator stepping at 10 Hz (step timeout 0.1 s) on this
   machine's cores; fraction of steps with at least one missing action.
4. With ``--run``: DDS win rate (team launcher + simulator) against offline greedy evaluation on the same seeds.

Writes bench/results/deploy.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from stsr_ros._rclpy import rclpy

import numpy as np
from rclpy.executors import SingleThreadedExecutor
from stsr_msgs.msg import AgentAction, AgentObservation

from stsr_ros.export_manifest import ExportManifest
from stsr_ros.policy_runtime import BACKENDS
from stsr_ros.qos import ACTION_QOS, OBSERVATION_QOS
from stsr_ros.topics import ACTION, OBSERVATION, robot_topic

RESULTS = Path(__file__).parent / "results" / "deploy.json"

# The floor: the least a node can do with these messages (deserialize, build an answer, publish), no policy.
ECHO = """
import sys
from stsr_ros._rclpy import rclpy
from stsr_msgs.msg import AgentAction, AgentObservation
from stsr_ros import topics
from stsr_ros.qos import ACTION_QOS, OBSERVATION_QOS
rclpy.init()
node = rclpy.node.Node("echo", namespace="/" + sys.argv[1])
pub = node.create_publisher(AgentAction, topics.ACTION, ACTION_QOS)
def answer(obs):
    msg = AgentAction()
    msg.header.stamp = node.get_clock().now().to_msg()
    msg.agent_id, msg.episode_id, msg.step, msg.action = obs.agent_id, obs.episode_id, obs.step, 1
    pub.publish(msg)
node.create_subscription(AgentObservation, topics.OBSERVATION, answer, OBSERVATION_QOS)
try:
    rclpy.spin(node)
except KeyboardInterrupt:
    pass
"""


# The floor of the standard loop: a node that takes the same standard messages (every unit's odometry, battery and
# joint states of one step) and answers a zero twist and a target pose once the step is complete; no provider, no
# policy. The agent node with the reference provider does the same work plus building the observation and the policy.
STANDARD_ECHO = """
import sys
from stsr_ros._rclpy import rclpy
from geometry_msgs.msg import PoseStamped, Twist
from nav_msgs.msg import Odometry
from sensor_msgs.msg import BatteryState, JointState
from stsr_ros import topics
from stsr_ros.qos import COMMAND_QOS, ROBOT_STATE_QOS
rclpy.init()
robot, units = sys.argv[1], sys.argv[2:]
node = rclpy.node.Node("standard_echo", namespace="/" + robot, start_parameter_services=False)  # as the agent
twist = node.create_publisher(Twist, topics.CMD_VEL, COMMAND_QOS)
pose = node.create_publisher(PoseStamped, topics.TARGET_POSE, COMMAND_QOS)
arrived = {}
def heard(msg):
    key = (msg.header.stamp.sec, msg.header.stamp.nanosec)
    arrived[key] = arrived.get(key, 0) + 1
    if arrived[key] == 3 * len(units):
        del arrived[key]
        answer = PoseStamped()
        answer.header.stamp = msg.header.stamp
        twist.publish(Twist())
        pose.publish(answer)
for unit in units:
    for role, kind in ((topics.ODOMETRY, Odometry), (topics.BATTERY, BatteryState), (topics.JOINT_STATES, JointState)):
        node.create_subscription(kind, topics.robot_topic(unit, role), heard, ROBOT_STATE_QOS)
try:
    rclpy.spin(node)
except KeyboardInterrupt:
    pass
"""


class Driver:
    """Plays the simulator for one robot and times each observation -> action."""

    def __init__(self, robot: str, agent_type: str, obs_size: int, n_actions: int) -> None:
        rclpy.init()
        self.node = rclpy.node.Node("bench_driver")
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.publisher = self.node.create_publisher(AgentObservation, robot_topic(robot, OBSERVATION), OBSERVATION_QOS)
        self.answers: list[tuple[int, int]] = []
        self.node.create_subscription(AgentAction, robot_topic(robot, ACTION), self._on_action, ACTION_QOS)
        self.robot, self.agent_type = robot, agent_type
        rng = np.random.default_rng(0)
        self.observation = rng.normal(size=obs_size).astype(np.float32).tolist()
        self.mask = [True] * n_actions
        self.episode = 0

    def _on_action(self, msg: AgentAction) -> None:
        self.answers.append((int(msg.episode_id), int(msg.step)))

    def _message(self, step: int) -> AgentObservation:
        msg = AgentObservation()
        msg.agent_id, msg.agent_type, msg.episode_id, msg.step = self.robot, self.agent_type, self.episode, step
        msg.observation, msg.action_mask = self.observation, self.mask
        return msg

    def round_trips(self, count: int, timeout: float = 1.0) -> list[float]:
        """Milliseconds from publish to the matching answer, one outstanding observation at a time."""
        self.episode += 1
        times = []
        for step in range(count):
            msg = self._message(step)
            key = (self.episode, step)
            started = time.perf_counter()
            self.publisher.publish(msg)
            deadline = started + timeout
            while key not in self.answers[-1:] and time.perf_counter() < deadline:
                self.executor.spin_once(timeout_sec=deadline - time.perf_counter())
            if key in self.answers[-1:]:
                times.append((time.perf_counter() - started) * 1e3)
        return times

    def first_answer_after(self, started: float, timeout: float) -> float | None:
        """Publish step 0 of a new episode every 10 ms until an answer comes; seconds since ``started``."""
        self.episode += 1
        deadline = time.monotonic() + timeout
        step = 0
        while time.monotonic() < deadline:
            self.publisher.publish(self._message(step))
            end = time.monotonic() + 0.01
            while time.monotonic() < end:
                self.executor.spin_once(timeout_sec=max(end - time.monotonic(), 0.0))
                if self.answers and self.answers[-1][0] == self.episode:
                    return time.monotonic() - started
            step += 1
        return None

    def close(self) -> None:
        self.node.destroy_node()
        rclpy.shutdown()


class StandardDriver:
    """Plays the robots' drivers for every unit of a scenario (one step's messages at a time) and times each step's
    messages -> the robot's cmd_vel and target_pose."""

    def __init__(self, driver: Driver, robot: str, scenario: str) -> None:
        from sim_node.core import SkirmishCore, describe_world
        from sim_node.ros.robot_world import RobotWorld

        self.node, self.executor = driver.node, driver.executor
        core = SkirmishCore(scenario, 1)
        core.reset([0])
        self.world = describe_world(core.scenario)
        self.units = [unit.name for unit in self.world.units]
        self.robot = robot
        # The simulator's own robot world: the messages are exactly what the sim node sends, and a step is answered
        # when it has decoded the robot's twist and target pose of that step.
        self.robot_world = RobotWorld(self.node, core, self._on_answer)
        self.answers: list[tuple[int, int]] = []
        self.episode = 0

    def _on_answer(self, agent: str, answer: AgentAction) -> None:
        if agent == self.robot:
            self.answers.append((int(answer.episode_id), int(answer.step)))

    def round_trips(self, count: int, timeout: float = 2.0) -> list[float]:
        """Milliseconds from publishing a step's messages to the robot's twist and target pose of that step."""
        self.episode += 1
        times = []
        for step in range(count):
            key = (self.episode, step)
            started = time.perf_counter()
            self.robot_world.publish(self.episode, step)
            deadline = started + timeout
            while key not in self.answers[-1:] and time.perf_counter() < deadline:
                self.executor.spin_once(timeout_sec=deadline - time.perf_counter())
            if key in self.answers[-1:]:
                times.append((time.perf_counter() - started) * 1e3)
        return times

    def first_answer_after(self, started: float, timeout: float) -> float | None:
        self.episode += 1
        deadline = time.monotonic() + timeout
        step = 0
        while time.monotonic() < deadline:
            self.robot_world.publish(self.episode, step)
            end = time.monotonic() + 0.05
            while time.monotonic() < end:
                self.executor.spin_once(timeout_sec=max(end - time.monotonic(), 0.0))
                if self.answers and self.answers[-1][0] == self.episode:
                    return time.monotonic() - started
            step += 1
        return None


def bench_standard_round_trip(export_dir: Path, samples: int, blocks: int, backend: str) -> dict[str, Any]:
    """The agent node on standard messages (reference provider + command adapter) against the bare echo of our
    messages and a bare echo of the same standard messages, in alternating blocks of the same run."""
    manifest = ExportManifest.read(export_dir)
    entry = manifest.types[0]
    robot = entry.agent_names[0]
    driver = Driver(robot, entry.type_name, entry.obs_size, entry.n_actions)
    standard = StandardDriver(driver, robot, manifest.scenario)
    world_file = Path(tempfile.mkdtemp()) / "world.json"
    standard.world.write(world_file)
    agent = _agent_argv(export_dir, robot, entry.type_name, backend)
    agent += ["-p", "observation_provider:=skirmish", "-p", f"world_file:={world_file}"]
    agent += ["-p", "observation_timeout_s:=30.0"]
    argvs = {
        "echo": [sys.executable, "-c", ECHO, robot],
        "standard_echo": [sys.executable, "-c", STANDARD_ECHO, robot, *standard.units],
        "agent_standard": agent,
    }
    results: dict[str, list[float]] = {name: [] for name in argvs}
    try:
        for block in range(blocks):
            order = list(argvs) if block % 2 == 0 else list(reversed(argvs))
            for name in order:
                loop = driver if name == "echo" else standard
                started = time.monotonic()
                process = subprocess.Popen(argvs[name], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                try:
                    if loop.first_answer_after(started, 60.0) is None:
                        raise RuntimeError(f"{name} did not answer within 60 s of its start")
                    loop.round_trips(200)  # warm-up
                    results[name] += loop.round_trips(samples // blocks)
                finally:
                    _stop(process)
                print(f"block {block} {name}: median {np.median(results[name]):.3f} ms", flush=True)
    finally:
        driver.close()
    stats = {name: _stats(values) for name, values in results.items()}
    return {
        "scenario": manifest.scenario,
        "type": entry.type_name,
        "obs_size": entry.obs_size,
        "units": len(standard.units),
        "messages_per_step": 3 * len(standard.units),
        "backend": backend,
        **stats,
        "median_ratio_agent_standard_to_standard_echo": stats["agent_standard"]["median_ms"]
        / stats["standard_echo"]["median_ms"],
        "median_ratio_agent_standard_to_echo": stats["agent_standard"]["median_ms"] / stats["echo"]["median_ms"],
        "median_ratio_standard_echo_to_echo": stats["standard_echo"]["median_ms"] / stats["echo"]["median_ms"],
        "p99_ratio_agent_standard_to_standard_echo": stats["agent_standard"]["p99_ms"]
        / stats["standard_echo"]["p99_ms"],
    }


def _agent_argv(export_dir: Path, robot: str, agent_type: str, backend: str = "auto") -> list[str]:
    return [
        sys.executable,
        "-m",
        "stsr_ros.agent_node",
        "--ros-args",
        "-r",
        f"__ns:=/{robot}",
        "-p",
        f"policy:={export_dir}",
        "-p",
        f"agent_type:={agent_type}",
        "-p",
        f"agent_id:={robot}",
        "-p",
        f"backend:={backend}",
    ]


def _stop(process: subprocess.Popen[bytes]) -> None:
    if process.poll() is None:
        process.send_signal(signal.SIGINT)
        try:
            process.wait(timeout=5)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError(f"no VmRSS for pid {pid}")


def _stats(samples: list[float]) -> dict[str, float]:
    values = np.asarray(samples)
    return {
        "samples": len(samples),
        "median_ms": float(np.median(values)),
        "p99_ms": float(np.percentile(values, 99)),
        "max_ms": float(values.max()),
    }


def bench_round_trip(export_dir: Path, samples: int, blocks: int, backend: str = "auto") -> dict[str, Any]:
    manifest = ExportManifest.read(export_dir)
    entry = manifest.types[0]
    robot = entry.agent_names[0]
    driver = Driver(robot, entry.type_name, entry.obs_size, entry.n_actions)
    results: dict[str, list[float]] = {"echo": [], "agent": []}
    footprint: dict[str, Any] = {}
    try:
        # The very first start of a process reads onnxruntime and rclpy from disk; it is reported on its own and the
        # blocks below measure starts with a warm file cache (what a robot that restarts a node sees).
        started = time.monotonic()
        process = subprocess.Popen(_agent_argv(export_dir, robot, entry.type_name, backend), stderr=subprocess.DEVNULL)
        try:
            footprint["agent_first_start_s"] = driver.first_answer_after(started, 60.0)
        finally:
            _stop(process)
        for block in range(blocks):
            # Alternate which process goes first, so that drift on a shared machine does not favour one.
            for name in ("echo", "agent") if block % 2 == 0 else ("agent", "echo"):
                argv = (
                    [sys.executable, "-c", ECHO, robot]
                    if name == "echo"
                    else _agent_argv(export_dir, robot, entry.type_name, backend)
                )
                started = time.monotonic()
                process = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                try:
                    cold = driver.first_answer_after(started, 30.0)
                    if cold is None:
                        raise RuntimeError(f"{name} did not answer within 30 s of its start")
                    driver.round_trips(200)  # warm-up
                    results[name] += driver.round_trips(samples // blocks)
                    footprint.setdefault(f"{name}_rss_mb", []).append(_rss_mb(process.pid))
                    footprint.setdefault(f"{name}_cold_start_s", []).append(cold)
                finally:
                    _stop(process)
                print(f"block {block} {name}: median {np.median(results[name]):.3f} ms", flush=True)
    finally:
        driver.close()
    echo, agent = _stats(results["echo"]), _stats(results["agent"])
    rss_mb = {name: float(np.median(footprint[f"{name}_rss_mb"])) for name in ("agent", "echo")}
    cold_s = {name: float(np.median(footprint[f"{name}_cold_start_s"])) for name in ("agent", "echo")}
    return {
        "type": entry.type_name,
        "obs_size": entry.obs_size,
        "backend": backend,
        "echo_floor": echo,
        "agent_node": agent,
        "median_ratio_to_floor": agent["median_ms"] / echo["median_ms"],
        "p99_ratio_to_floor": agent["p99_ms"] / echo["p99_ms"],
        "agent_rss_mb_median": rss_mb["agent"],
        "echo_rss_mb_median": rss_mb["echo"],
        "rss_ratio_to_floor": rss_mb["agent"] / rss_mb["echo"],
        "agent_cold_start_s_median": cold_s["agent"],
        "echo_cold_start_s_median": cold_s["echo"],
        "cold_start_ratio_to_floor": cold_s["agent"] / cold_s["echo"],
        "agent_first_start_s": footprint["agent_first_start_s"],
    }


def bench_round_trip_busy(
    export_dir: Path, samples: int, blocks: int, busy_processes: int, backend: str
) -> dict[str, Any]:
    """The round trip again while ``busy_processes`` Python busy loops compete for the cores."""
    busy = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(busy_processes)]
    try:
        return {"busy_processes": busy_processes, **bench_round_trip(export_dir, samples, blocks, backend)}
    finally:
        for process in busy:
            process.kill()
            process.wait()


def _team(
    export_dir: Path, scenario: str | None, episodes: int, seed: int, extra: list[str]
) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """Run the team launcher with the simulator; its summary and its per-step trace."""
    with tempfile.TemporaryDirectory() as tmp:
        summary, trace = Path(tmp) / "summary.json", Path(tmp) / "trace.jsonl"
        argv = [
            sys.executable,
            "-m",
            "stsr_ros.team",
            "--export",
            str(export_dir),
            "--with-sim",
            "--episodes",
            str(episodes),
            "--seed",
            str(seed),
            "--summary-file",
            str(summary),
            "--trace-file",
            str(trace),
            *extra,
        ]
        if scenario:
            argv += ["--scenario", scenario]
        subprocess.run(argv, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=900)
        lines = [json.loads(line) for line in trace.read_text().splitlines()]
        return json.loads(summary.read_text()), lines


def bench_big_team(export_dir: Path, episodes: int) -> dict[str, Any]:
    report, _ = _team(export_dir, "27m_vs_30m", episodes, 0, ["--step-period-s", "0.1", "--step-timeout-s", "0.1"])
    return {
        "scenario": "27m_vs_30m",
        "export_source_scenario": ExportManifest.read(export_dir).scenario,
        "robots": 27,
        "rate_hz": 10,
        "step_timeout_s": 0.1,
        "cores": os.cpu_count(),
        "episodes": report["episodes"],
        "steps": report["steps"],
        "missing_step_fraction": report["missing_step_fraction"],
        "missing_actions": report["missing_actions"],
        "agent_steps": report["agent_steps"],
        "step_round_trip_ms_median": report["step_round_trip_ms_median"],
        "step_round_trip_ms_p99": report["step_round_trip_ms_p99"],
    }


def bench_win_rate(run_dir: Path, export_dir: Path, episodes: int, seed: int) -> dict[str, Any]:
    from stsr_train.robots.export import greedy_reference

    seeds = [seed + k for k in range(episodes)]
    offline = greedy_reference(run_dir, seeds)
    dds, trace = _team(export_dir, None, episodes, seed, ["--step-timeout-s", "2.0"])
    steps = [line for line in trace if "actions" in line]
    agreeing = sum(
        line["actions"] == offline[line["episode"]].actions[line["step"]]
        for line in steps
        if line["step"] < offline[line["episode"]].length
    )
    return {
        "episodes": episodes,
        "seeds": [seeds[0], seeds[-1]],
        "dds_win_rate": dds["win_rate"],
        "offline_win_rate": float(np.mean([e.won for e in offline])),
        "dds_mean_return": dds["mean_return"],
        "offline_mean_return": float(np.mean([e.episode_return for e in offline])),
        "steps_with_identical_actions": f"{agreeing}/{sum(e.length for e in offline)}",
        "dds_steps": len(steps),
        "dds_missing_actions": dds["missing_actions"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--export", type=Path, required=True, help="export used for round trip and footprint")
    parser.add_argument("--team-export", type=Path, default=None, help="export with a 'marine' type for 27m_vs_30m")
    parser.add_argument("--run", type=Path, default=None, help="run directory of --export, for the win-rate check")
    parser.add_argument("--samples", type=int, default=4000)
    parser.add_argument("--blocks", type=int, default=4)
    parser.add_argument("--team-episodes", type=int, default=2)
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--busy-processes", type=int, default=0, help="also measure the round trip under N busy loops")
    parser.add_argument("--backend", choices=BACKENDS, default="auto", help="the agent's backend (its default: auto)")
    parser.add_argument(
        "--only-standard",
        action="store_true",
        help="only the standard-message round trip (provider + adapter against both echoes); writes "
        "bench/results/deploy_standard.json",
    )
    args = parser.parse_args()
    for key in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_DOMAIN_ID"):
        if key not in os.environ:
            parser.error(f"set {key} (e.g. ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID=77)")
    machine = {
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "load_average_1min_at_start": os.getloadavg()[0],
    }
    if args.only_standard:
        standard = bench_standard_round_trip(args.export, args.samples, args.blocks, args.backend)
        machine["load_average_1min_at_end"] = os.getloadavg()[0]
        out = RESULTS.with_name("deploy_standard.json")
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps({"command": " ".join(sys.argv), "machine": machine, "standard": standard}, indent=2))
        print(json.dumps(standard, indent=2))
        print(f"wrote {out}")
        return
    results: dict[str, Any] = {
        "command": " ".join(sys.argv),
        "machine": {
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
            "platform": platform.platform(),
            "load_average_1min_at_start": os.getloadavg()[0],
        },
        "round_trip": bench_round_trip(args.export, args.samples, args.blocks, args.backend),
    }
    print(json.dumps(results["round_trip"], indent=2), flush=True)
    if args.busy_processes > 0:
        results["round_trip_busy"] = bench_round_trip_busy(
            args.export, args.samples, args.blocks, args.busy_processes, args.backend
        )
        print(json.dumps(results["round_trip_busy"], indent=2), flush=True)
    if args.team_export is not None:
        results["team_27m_vs_30m_10hz"] = bench_big_team(args.team_export, args.team_episodes)
        print(json.dumps(results["team_27m_vs_30m_10hz"], indent=2), flush=True)
    if args.run is not None:
        results["win_rate_dds_vs_offline"] = bench_win_rate(args.run, args.export, args.episodes, 1000)
        print(json.dumps(results["win_rate_dds_vs_offline"], indent=2), flush=True)
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
