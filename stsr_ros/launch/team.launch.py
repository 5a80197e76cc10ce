"""``ros2 launch`` face of ``python -m stsr_ros.team``, for a full ROS 2 Jazzy install.

    ros2 launch stsr_ros team.launch.py export:=<export dir> [scenario:=MMM2] [with_sim:=true] \
        [episodes:=10] [seed:=0] [step_timeout_s:=1.0] [step_period_s:=0.0] [with_recorder:=<bag dir>] \
        [trusted_key:=<KEY.pub>] [backend:=native] [...every other agent parameter]

The same processes as the launcher: the robots come from ``stsr_ros.team.team_members`` (one ``stsr_ros agent`` per
robot in its namespace, respawned when it exits, like the launcher's supervision), plus the ``sim_node sim``
simulator (its exit shuts the launch down) and the ``stsr_ros recorder`` when asked for (the simulator then waits
for its subscriptions before episode 0). Every agent parameter other than the four this file sets per robot
(``AGENT_PARAMETERS_SET_HERE``) is a launch argument with the agent's own default and description, read from the
agent's parameter table (``stsr_ros.agent_node.PARAMETERS``, the one ``--help`` prints), so ``--show-args`` lists
``trusted_key``; with a trusted key, an export without a valid signature by it is refused before any process starts.

Each agent is a launch_ros ``LifecycleNode`` with ``autostart:=false``, brought up by this file whenever its process
starts (``OnProcessStart``, a process event: also after a respawn; never from its log, which carries text others
can choose): it asks the node's ``get_state`` and acts on the answer only: *unconfigured* -> ``configure``,
*inactive* -> ``activate``, *active* -> done. No answer (the respawned process's services are not up yet, or the
request reached the killed process's server, which stays in the graph until its DDS lease ends) is asked again after
a delay that doubles up to ``MAX_BACKOFF_S``, until ``GIVE_UP_S``. A request is never sent to a node in another state,
so a retry cannot meet an active node (which the rclpy wheel answered with an exit before ``_lifecycle_guard``). A
process that restarts again and again is brought up after a delay that doubles with each start within
``CRASH_WINDOW_S``. A hand-made ``ros2 lifecycle set ... deactivate`` after that is left alone.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import launch.logging
from launch import LaunchContext, LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction, RegisterEventHandler
from launch.event_handlers import OnProcessExit, OnProcessStart
from launch.events import Shutdown
from launch.events.process import ProcessStarted
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import LifecycleNode, Node
from launch_ros.ros_adapters import get_ros_node
from lifecycle_msgs.msg import State, Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.client import Client

from stsr_ros._params import ParameterSpec, parse_value, shown_value
from stsr_ros.agent_node import PARAMETERS as AGENT_PARAMETERS
from stsr_ros.domain_lock import DomainLock, hold_domain_lock
from stsr_ros.export_manifest import ExportManifest
from stsr_ros.sim_parameters import LAUNCHER_PASSES, sim_parameter
from stsr_ros.team import team_members

RESPAWN_CONFIGURE_DELAY_S = 2.0
ATTEMPT_S = 5.0
MAX_BACKOFF_S = 8.0
GIVE_UP_S = 120.0
CRASH_WINDOW_S = 60.0

_HELD_LOCKS: list[DomainLock] = []
"""The team lock of this launch, held for the life of the launch process."""

AGENT_PARAMETERS_SET_HERE = ("policy", "agent_id", "agent_type", "autostart")
"""Set by this file per robot; every other agent parameter is a launch argument."""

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
AGENT_ARGUMENTS = {
    # An agent parameter whose name a launch or simulator argument has already is offered as agent_<name>.
    (spec.name if spec.name not in ARGUMENTS else f"agent_{spec.name}"): spec
    for spec in AGENT_PARAMETERS
    if spec.name not in AGENT_PARAMETERS_SET_HERE
}


def _answer(client: Client, request: Any, timeout_s: float, context: LaunchContext) -> Any | None:
    """The service's answer to one request, or None when none came in ``timeout_s`` (or the launch shuts down)."""
    if not client.wait_for_service(timeout_sec=min(timeout_s, 1.0)):
        return None
    answered = threading.Event()
    future = client.call_async(request)
    future.add_done_callback(lambda _: answered.set())
    deadline = time.monotonic() + timeout_s
    while not answered.wait(min(1.0, max(deadline - time.monotonic(), 0.0))):
        if context.is_shutdown or time.monotonic() >= deadline:
            client.remove_pending_request(future)
            return None
    return future.result()


def _pause(seconds: float, context: LaunchContext) -> None:
    deadline = time.monotonic() + seconds
    while not context.is_shutdown and time.monotonic() < deadline:
        time.sleep(min(0.2, max(deadline - time.monotonic(), 0.0)))


