"""``ros2 launch`` face of ``python -m stsr_ros.team``, for a full ROS 2 Jazzy install.

    ros2 launch stsr_ros team.launch.py export:=<export dir> [scenario:=MMM2] [with_sim:=true] \
        [episodes:=10] [seed:=0] [step_timeout_s:=1.0] [step_period_s:=0.0] [with_recorder:=<bag dir>]

The same processes as the launcher: the robots come from ``stsr_ros.team.team_members`` (one ``stsr_ros agent`` per
robot in its namespace, respawned when it exits, like the launcher's supervision), plus the ``sim_node sim``
simulator (its exit shuts the launch down) and the ``stsr_ros recorder`` when asked for (the simulator then waits
for its subscriptions before episode 0).

Each agent is a launch_ros ``LifecycleNode`` with ``autostart:=false``, driven by lifecycle events as ros2/demos'
lifecycle launch does: when its process starts (also after a respawn) a ``ChangeState`` event asks it to
*configure*, and when it reaches *inactive* from *configuring* an ``OnStateTransition`` handler asks it to
*activate*. A hand-made ``ros2 lifecycle set ... deactivate`` is left alone (that reaches inactive from
deactivating).
"""

from __future__ import annotations

from pathlib import Path

from launch import LaunchContext, LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, LogInfo, OpaqueFunction, RegisterEventHandler
from launch.event_handlers import OnProcessExit, OnProcessStart
from launch.events import Shutdown, matches_action
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import LifecycleNode, Node
from launch_ros.event_handlers import OnStateTransition
from launch_ros.events.lifecycle import ChangeState
from lifecycle_msgs.msg import Transition

from stsr_ros.export_manifest import ExportManifest
from stsr_ros.team import team_members

ARGUMENTS = {
    "export": ("", "export directory written by `python -m stsr_train export`"),
    "scenario": ("", "scenario whose robots to start (default: the export's)"),
    "with_sim": ("false", "also run the simulator node"),
    "with_recorder": ("", "also record the team into this bag directory"),
    "episodes": ("1", "simulator episodes"),
    "seed": ("0", "simulator seed of episode 0"),
    "step_timeout_s": ("1.0", "simulator wait for actions per step"),
    "step_period_s": ("0.0", "simulator minimum step period (0.1 = 10 Hz)"),
    "start_timeout_s": ("60.0", "simulator wait for agents at start"),
}


def _lifecycle_handlers(agent: LifecycleNode, agent_id: str) -> list[object]:
    """Configure the agent whenever its process starts, activate it once configured."""
    configure = EmitEvent(
        event=ChangeState(lifecycle_node_matcher=matches_action(agent), transition_id=Transition.TRANSITION_CONFIGURE)
    )
    activate = EmitEvent(
        event=ChangeState(lifecycle_node_matcher=matches_action(agent), transition_id=Transition.TRANSITION_ACTIVATE)
    )
    return [
        RegisterEventHandler(OnProcessStart(target_action=agent, on_start=[configure])),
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
                    "episodes": int(value["episodes"]),
                    "seed": int(value["seed"]),
                    "step_timeout_s": float(value["step_timeout_s"]),
                    "step_period_s": float(value["step_period_s"]),
                    "start_timeout_s": float(value["start_timeout_s"]),
                    "recorders": 1 if value["with_recorder"] else 0,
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
