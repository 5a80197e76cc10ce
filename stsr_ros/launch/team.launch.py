"""``ros2 launch`` face of ``python -m stsr_ros.team``, for a full ROS 2 Jazzy install.

    ros2 launch stsr_ros team.launch.py export:=<export dir> [scenario:=MMM2] [with_sim:=true] \
        [episodes:=10] [seed:=0] [step_timeout_s:=1.0] [step_period_s:=0.0] [with_recorder:=<bag dir>]

The same processes as the launcher: the robots come from ``stsr_ros.team.team_members`` (one ``stsr_ros agent`` per
robot in its namespace, respawned when it exits, like the launcher's supervision), plus the ``sim_node sim``
simulator (its exit shuts the launch down) and the ``stsr_ros recorder`` when asked for (the simulator then waits
for its subscriptions before episode 0).

Each agent is a launch_ros ``LifecycleNode`` with ``autostart:=false``, driven by lifecycle events as ros2/demos'
lifecycle launch does: once its process is up (it logs ``AWAITING_CONFIGURE`` when its lifecycle services exist; also
after a respawn) it is asked to *configure*, and when it reaches *inactive* from *configuring* an
``OnStateTransition`` handler asks it to *activate*. A hand-made ``ros2 lifecycle set ... deactivate`` is left alone
(that reaches inactive from deactivating).

The requests are this file's own ``change_state`` calls, not launch_ros' ``ChangeState`` event: that sends one request
and waits for its answer without end, and after a respawn the killed process's server stays in the graph until its
DDS lease ends, so ``wait_for_service`` passes at once and the request can reach only the dead server (seen in tests,
also with a fixed delay before the request: the respawned agent was never configured). Here a request that gets no
answer in ``ATTEMPT_S`` is sent again, until ``GIVE_UP_S``; a repeat that the node refuses because an earlier one got
through (it is past *unconfigured* already) is not an error, which the node's ``get_state`` tells apart.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import launch.logging
from launch import LaunchContext, LaunchDescription
from launch.actions import (
    DeclareLaunchArgument,
    EmitEvent,
    LogInfo,
    OpaqueFunction,
    RegisterEventHandler,
    TimerAction,
)
from launch.event_handlers import OnProcessExit, OnProcessIO
from launch.events import Shutdown
from launch.events.process import ProcessIO
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import LifecycleNode, Node
from launch_ros.event_handlers import OnStateTransition
from launch_ros.ros_adapters import get_ros_node
from lifecycle_msgs.msg import State, Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.client import Client

from stsr_ros._params import AWAITING_CONFIGURE
from stsr_ros.export_manifest import ExportManifest
from stsr_ros.sim_parameters import LAUNCHER_PASSES, sim_parameter
from stsr_ros.team import team_members

RESPAWN_CONFIGURE_DELAY_S = 2.0
ATTEMPT_S = 5.0
GIVE_UP_S = 120.0

ARGUMENTS = {
    "export": ("", "export directory written by `python -m stsr_train export`"),
    "scenario": ("", "scenario whose robots to start (default: the export's)"),
    "with_sim": ("false", "also run the simulator node"),
    "with_recorder": ("", "also record the team into this bag directory"),
    # The simulator's own parameters, with its defaults and meaning (stsr_ros/sim_parameters.py).
    **{
        name: (str(sim_parameter(name).default), f"simulator: {sim_parameter(name).description}")
        for name in LAUNCHER_PASSES
    },
}


def _answer(client: Client, request: Any, timeout_s: float, context: LaunchContext) -> Any | None:
    """The service's answer to one request, or None when none came in ``timeout_s`` (or the launch shuts down)."""
    answered = threading.Event()
    future = client.call_async(request)
    future.add_done_callback(lambda _: answered.set())
    deadline = time.monotonic() + timeout_s
    while not answered.wait(min(1.0, max(deadline - time.monotonic(), 0.0))):
        if context.is_shutdown or time.monotonic() >= deadline:
            client.remove_pending_request(future)
            return None
    return future.result()


# transition -> (its name, the states that show an earlier request for it went through)
_TRANSITIONS = {
    Transition.TRANSITION_CONFIGURE: ("configure", {State.PRIMARY_STATE_INACTIVE, State.PRIMARY_STATE_ACTIVE}),
    Transition.TRANSITION_ACTIVATE: ("activate", {State.PRIMARY_STATE_ACTIVE}),
}


