"""The agent node over DDS, in its own process: bad input never crashes it, each fault gets a safe answer where
one is owed, one rate-limited log line and a counter on diagnostics; a policy failing its sha256 leaves the robot in
fallback mode instead of down."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

from stsr_ros._rclpy import rclpy

import numpy as np
import pytest
from rclpy.executors import SingleThreadedExecutor
from stsr_msgs.msg import AgentAction, AgentDiagnostics, AgentObservation

from stsr_ros.qos import ACTION_QOS, DIAGNOSTICS_QOS, OBSERVATION_QOS

if TYPE_CHECKING:
    from conftest import Processes, StartedProcess

pytestmark = pytest.mark.ros

ROBOT = "zealot_0"
OBS_SIZE, N_ACTIONS, STOP = 62, 9, 1


class Probe:
    """Plays the simulator for one robot: publishes observations, collects actions and diagnostics."""

    def __init__(self) -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.node.Node("probe", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.actions: list[AgentAction] = []
        self.diagnostics: list[AgentDiagnostics] = []
        self.publisher = self.node.create_publisher(AgentObservation, f"/{ROBOT}/observation", OBSERVATION_QOS)
        self.node.create_subscription(AgentAction, f"/{ROBOT}/action", self.actions.append, ACTION_QOS)
        self.node.create_subscription(
            AgentDiagnostics, f"/{ROBOT}/diagnostics", self.diagnostics.append, DIAGNOSTICS_QOS
        )

    def spin_until(self, condition: object, timeout: float, what: str, agent: StartedProcess) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if condition():  # type: ignore[operator]
                return
            self.executor.spin_once(timeout_sec=0.05)
        pytest.fail(f"timed out waiting for {what}\n{agent.output()}")

    def send(
        self,
        step: int,
        *,
        obs: np.ndarray | None = None,
        mask: list[bool] | None = None,
        agent_id: str = ROBOT,
        episode: int = 7,
    ) -> None:
        msg = AgentObservation()
        msg.agent_id, msg.agent_type, msg.episode_id, msg.step = agent_id, "zealot", episode, step
        msg.observation = (obs if obs is not None else np.full(OBS_SIZE, 0.1, np.float32)).tolist()
        msg.action_mask = mask if mask is not None else [True] * N_ACTIONS
        self.publisher.publish(msg)

    def close(self) -> None:
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


@pytest.fixture
def probe() -> Iterator[Probe]:
    started = Probe()
    try:
        yield started
    finally:
        started.close()


def _start_agent(processes: Processes, export_dir: Path, backend: str = "numpy") -> StartedProcess:
    return processes.start(
        "agent",
        [
            sys.executable,
            "-m",
            "stsr_ros.agent_node",
            "--ros-args",
            "-r",
            f"__ns:=/{ROBOT}",
            "-p",
            f"policy:={export_dir}",
            "-p",
            "agent_type:=zealot",
            "-p",
            f"agent_id:={ROBOT}",
            "-p",
            "diagnostics_period_s:=0.2",
            "-p",
            "log_throttle_s:=60.0",
            "-p",
            f"backend:={backend}",
        ],
    )


def _connect(probe: Probe, agent: StartedProcess) -> None:
    probe.spin_until(
        lambda: probe.publisher.get_subscription_count() > 0 and probe.node.count_publishers(f"/{ROBOT}/action") > 0,
        30.0,
        "the agent to connect",
        agent,
    )
    probe.spin_until(lambda: probe.diagnostics, 30.0, "the first diagnostics", agent)


def _answer(probe: Probe, agent: StartedProcess, step: int) -> AgentAction:
    probe.spin_until(
        lambda: probe.actions and probe.actions[-1].step == step, 10.0, f"the answer to step {step}", agent
    )
    return probe.actions[-1]


def test_bad_input_gets_safe_answers_counters_and_one_log_line_per_kind(
    processes: Processes, probe: Probe, export_dir: Path
) -> None:
    agent = _start_agent(processes, export_dir)
    _connect(probe, agent)
    probe.send(0)
    first = _answer(probe, agent, 0)
    assert (first.agent_id, first.episode_id, first.fallback) == (ROBOT, 7, False)
    for step in (1, 2):  # twice: the second is counted but not logged again
        probe.send(step, obs=np.zeros(5, np.float32))
        assert (_answer(probe, agent, step).action, probe.actions[-1].fallback) == (STOP, True)
    nan_obs = np.full(OBS_SIZE, 0.1, np.float32)
    nan_obs[3] = np.nan
    probe.send(3, obs=nan_obs)
    assert (_answer(probe, agent, 3).action, probe.actions[-1].fallback) == (STOP, True)
    probe.send(4, mask=[False] * N_ACTIONS)
    assert (_answer(probe, agent, 4).action, probe.actions[-1].fallback) == (STOP, True)
    probe.send(5, mask=[True] * 3)
    assert (_answer(probe, agent, 5).action, probe.actions[-1].fallback) == (STOP, True)
    probe.send(6)
    sixth = _answer(probe, agent, 6)
    assert not sixth.fallback
    answers_before = len(probe.actions)
    probe.send(7, agent_id="stalker_0")  # not ours: nothing owed
    probe.send(6)  # repeated: the same answer again, state not advanced
    probe.send(2)  # older than the last step: ignored
    probe.send(9)  # a gap: answered, and counted
    _answer(probe, agent, 9)
    assert [(a.step, a.action, a.fallback) for a in probe.actions[answers_before:]] == [
        (6, sixth.action, False),
        (9, probe.actions[-1].action, False),
    ]
    expected = {
        "bad_observation_size": 2,
        "non_finite_observation": 1,
        "empty_action_mask": 1,
        "bad_action_mask_size": 1,
        "foreign_observations": 1,
        "repeated_steps": 1,
        "out_of_order_steps": 1,
        "skipped_steps": 1,
        "fallbacks": 5,
        "actions_sent": 9,
        "episodes": 1,
    }

    def counters() -> dict[str, int]:
        last = probe.diagnostics[-1]
        return dict(zip(last.counter_names, (int(v) for v in last.counter_values), strict=True))

    probe.spin_until(lambda: all(counters()[k] == v for k, v in expected.items()), 10.0, f"counters {expected}", agent)
    assert agent.popen.poll() is None, agent.output()
    log = agent.stderr() + agent.stdout()
    assert log.count("[bad_observation_size] observation of length 5 for type 'zealot', which observes 62") == 1
    assert log.count("[non_finite_observation]") == 1
    assert "[foreign_observations] observation for agent 'stalker_0' arrived at agent 'zealot_0'" in log


def test_new_episode_resets_the_recurrent_state(processes: Processes, probe: Probe, export_dir: Path) -> None:
    agent = _start_agent(processes, export_dir)
    _connect(probe, agent)
    rng = np.random.default_rng(1)
    observations = rng.normal(size=(6, OBS_SIZE)).astype(np.float32)
    runs = []
    for episode in (1, 2):
        for step, obs in enumerate(observations):
            probe.send(step, obs=obs, episode=episode)
            _answer(probe, agent, step)
        runs.append([a.action for a in probe.actions[-len(observations) :]])
    assert runs[0] == runs[1]


@pytest.mark.parametrize(("backend", "policy_file"), [("numpy", "weights"), ("onnxruntime", "graph")])
def test_policy_failing_its_sha256_leaves_the_robot_in_fallback_mode(  # noqa: PLR0917
    processes: Processes, probe: Probe, export_dir: Path, tmp_path: Path, backend: str, policy_file: str
) -> None:
    broken = tmp_path / "broken"
    shutil.copytree(export_dir, broken)
    damaged = broken / ("zealot.npz" if backend == "numpy" else "zealot.onnx")
    data = damaged.read_bytes()
    damaged.write_bytes(bytes([data[0] ^ 0xFF]) + data[1:])
    agent = _start_agent(processes, broken, backend)
    _connect(probe, agent)
    probe.send(0)
    answer = _answer(probe, agent, 0)
    assert (answer.action, answer.fallback) == (STOP, True)
    probe.spin_until(
        lambda: (
            "sha256" in probe.diagnostics[-1].last_error
            and dict(zip(probe.diagnostics[-1].counter_names, probe.diagnostics[-1].counter_values, strict=True))[
                "policy_unavailable"
            ]
            >= 1
        ),
        10.0,
        "policy_unavailable on diagnostics",
        agent,
    )
    assert agent.popen.poll() is None
    assert f"[policy_unavailable] fallback mode, every answer is stop: {policy_file}" in agent.stderr() + agent.stdout()


def _counters(probe: Probe) -> dict[str, int]:
    last = probe.diagnostics[-1]
    return dict(zip(last.counter_names, (int(v) for v in last.counter_values), strict=True))


def test_a_finite_but_huge_observation_gets_a_flagged_mask_valid_answer_and_a_clean_state(
    processes: Processes, probe: Probe, export_dir: Path
) -> None:
    """All values 3.4e38 are finite, pass the input check, and made Q and the GRU state NaN: the old node then sent
    action 0 (no_op, which the mask forbids) with fallback=false at that step and every later one."""
    agent = _start_agent(processes, export_dir)
    _connect(probe, agent)
    mask = [False] + [True] * (N_ACTIONS - 1)  # no_op forbidden, as for a live unit
    rng = np.random.default_rng(5)
    observations = rng.normal(size=(4, OBS_SIZE)).astype(np.float32)
    for step, obs in enumerate(observations):
        probe.send(step, obs=obs, mask=mask, episode=1)
        _answer(probe, agent, step)
    undisturbed = [a.action for a in probe.actions[-len(observations) :]]
    probe.send(0, obs=np.full(OBS_SIZE, 3.4e38, np.float32), mask=mask, episode=2)
    huge = _answer(probe, agent, 0)
    assert (huge.action, huge.fallback) == (STOP, True)
    for step, obs in enumerate(observations[1:], start=1):  # the state was reset: the episode goes on as a fresh one
        probe.send(step, obs=obs, mask=mask, episode=2)
        answer = _answer(probe, agent, step)
        assert mask[answer.action], answer
        assert not answer.fallback, answer
    probe.send(0, obs=observations[0], mask=mask, episode=3)
    assert _answer(probe, agent, 0).action == undisturbed[0]
    probe.spin_until(lambda: _counters(probe)["non_finite_output"] == 1, 10.0, "non_finite_output=1", agent)
    assert "non_finite_output" in probe.diagnostics[-1].last_error
    assert "[non_finite_output] type 'zealot': the policy output is not finite" in agent.stderr() + agent.stdout()


def test_late_messages_of_an_older_episode_or_step_zero_do_not_reset_the_recurrent_state(
    processes: Processes, probe: Probe, export_dir: Path
) -> None:
    agent = _start_agent(processes, export_dir)
    _connect(probe, agent)
    rng = np.random.default_rng(2)
    observations = rng.normal(size=(6, OBS_SIZE)).astype(np.float32)
    for step, obs in enumerate(observations):  # the undisturbed episode
        probe.send(step, obs=obs, episode=4)
        _answer(probe, agent, step)
    undisturbed = [a.action for a in probe.actions[-len(observations) :]]
    answers_before = len(probe.actions)
    for step, obs in enumerate(observations):
        probe.send(step, obs=obs, episode=5)
        _answer(probe, agent, step)
        if step == 2:
            probe.send(3, obs=observations[3], episode=4)  # a delayed observation of the previous episode
            probe.send(0, obs=observations[0], episode=5)  # a late duplicate of step 0
    assert [(a.episode_id, a.step) for a in probe.actions[answers_before:]] == [(5, s) for s in range(6)]
    assert [a.action for a in probe.actions[answers_before:]] == undisturbed
    probe.spin_until(
        lambda: (
            _counters(probe)["episodes"] == 2
            and _counters(probe)["stale_episode"] == 1
            and _counters(probe)["out_of_order_steps"] == 1
        ),
        10.0,
        "episodes=2, stale_episode=1, out_of_order_steps=1",
        agent,
    )


def test_a_restarted_simulator_may_start_again_at_episode_zero(
    processes: Processes, probe: Probe, export_dir: Path
) -> None:
    """Episode ids only move forward, except after the observation topic's writer left (the simulator exited)."""
    agent = _start_agent(processes, export_dir)
    _connect(probe, agent)
    probe.send(0, episode=9)
    _answer(probe, agent, 0)
    probe.node.destroy_publisher(probe.publisher)
    probe.spin_until(lambda: probe.node.count_publishers(f"/{ROBOT}/observation") == 0, 10.0, "unmatch", agent)
    time.sleep(0.5)  # the agent's matched event arrives on its own executor
    probe.publisher = probe.node.create_publisher(AgentObservation, f"/{ROBOT}/observation", OBSERVATION_QOS)
    _connect(probe, agent)
    probe.send(0, episode=0)
    probe.spin_until(lambda: len(probe.actions) == 2, 10.0, "the answer to episode 0", agent)
    assert probe.actions[-1].episode_id == 0
    probe.send(0, episode=1)
    probe.spin_until(lambda: len(probe.actions) == 3, 10.0, "the answer to episode 1", agent)
    probe.send(1, episode=0)  # a lower id again, with no writer gone in between: stale
    probe.send(1, episode=1)
    assert (_answer(probe, agent, 1).episode_id, len(probe.actions)) == (1, 4)
    probe.spin_until(
        lambda: _counters(probe)["episodes"] == 3 and _counters(probe)["stale_episode"] == 1,
        10.0,
        "episodes=3, stale_episode=1",
        agent,
    )


