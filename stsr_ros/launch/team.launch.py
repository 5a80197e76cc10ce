"""``ros2 launch`` face of ``python -m stsr_ros.team``, for a full ROS 2 Jazzy install.

    ros2 launch stsr_ros team.launch.py export:=<export dir> [scenario:=MMM2] [with_sim:=true] \
        [episodes:=10] [seed:=0] [step_timeout_s:=1.0] [step_period_s:=0.0] [with_recorder:=<bag dir>]

The same processes as the launcher: the robots come from ``stsr_ros.team.team_members`` (one ``stsr_ros agent`` per
robot in its namespace, respawned when it exits, like the launcher's supervision), plus the ``sim_node sim``
simulator (its exit shuts the launch down) and the ``stsr_ros recorder`` when asked for (the simulator then waits
for its subscriptions before episode 0).

Each agent is a launch_ros ``LifecycleNode`` with ``autostart:=false``, driven by lifecycle events as ros2/demos'
lifecycle launch does: once its process is up (it logs ``AWAITING_CONFIGURE`` when its lifecycle services exist; also
after a respawn) a ``ChangeState`` event asks it to *configure*, and when it reaches *inactive* from *configuring* an
``OnStateTransition`` handler asks it to *activate*. A hand-made ``ros2 lifecycle set ... deactivate`` is left alone
(that reaches inactive from deactivating). Why not at process start: after a respawn the killed process's
``change_state`` service stays in the graph until its DDS lease ends, so launch_ros sends the request at once and it
reaches only the dead server (seen in a test: the respawned agent was never configured). The new process's line
comes once its own server exists, and a respawn is configured ``RESPAWN_CONFIGURE_DELAY_S`` after it, once
discovery has matched the new server.
"""

from __future__ import annotations

from pathlib import Path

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
from launch.events import Shutdown, matches_action
from launch.events.process import ProcessIO
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import LifecycleNode, Node
from launch_ros.event_handlers import OnStateTransition
from launch_ros.events.lifecycle import ChangeState
from lifecycle_msgs.msg import Transition

from stsr_ros._params import AWAITING_CONFIGURE
from stsr_ros.export_manifest import ExportManifest
from stsr_ros.sim_parameters import LAUNCHER_PASSES, sim_parameter
from stsr_ros.team import team_members

RESPAWN_CONFIGURE_DELAY_S = 2.0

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


def _lifecycle_handlers(agent: LifecycleNode, agent_id: str) -> list[object]:
    """Configure the agent whenever its process is up, activate it once configured."""
    configure = EmitEvent(
        event=ChangeState(lifecycle_node_matcher=matches_action(agent), transition_id=Transition.TRANSITION_CONFIGURE)
    )
    activate = EmitEvent(
        event=ChangeState(lifecycle_node_matcher=matches_action(agent), transition_id=Transition.TRANSITION_ACTIVATE)
    )
    starts = 0

    def configure_when_up(event: ProcessIO) -> list[object] | None:
        nonlocal starts
        if AWAITING_CONFIGURE.encode() not in event.text:
            return None
        starts += 1
        if starts == 1:
            return [LogInfo(msg=f"agent {agent_id!r} is up; configuring"), configure]
        # A respawn: the killed process's change_state server stays in the graph until its DDS lease ends, so the
        # request is sent at once, and it reaches only the servers matched by then. Give the new one time to match.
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
                entities=[LogInfo(msg=f"agent {agent_id!r} configured; activating"), activate],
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