class _BringUp:
    """Brings one agent from *unconfigured* to *active* after each start of its process, driven by its state."""

    def __init__(self, agent_id: str) -> None:
        self.agent_id = agent_id
        self._clients: tuple[Client, Client] | None = None
        self._generation = 0
        self._starts: list[float] = []
        self._logger = launch.logging.get_logger("launch.user")

    def on_start(self, event: ProcessStarted, context: LaunchContext) -> None:
        """``OnProcessStart``: bring the new process up in the background (one bring-up per start)."""
        if self._clients is None:  # made on the launch loop's thread, as launch_ros makes its own
            node = get_ros_node(context)
            self._clients = (
                node.create_client(ChangeState, f"/{self.agent_id}/agent/change_state"),
                node.create_client(GetState, f"/{self.agent_id}/agent/get_state"),
            )
        now = time.monotonic()
        self._starts = [t for t in self._starts if now - t < CRASH_WINDOW_S] + [now]
        self._generation += 1
        delay = 0.0
        if len(self._starts) > 1 or self._generation > 1:
            # A respawn: give discovery a moment to match the new server; more after each quick restart.
            delay = min(RESPAWN_CONFIGURE_DELAY_S * 2 ** (len(self._starts) - 1), GIVE_UP_S / 4)
            self._logger.info(f"agent {self.agent_id!r} started again (pid {event.pid}); bringing it up in {delay} s")
        else:
            self._logger.info(f"agent {self.agent_id!r} is up; configuring")
        future = context.asyncio_loop.run_in_executor(None, self._bring_up, self._generation, delay, context)
        context.add_completion_future(future)

    def _bring_up(self, generation: int, delay: float, context: LaunchContext) -> None:
        assert self._clients is not None
        change, get_state = self._clients
        who = f"agent {self.agent_id!r}"
        _pause(delay, context)
        give_up = time.monotonic() + GIVE_UP_S
        backoff = 0.5
        while not context.is_shutdown and generation == self._generation and time.monotonic() < give_up:
            state = _answer(get_state, GetState.Request(), ATTEMPT_S, context)
            if generation != self._generation:
                return  # the process started again: that start's bring-up takes over
            current = None if state is None else state.current_state.id
            if current == State.PRIMARY_STATE_ACTIVE:
                return
            if current in (State.PRIMARY_STATE_UNCONFIGURED, State.PRIMARY_STATE_INACTIVE):
                configure = current == State.PRIMARY_STATE_UNCONFIGURED
                request = ChangeState.Request()
                request.transition.id = Transition.TRANSITION_CONFIGURE if configure else Transition.TRANSITION_ACTIVATE
                response = _answer(change, request, ATTEMPT_S, context)
                if response is not None and response.success:
                    if configure:
                        self._logger.info(f"{who} configured; activating")
                    else:
                        self._logger.info(f"{who} activated")
                    backoff = 0.5
                    continue  # ask the state again: the next step follows from it
                if response is not None:  # refused: get_state tells a failed transition from a concurrent one
                    after = _answer(get_state, GetState.Request(), ATTEMPT_S, context)
                    if after is not None and after.current_state.id == current:
                        label = "configure" if configure else "activate"
                        self._logger.error(f"{who} refused to {label} (now {after.current_state.label}); see its log")
                        return
                    continue
            elif current == State.PRIMARY_STATE_FINALIZED:
                self._logger.error(f"{who} is finalized (shut down by a lifecycle request); not bringing it up")
                return
            # No answer yet, or a transition in progress: ask again later, less often each time.
            _pause(backoff, context)
            backoff = min(backoff * 2, MAX_BACKOFF_S)
        if not context.is_shutdown and generation == self._generation:
            self._logger.error(f"{who}: not active after {GIVE_UP_S} s of asking its state; giving up")


def _lifecycle_handlers(agent: LifecycleNode, agent_id: str) -> list[object]:
    """Bring the agent up whenever its process starts (the first time and after every respawn)."""
    bring_up = _BringUp(agent_id)
    return [RegisterEventHandler(OnProcessStart(target_action=agent, on_start=bring_up.on_start))]


def _launch_default(spec: ParameterSpec) -> str:
    """The agent's default as a launch argument's text (a string as it is: launch shows it quoted)."""
    return spec.default if isinstance(spec.default, str) else shown_value(spec.default)


def _agent_parameters(value: dict[str, str]) -> dict[str, object]:
    """The agent parameters given as launch arguments, as values of their types (ValueError names a bad one)."""
    return {spec.name: parse_value(spec, value[argument]) for argument, spec in AGENT_ARGUMENTS.items()}


def _refuse_unsigned(export_dir: Path, trusted_key: str) -> None:
    """With a trusted key, stop the launch before any process starts when the export is not signed by it."""
    from stsr_ros.signing import verify_export  # noqa: PLC0415 - cryptography, only with a key

    verify_export(export_dir, trusted_key=trusted_key)


def _team(context: LaunchContext) -> list[object]:
    value = {name: LaunchConfiguration(name).perform(context) for name in (*ARGUMENTS, *AGENT_ARGUMENTS)}
    export_dir = Path(value["export"]).resolve()
    agent_parameters = _agent_parameters(value)
    if agent_parameters.get("trusted_key"):
        _refuse_unsigned(export_dir, str(agent_parameters["trusted_key"]))
    scenario = value["scenario"] or ExportManifest.read(export_dir).scenario
    # One team per domain on this host (stsr_ros.domain_lock), held by the launch process until it exits.
    _HELD_LOCKS.append(hold_domain_lock("team"))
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
                    **agent_parameters,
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
    ] + [
        DeclareLaunchArgument(name, default_value=_launch_default(spec), description=f"agent: {spec.description}")
        for name, spec in AGENT_ARGUMENTS.items()
    ]
    return LaunchDescription([*declared, OpaqueFunction(function=_team)])