@pytest.mark.parametrize(
    ("damage", "reason"),
    [
        ("manifest_not_utf8", "UnicodeDecodeError"),
        ("graph_not_onnx_with_matching_sha256", "onnxruntime cannot load it"),
        ("weights_not_npz_with_matching_sha256", "cannot be read as an npz of arrays"),
    ],
)
def test_a_policy_that_cannot_be_loaded_leaves_the_robot_up_in_fallback_mode(  # noqa: PLR0917
    processes: Processes, probe: Probe, export_dir: Path, tmp_path: Path, damage: str, reason: str
) -> None:
    """Both made the old node exit 2 without a log line (and crash-loop under the team launcher)."""
    broken = tmp_path / "broken"
    shutil.copytree(export_dir, broken)
    manifest_path = broken / "manifest.json"
    if damage == "manifest_not_utf8":
        manifest_path.write_bytes(manifest_path.read_bytes().replace(b'"r"', b'"\xff\xfe"', 1))
    else:
        suffix, field = ("onnx", "sha256") if damage.startswith("graph") else ("npz", "weights_sha256")
        policy_file = broken / f"zealot.{suffix}"
        policy_file.write_bytes(b"not a policy file")
        digest = hashlib.sha256(policy_file.read_bytes()).hexdigest()
        manifest = json.loads(manifest_path.read_text())
        for entry in manifest["types"]:
            if entry["type_name"] == "zealot":
                entry[field] = digest
        manifest_path.write_text(json.dumps(manifest))
    agent = _start_agent(processes, broken, "onnxruntime" if damage.startswith("graph") else "numpy")
    _connect(probe, agent)
    probe.send(0, mask=[True] * N_ACTIONS)
    assert (_answer(probe, agent, 0).action, probe.actions[-1].fallback) == (STOP, True)
    probe.send(1, mask=[True, False] + [True] * (N_ACTIONS - 2))  # stop forbidden: the first allowed action
    assert (_answer(probe, agent, 1).action, probe.actions[-1].fallback) == (0, True)
    probe.spin_until(
        lambda: _counters(probe)["policy_unavailable"] == 2 and reason in probe.diagnostics[-1].last_error,
        10.0,
        "policy_unavailable=2 and the reason in last_error",
        agent,
    )
    assert agent.popen.poll() is None, agent.output()
    log = agent.stderr() + agent.stdout()
    assert log.count("[policy_unavailable] fallback mode, every answer is stop:") == 1, log
    assert str(broken) in log
    assert reason in log


