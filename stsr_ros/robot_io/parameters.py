"""The agent node's parameters for the standard-message loop, and the one flag that names a provider by import path.

Part of the agent node's parameter table (``stsr_ros.agent_node.PARAMETERS``): declared from here and printed by its
``--help``. Imports nothing of ROS.
"""

from __future__ import annotations

from collections.abc import Sequence

from stsr_ros._params import ParameterSpec

__all__ = ["PROVIDER_IMPORT_FLAG", "STANDARD_IO_PARAMETERS", "take_provider_import"]

PROVIDER_IMPORT_FLAG = "--observation-provider-import"

STANDARD_IO_PARAMETERS = (
    ParameterSpec(
        "observation_provider",
        "",
        "Where observations come from. Empty: the simulator's `observation` topic (stsr_msgs). `skirmish`: the "
        "reference provider, from every unit's /<unit>/odom, /<unit>/battery and /<unit>/joint_states (docs/"
        "DEPLOYMENT.md 'On your robots'); or the name of an installed entry point of group "
        f"stsr_ros.observation_providers. An import path is taken only from {PROVIDER_IMPORT_FLAG} on the command "
        "line, never from a parameter.",
    ),
    ParameterSpec(
        "world_file",
        "",
        "Provider `skirmish`: the scenario's world description (JSON data), from `python -m sim_node world SCENARIO "
        "--out FILE`.",
    ),
    ParameterSpec(
        "provider_mode",
        "world",
        "Provider `skirmish`: `world` builds a step's observation once every unit's messages stamped (sec=episode, "
        "nanosec=step) are in (the simulator's robot-world mode); `robot` builds one at each odometry message of the "
        "robot itself from the latest of every unit (one episode per activation).",
    ),
    ParameterSpec(
        "max_linear_speed",
        0.0,
        "Cap of the cmd_vel speed in map units (m) per second; 0: the type's own speed (move distance per step / "
        "step seconds of the world file).",
    ),
    ParameterSpec(
        "observation_timeout_s",
        1.0,
        "With a provider: when no observation was answered for this many seconds, publish a zero twist on cmd_vel "
        "(once) and count observation_timeouts.",
    ),
    ParameterSpec(
        "publish_provided_observation",
        False,
        "With a provider: also publish each observation it built on `observation` (stsr_msgs), for recorders.",
    ),
    ParameterSpec(
        "standard_diagnostics",
        True,
        "Publish the node's health on /diagnostics (diagnostic_msgs/DiagnosticArray) at diagnostics_period_s.",
    ),
)


def take_provider_import(argv: Sequence[str]) -> tuple[list[str], str]:
    """``argv`` without ``--observation-provider-import VALUE`` (outside ``--ros-args``), and VALUE ("" if absent)."""
    kept: list[str] = []
    value = ""
    arguments = list(argv)
    index = 0
    in_ros_args = False
    while index < len(arguments):
        argument = arguments[index]
        if argument == "--ros-args":
            in_ros_args = True
        elif argument == "--" and in_ros_args:
            in_ros_args = False
        elif not in_ros_args and argument == PROVIDER_IMPORT_FLAG and index + 1 < len(arguments):
            value = arguments[index + 1]
            index += 2
            continue
        elif not in_ros_args and argument.startswith(PROVIDER_IMPORT_FLAG + "="):
            value = argument.split("=", 1)[1]
            index += 1
            continue
        kept.append(argument)
        index += 1
    return kept, value
