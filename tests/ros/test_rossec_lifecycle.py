"""No lifecycle request or observation can kill or silence a robot (issue 30, N3 and N4).

- N3: ``change_state(configure)`` sent to an *active* agent made it exit 1 with RCLError (rclpy's bug, fixed upstream
  in ros2/rclpy PR 1319). Over DDS, against a real agent process: invalid requests get ``success=False`` and the
  agent keeps answering. In process: every transition id and label from every state, repeated and concurrent, is
  answered and leaves the node in a primary state.
- N4: one observation with episode id 2^64-1 must not make every later real observation stale.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from stsr_ros._rclpy import rclpy

import numpy as np
import pytest
from lifecycle_msgs.msg import State, Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.executors import SingleThreadedExecutor
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.parameter import Parameter
from stsr_msgs.msg import AgentAction, AgentObservation

from stsr_ros.agent_node import AgentNode
from stsr_ros.qos import ACTION_QOS, OBSERVATION_QOS

if TYPE_CHECKING:
    from conftest import Processes, StartedProcess

pytestmark = pytest.mark.ros

ROBOT = "zealot_0"
OBS_SIZE, N_ACTIONS = 62, 9
PRIMARY_STATES = {
    State.PRIMARY_STATE_UNCONFIGURED,
    State.PRIMARY_STATE_INACTIVE,
    State.PRIMARY_STATE_ACTIVE,
    State.PRIMARY_STATE_FINALIZED,
}
# Every transition id lifecycle_msgs defines (including the error and destroy ones), ids nobody defines, and labels.
TRANSITION_IDS = (0, 1, 2, 3, 4, 5, 6, 7, 10, 11, 12, 13, 14, 20, 21, 42, 99, 255)
TRANSITION_LABELS = ("configure", "cleanup", "activate", "deactivate", "shutdown", "transition_success", "bogus")


def _observation(episode: int, step: int) -> AgentObservation:
    msg = AgentObservation()
    msg.agent_id, msg.agent_type, msg.episode_id, msg.step = ROBOT, "zealot", episode, step
    msg.observation = np.full(OBS_SIZE, 0.1, np.float32).tolist()
    msg.action_mask = [True] * N_ACTIONS
    return msg


class Manager:
    """A rogue lifecycle manager and simulator: change_state / get_state clients and the observation topic."""

    def __init__(self) -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.node.Node("rogue_manager", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.change = self.node.create_client(ChangeState, f"/{ROBOT}/agent/change_state")
        self.get_state = self.node.create_client(GetState, f"/{ROBOT}/agent/get_state")
        self.actions: list[AgentAction] = []
        self.publisher = self.node.create_publisher(AgentObservation, f"/{ROBOT}/observation", OBSERVATION_QOS)
        self.node.create_subscription(AgentAction, f"/{ROBOT}/action", self.actions.append, ACTION_QOS)

    def spin_until(self, condition: Callable[[], object], timeout: float, what: str, agent: StartedProcess) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if condition():
                return
            if agent.popen.poll() is not None:
                pytest.fail(f"the agent exited ({agent.popen.returncode}) waiting for {what}\n{agent.output()}")
            self.executor.spin_once(timeout_sec=0.05)
        pytest.fail(f"timed out waiting for {what}\n{agent.output()}")

    def call(self, client: Any, request: Any, agent: StartedProcess) -> Any:
        # A request sent before the client has matched the service is lost: wait for it (a loaded machine is slow).
        self.spin_until(client.service_is_ready, 60.0, f"the service of {request}", agent)
        future = client.call_async(request)
        self.spin_until(future.done, 30.0, f"an answer to {request}", agent)
        return future.result()

    def close(self) -> None:
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


@pytest.fixture
def manager() -> Iterator[Manager]:
    started = Manager()
    try:
        yield started
    finally:
        started.close()


def _change(transition_id: int = 0, label: str = "") -> ChangeState.Request:
    request = ChangeState.Request()
    request.transition.id, request.transition.label = transition_id, label
    return request


def test_invalid_transition_requests_to_an_active_agent_are_refused_and_it_keeps_answering(
    processes: Processes, manager: Manager, export_dir: Path
) -> None:
    """Failed on the code of 2026-12-20: the first configure made the agent exit 1 (RCLError in change_state)."""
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
            f"agent_id:={ROBOT}",
            "-p",
            "backend:=numpy",
        ],
    )
    manager.spin_until(
        lambda: manager.change.service_is_ready() and manager.publisher.get_subscription_count() > 0,
        60.0,
        "the agent's services and subscription",
        agent,
    )
    manager.spin_until(
        lambda: (
            manager.call(manager.get_state, GetState.Request(), agent).current_state.id == State.PRIMARY_STATE_ACTIVE
        ),
        30.0,
        "the agent to be active",
        agent,
    )
    refused = [
        _change(Transition.TRANSITION_CONFIGURE),
        _change(Transition.TRANSITION_CONFIGURE),
        _change(Transition.TRANSITION_ACTIVATE),
        _change(Transition.TRANSITION_CLEANUP),
        _change(99),
        _change(label="configure"),
        _change(label="bogus"),
    ]
    for request in refused:
        assert manager.call(manager.change, request, agent).success is False
    assert manager.call(manager.get_state, GetState.Request(), agent).current_state.id == State.PRIMARY_STATE_ACTIVE
    manager.spin_until(lambda: manager.node.count_publishers(f"/{ROBOT}/action") > 0, 30.0, "the action topic", agent)
    for step in range(3):
        manager.publisher.publish(_observation(4, step))
        manager.spin_until(lambda s=step: manager.actions and manager.actions[-1].step == s, 15.0, "an answer", agent)
    assert agent.popen.poll() is None, agent.output()
    assert "lifecycle request 'id 1' refused in state 'active'" in agent.stderr() + agent.stdout()


# --- in process: every transition from every state ----------------------------------------------------------------


def _agent(context: rclpy.Context, export_dir: Path, namespace: str = f"/{ROBOT}", **parameters: object) -> AgentNode:
    overrides = [
        Parameter("policy", value=str(export_dir)),
        Parameter("agent_id", value=ROBOT),
        Parameter("autostart", value=False),
        Parameter("backend", value="numpy"),
        Parameter("log_throttle_s", value=3600.0),
    ]
    overrides += [Parameter(name, value=value) for name, value in parameters.items()]
    return AgentNode(context=context, namespace=namespace, parameter_overrides=overrides)


def _drive_to(node: AgentNode, state: int) -> None:
    steps = {
        State.PRIMARY_STATE_UNCONFIGURED: (),
        State.PRIMARY_STATE_INACTIVE: (node.trigger_configure,),
        State.PRIMARY_STATE_ACTIVE: (node.trigger_configure, node.trigger_activate),
        State.PRIMARY_STATE_FINALIZED: (node.trigger_shutdown,),
    }[state]
    for step in steps:
        step()


def _state(node: AgentNode) -> int:
    return int(node._state_machine.current_state[0])


@pytest.mark.parametrize("start", sorted(PRIMARY_STATES))
def test_every_transition_from_every_state_is_answered_repeated_and_concurrent(
    ros_context: rclpy.Context, export_dir: Path, start: int
) -> None:
    """Each request of every id and label, sent 3 times at once, from each primary state: the executor never raises
    (RCLError from change_state failed this before the guard), every request is answered, the node ends in a primary
    state, and a refused request leaves the state unchanged."""
    requests = [_change(i) for i in TRANSITION_IDS] + [_change(label=label) for label in TRANSITION_LABELS]
    client_node = rclpy.node.Node("fuzz_manager", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    try:
        for request in requests:
            node = _agent(ros_context, export_dir)
            try:
                _drive_to(node, start)
                executor.add_node(node)
                executor.add_node(client_node)
                client = client_node.create_client(ChangeState, f"/{ROBOT}/agent/change_state")
                deadline = time.monotonic() + 30.0
                while not client.service_is_ready() and time.monotonic() < deadline:
                    executor.spin_once(timeout_sec=0.05)
                before = _state(node)
                futures = [client.call_async(request) for _ in range(3)]
                deadline = time.monotonic() + 30.0
                while not all(f.done() for f in futures) and time.monotonic() < deadline:
                    executor.spin_once(timeout_sec=0.05)
                assert all(f.done() for f in futures), f"unanswered {request.transition}"
                assert _state(node) in PRIMARY_STATES
                if not any(f.result().success for f in futures):
                    assert _state(node) == before, request.transition
                client_node.destroy_client(client)
            finally:
                executor.remove_node(node)
                executor.remove_node(client_node)
                node.destroy_node()
    finally:
        client_node.destroy_node()


# --- N4: extreme episode ids --------------------------------------------------------------------------------------


def test_one_packet_with_the_largest_episode_id_does_not_silence_the_robot(
    ros_context: rclpy.Context, export_dir: Path
) -> None:
    """Failed on the code of 2026-12-20: after episode 2^64-1, every real observation was dropped as stale."""
    node = _agent(ros_context, export_dir)
    try:
        node.trigger_configure()
        node.trigger_activate()
        assert node.handle_observation(_observation(5, 0)) is not None
        assert node.handle_observation(_observation(2**64 - 1, 2**32 - 1)) is None  # the rogue packet
        answers = [node.handle_observation(_observation(5, step)) for step in range(1, 20)]
        assert [answer.step if answer is not None else None for answer in answers] == list(range(1, 20))
        assert node.handle_observation(_observation(6, 0)) is not None  # the next real episode opens as before
        assert (node.counters["implausible_episode"], node.counters["stale_episode"]) == (1, 0)
        # A simulator that really jumped far ahead is adopted once consecutive steps of it confirm the jump.
        far = 6 + 10**6
        assert [node.handle_observation(_observation(far, step)) is None for step in range(4)] == [
            True,
            True,
            False,
            False,
        ]
        assert node.counters["implausible_episode"] == 3
    finally:
        node.destroy_node()


@pytest.mark.parametrize("rogue", [(2**64 - 1, 2**32 - 1), (7, 0)])
def test_a_rogue_packet_before_the_first_real_observation_costs_two_steps_not_the_run(
    ros_context: rclpy.Context, export_dir: Path, rogue: tuple[int, int]
) -> None:
    """Failed before: the first episode seen is adopted at once (nothing to compare it with), so a rogue packet that
    came first made every real observation stale until the simulator passed its id. Now the real stream below an
    unconfirmed first episode replaces it after 3 consecutive steps."""
    node = _agent(ros_context, export_dir)
    try:
        node.trigger_configure()
        node.trigger_activate()
        assert node.handle_observation(_observation(*rogue)) is not None  # adopted: it is the first thing seen
        answers = [node.handle_observation(_observation(0, step)) for step in range(20)]
        assert [answer is not None for answer in answers] == [False, False] + [True] * 18
        assert [answer.episode_id for answer in answers[2:] if answer is not None] == [0] * 18
        assert node.counters["stale_episode"] == 2
        # A confirmed episode is not replaced: a late stream of an older episode stays stale.
        assert node.handle_observation(_observation(1, 0)) is not None  # the next episode opens, unconfirmed
        assert node.handle_observation(_observation(1, 1)) is not None  # episode 1 confirmed
        stale = [node.handle_observation(_observation(0, step)) for step in range(20, 25)]
        assert stale == [None] * 5
        assert node.counters["stale_episode"] == 7
    finally:
        node.destroy_node()


def test_someone_elses_requests_cannot_spend_the_team_launchers_restarts(
    processes: Processes, manager: Manager, export_dir: Path
) -> None:
    """Failed on the code of 2026-12-20: six configure requests used up zealot_0's restarts (each one killed it)."""
    team = processes.start(
        "team",
        [
            sys.executable,
            "-m",
            "stsr_ros.team",
            "--export",
            str(export_dir),
            "--agent-param",
            "backend:=numpy",
            "--max-restarts",
            "5",
        ],
    )
    manager.spin_until(manager.change.service_is_ready, 60.0, "zealot_0's lifecycle services", team)
    manager.spin_until(
        lambda: (
            manager.call(manager.get_state, GetState.Request(), team).current_state.id == State.PRIMARY_STATE_ACTIVE
        ),
        60.0,
        "zealot_0 to be active",
        team,
    )
    for _ in range(6):
        assert manager.call(manager.change, _change(Transition.TRANSITION_CONFIGURE), team).success is False
    assert manager.call(manager.get_state, GetState.Request(), team).current_state.id == State.PRIMARY_STATE_ACTIVE
    time.sleep(1.0)  # a death would be seen by the launcher's next poll (0.1 s)
    assert "exited with code" not in team.stderr(), team.output()
    assert "restart" not in team.stderr()