def _cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def test_a_zero_diagnostics_period_is_refused_instead_of_busy_looping(
    processes: Processes, probe: Probe, export_dir: Path
) -> None:
    agent = processes.start(
        "agent",
        [
            sys.executable,
            "-m",
            "stsr_ros.agent_node",
            "--ros-args",
            "-r",
            f"__ns:=/{ROBOT}",
            "-p",
            f"policy:={export_dir}",
            "-p",
            "agent_type:=zealot",
            "-p",
            "diagnostics_period_s:=0.0",
        ],
    )
    _connect(probe, agent)
    before = _cpu_seconds(agent.popen.pid)
    time.sleep(3.0)
    used = _cpu_seconds(agent.popen.pid) - before
    assert used < 1.0, f"the agent used {used:.2f} s of CPU in 3 s idle: the diagnostics timer busy-loops"
    assert "parameter diagnostics_period_s=0.0 must be > 0; using 1.0 s" in agent.stderr() + agent.stdout()


@pytest.mark.parametrize("parameter_services", [False, True])
def test_parameter_services_only_when_asked_for(export_dir: Path, parameter_services: bool) -> None:
    """Issue 15: rclpy's six parameter services were in every wait of the agent's executor; the lifecycle services
    (``ros2 lifecycle``, team.launch.py) stay in any case."""
    from rclpy.parameter import Parameter

    from stsr_ros.agent_node import AgentNode

    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = AgentNode(
            context=context,
            namespace=f"/{ROBOT}",
            parameter_overrides=[
                Parameter("policy", value=str(export_dir)),
                Parameter("parameter_services", value=parameter_services),
            ],
        )
        names = {service.srv_name.rsplit("/", 1)[-1] for service in node.services}
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
    parameter_names = {
        "describe_parameters",
        "get_parameter_types",
        "get_parameters",
        "list_parameters",
        "set_parameters",
        "set_parameters_atomically",
    }
    assert (parameter_names <= names) is parameter_services
    assert not parameter_services or len(parameter_names & names) == 6
    assert {"change_state", "get_state", "get_available_states", "get_available_transitions"} <= names
