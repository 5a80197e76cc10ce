"""The QoS profiles of the team's topics, in one place.

Nodes take these profiles; no callback or node builds its own. The simulator steps in lock-step: every step it publishes
one observation per robot and waits (up to a timeout) for one action per robot, so the two topics on that loop must not
lose messages, and must not replay old ones to a robot that (re)joins late.
"""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

__all__ = [
    "ACTION_QOS",
    "COMMAND_QOS",
    "DIAGNOSTICS_QOS",
    "EPISODE_QOS",
    "MARKERS_QOS",
    "OBSERVATION_QOS",
    "ROBOT_STATE_QOS",
    "STANDARD_DIAGNOSTICS_QOS",
]

# Every observation owes an action, so a dropped one is a missing action: reliable. Volatile, because a restarted
# agent must rejoin at the next observation, not act on a step the simulator has already moved past. A short history
# is enough: the simulator never has more than one step outstanding per robot.
OBSERVATION_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=4,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)

# The answer to an observation; losing it costs the team a stop action in place of the policy's. Reliable, volatile
# (an action for a past step is useless), short history for the same reason as the observation.
ACTION_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=4,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)

# Episode results are few and are the record of a run: reliable, and transient-local with a history of 100 so that a
# monitor or recorder that starts late still receives the latest results. Volatile subscribers still match.
EPISODE_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=100,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)

# Health counters are cumulative and re-sent periodically: only the latest matters and a slow monitor must never hold
# up the robot's control loop, so best effort with a history of one.
DIAGNOSTICS_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.BEST_EFFORT,
    durability=DurabilityPolicy.VOLATILE,
)

# The standard loop (stsr_ros.robot_io, the simulator's robot-world mode): odometry, battery and joint states, and the
# cmd_vel / target_pose commands. ROS 2's default profile (reliable, volatile, depth 10), which robot drivers and base
# controllers publish and subscribe with, so our nodes match them; reliable also because a lock-step world owes one
# command per step. Volatile: a command or a pose of a past step must never reach a robot that (re)joins.
ROBOT_STATE_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
COMMAND_QOS = ROBOT_STATE_QOS

# /diagnostics: diagnostic_aggregator and rqt_robot_monitor subscribe with the default profile; a reliable writer
# matches both reliable and best-effort readers. Depth 10 as diagnostic_updater publishes.
STANDARD_DIAGNOSTICS_QOS = ROBOT_STATE_QOS

# The world's markers: what RViz and Foxglove subscribe with by default (reliable, volatile); a recorder matches it.
MARKERS_QOS = ROBOT_STATE_QOS