def test_an_agent_in_the_root_namespace_is_refused_with_why_not_silently(
    ros_context: rclpy.Context, export_dir: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    """In the root namespace the agent's own counters topic would be /diagnostics, the standard DiagnosticArray
    topic: creating it raised RCLError inside configure, which rclpy's lifecycle swallowed, so `autostart` exited 2
    with no line at all. Now configure says why and the node stays unconfigured."""
    logged = _configure_fails(_agent(ros_context, export_dir, namespace="/"), capfd)
    assert f"run it in the robot's namespace: -r __ns:=/{ROBOT}" in logged


def test_an_exception_inside_configure_is_logged_and_leaves_the_node_unconfigured(
    ros_context: rclpy.Context, export_dir: Path, capfd: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    node = _agent(ros_context, export_dir)

    def refuse(*_args: object, **_kwargs: object) -> None:
        raise RuntimeError("middleware refused the endpoint")

    monkeypatch.setattr(node, "create_lifecycle_publisher", refuse)
    logged = _configure_fails(node, capfd)
    assert "configure failed (RuntimeError: middleware refused the endpoint)" in logged


def _configure_fails(node: AgentNode, capfd: pytest.CaptureFixture[str]) -> str:
    """Configure ``node``, which must refuse and stay unconfigured; what it logged."""
    try:
        assert node.trigger_configure() == TransitionCallbackReturn.FAILURE
        assert _state(node) == State.PRIMARY_STATE_UNCONFIGURED
    finally:
        node.destroy_node()
    logged = capfd.readouterr()
    return logged.out + logged.err
