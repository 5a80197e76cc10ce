"""Every topic name and message type name of the team, in one place (as ``qos.py`` holds every QoS profile).

Nodes, launchers, the recorder and the bag tools import their names from here; none writes a topic or a type as a
string of its own. Robot topics are relative names (the node runs in the robot's namespace, ``/<robot>``), and
:func:`robot_topic` gives the absolute name a node outside the namespace (the simulator, a recorder) uses.

Two loops share these names:

- **our messages** (``stsr_msgs``): the simulator publishes ``/<robot>/observation``, the agent answers
  ``/<robot>/action``; health goes out on ``/<robot>/diagnostics`` and ``/diagnostics``;
- **standard messages** (``observation_source:=standard``, docs/DEPLOYMENT.md "On your robots"): every unit publishes
  ``/<unit>/odom`` (nav_msgs/Odometry), ``/<unit>/battery`` (sensor_msgs/BatteryState, health) and
  ``/<unit>/joint_states`` (sensor_msgs/JointState, the game's shield and weapon), and each robot's agent commands
  ``/<robot>/cmd_vel`` (geometry_msgs/Twist) and ``/<robot>/target_pose`` (geometry_msgs/PoseStamped).

This module imports nothing (no ROS), so the bag tools can read it on a machine without ROS.
"""

from __future__ import annotations

__all__ = [
    "ACTION",
    "ACTION_TYPE",
    "BATTERY",
    "BATTERY_TYPE",
    "CMD_VEL",
    "CMD_VEL_TYPE",
    "DIAGNOSTICS",
    "DIAGNOSTICS_TYPE",
    "DIAGNOSTIC_ARRAY_TYPE",
    "EPISODE",
    "EPISODE_TYPE",
    "JOINT_STATES",
    "JOINT_STATES_TYPE",
    "MARKERS",
    "MARKERS_TYPE",
    "OBSERVATION",
    "OBSERVATION_TYPE",
    "ODOMETRY",
    "ODOMETRY_TYPE",
    "ROBOT_ROLES",
    "STANDARD_DIAGNOSTICS",
    "STSR_TYPES",
    "TARGET_POSE",
    "TARGET_POSE_TYPE",
    "WORLD_FRAME",
    "robot_of",
    "robot_topic",
]

# --- our loop (stsr_msgs) ---------------------------------------------------------------------------------------
OBSERVATION = "observation"
"""The simulator -> the robot's agent: one observation (and action mask) per step."""
ACTION = "action"
"""The robot's agent -> the simulator: the greedy action of its type policy for that step."""
DIAGNOSTICS = "diagnostics"
"""The agent's own counters (stsr_msgs/AgentDiagnostics); the bags record it."""
EPISODE = "/episode"
"""The simulator's result of each episode (absolute: one per team)."""

OBSERVATION_TYPE = "stsr_msgs/msg/AgentObservation"
ACTION_TYPE = "stsr_msgs/msg/AgentAction"
EPISODE_TYPE = "stsr_msgs/msg/EpisodeStatus"
DIAGNOSTICS_TYPE = "stsr_msgs/msg/AgentDiagnostics"
STSR_TYPES = (OBSERVATION_TYPE, ACTION_TYPE, EPISODE_TYPE, DIAGNOSTICS_TYPE)

ROBOT_ROLES = {OBSERVATION: OBSERVATION_TYPE, ACTION: ACTION_TYPE, DIAGNOSTICS: DIAGNOSTICS_TYPE}
"""The per-robot topics of our loop (the last part of ``/<robot>/<role>``) and the type each carries."""

# --- standard ROS 2 interfaces --------------------------------------------------------------------------------------
STANDARD_DIAGNOSTICS = "/diagnostics"
"""diagnostic_msgs/DiagnosticArray, read by rqt_robot_monitor and diagnostic_aggregator (absolute, shared)."""
DIAGNOSTIC_ARRAY_TYPE = "diagnostic_msgs/msg/DiagnosticArray"

ODOMETRY = "odom"
"""A unit's pose (map frame) and velocity: ``/<unit>/odom``, nav_msgs/Odometry."""
BATTERY = "battery"
"""A unit's health: ``/<unit>/battery``, sensor_msgs/BatteryState (charge = health, capacity = max health)."""
JOINT_STATES = "joint_states"
"""A unit's shield and weapon: ``/<unit>/joint_states``, sensor_msgs/JointState (see stsr_ros.robot_io.world)."""
CMD_VEL = "cmd_vel"
"""A robot's velocity command: ``/<robot>/cmd_vel``, geometry_msgs/Twist."""
TARGET_POSE = "target_pose"
"""A robot's target command: ``/<robot>/target_pose``, geometry_msgs/PoseStamped of the unit to attack or heal."""
MARKERS = "/world/markers"
"""visualization_msgs/MarkerArray of the whole world (units, health, chosen targets), from the simulator."""

ODOMETRY_TYPE = "nav_msgs/msg/Odometry"
BATTERY_TYPE = "sensor_msgs/msg/BatteryState"
JOINT_STATES_TYPE = "sensor_msgs/msg/JointState"
CMD_VEL_TYPE = "geometry_msgs/msg/Twist"
TARGET_POSE_TYPE = "geometry_msgs/msg/PoseStamped"
MARKERS_TYPE = "visualization_msgs/msg/MarkerArray"

WORLD_FRAME = "map"
"""The frame of every pose in the standard loop: x east, y north, in map units (metres on a robot)."""


def robot_topic(robot: str, role: str) -> str:
    """The absolute name of a robot's topic: ``robot_topic("stalker_0", OBSERVATION)`` -> ``/stalker_0/observation``."""
    return f"/{robot}/{role}"


def robot_of(topic: str, role: str) -> str | None:
    """The robot of ``/<robot>/<role>`` (the last namespace part before the role), or None for another topic."""
    parts = [part for part in topic.split("/") if part]
    if len(parts) >= 2 and parts[-1] == role:
        return parts[-2]
    return None