class _LifecycleClient:
    """One agent's ``change_state`` and ``get_state`` clients, made once: a new client's endpoints would need
    discovering again before its first request could arrive."""

    def __init__(self, agent_id: str) -> None:
        self.agent_id = agent_id
        self._clients: tuple[Client, Client] | None = None
        self._logger = launch.logging.get_logger("launch.user")

    def request(self, transition_id: int) -> OpaqueFunction:
        """An action that asks for ``transition_id`` in the background, again while no answer comes."""

        def start(context: LaunchContext) -> None:
            if self._clients is None:  # made on the launch loop's thread, as launch_ros makes its own
                node = get_ros_node(context)
                self._clients = (
                    node.create_client(ChangeState, f"/{self.agent_id}/agent/change_state"),
                    node.create_client(GetState, f"/{self.agent_id}/agent/get_state"),
                )
            future = context.asyncio_loop.run_in_executor(None, self._call, transition_id, *self._clients, context)
            context.add_completion_future(future)

        return OpaqueFunction(function=start)

    def _call(self, transition_id: int, change: Client, get_state: Client, context: LaunchContext) -> None:
        label, done_states = _TRANSITIONS[transition_id]
        who = f"agent {self.agent_id!r}"
        request = ChangeState.Request()
        request.transition.id = transition_id
        give_up = time.monotonic() + GIVE_UP_S
        attempt = 0
        while not context.is_shutdown and time.monotonic() < give_up:
            if not change.wait_for_service(timeout_sec=1.0):
                continue
            attempt += 1
            response = _answer(change, request, ATTEMPT_S, context)
            if response is None:
                if not context.is_shutdown:
                    self._logger.warning(f"{who}: {label} request {attempt} got no answer in {ATTEMPT_S} s; retrying")
                continue
            if response.success:
                return
            state = _answer(get_state, GetState.Request(), ATTEMPT_S, context)
            now = "unknown" if state is None else state.current_state.label
            if attempt > 1 and state is not None and state.current_state.id in done_states:
                self._logger.info(f"{who}: {label} already done by an earlier request (now {now})")
            else:
                self._logger.error(f"{who} refused to {label} (now {now}); see its log")
            return
        if not context.is_shutdown:
            self._logger.error(f"{who}: no answer to {label} in {GIVE_UP_S} s, {attempt} requests; giving up")


def _lifecycle_handlers(agent: LifecycleNode, agent_id: str) -> list[object]:
    """Configure the agent whenever its process is up, activate it once configured."""
    lifecycle = _LifecycleClient(agent_id)
    starts = 0

    def configure_when_up(event: ProcessIO) -> list[object] | None:
        nonlocal starts
        if AWAITING_CONFIGURE.encode() not in event.text:
            return None
        starts += 1
        configure = lifecycle.request(Transition.TRANSITION_CONFIGURE)
        if starts == 1:
            return [LogInfo(msg=f"agent {agent_id!r} is up; configuring"), configure]
        # A respawn: give discovery a moment to match the new server before the first request (a lost one is repeated).
        return [
            LogInfo(msg=f"agent {agent_id!r} is up again; configuring in {RESPAWN_CONFIGURE_DELAY_S} s"),
            TimerAction(period=RESPAWN_CONFIGURE_DELAY_S, actions=[configure]),
        ]

    return [
        RegisterEventHandler(
            OnProcessIO(target_action=agent, on_stdout=configure_when_up, on_stderr=configure_when_up)
        ),
        RegisterEventHandler(
            OnStateTransition(
                target_lifecycle_node=agent,
                start_state="configuring",
                goal_state="inactive",
                entities=[
                    LogInfo(msg=f"agent {agent_id!r} configured; activating"),
                    lifecycle.request(Transition.TRANSITION_ACTIVATE),
                ],
            )
        ),
    ]


def _team(context: LaunchContext) -> list[object]:
    value = {name: LaunchConfiguration(name).perform(context) for name in ARGUMENTS}
    export_dir = Path(value["export"]).resolve()
    scenario = value["scenario"] or ExportManifest.read(export_dir).scenario
    actions: list[object] = []
    for member in team_members(export_dir, scenario):
        agent = LifecycleNode(
            package="stsr_ros",
            executable="agent",
            namespace=member.agent_id,
            name="agent",
            parameters=[
                {
                    "policy": str(export_dir),
                    "agent_type": member.agent_type,
                    "agent_id": member.agent_id,
                    "autostart": False,
                }
            ],
            respawn=True,
            respawn_delay=1.0,
            output="screen",
        )
        actions += [agent, *_lifecycle_handlers(agent, member.agent_id)]
    if value["with_recorder"]:
        actions.append(Node(package="stsr_ros", executable="recorder", parameters=[{"output": value["with_recorder"]}]))
    if value["with_sim"].lower() == "true":
        sim = Node(
            package="sim_node",
            executable="sim",
            output="screen",
            parameters=[
                {
                    "scenario": scenario,
                    "recorders": 1 if value["with_recorder"] else 0,
                    **{
                        name: type(sim_parameter(name).default)(value[name])
                        for name in LAUNCHER_PASSES
                        if value[name] != ""
                    },
                }
            ],
        )
        actions += [sim, RegisterEventHandler(OnProcessExit(target_action=sim, on_exit=[EmitEvent(event=Shutdown())]))]
    return actions


def generate_launch_description() -> LaunchDescription:
    declared = [
        DeclareLaunchArgument(name, default_value=default, description=text)
        for name, (default, text) in ARGUMENTS.items()
    ]
    return LaunchDescription([*declared, OpaqueFunction(function=_team)])
