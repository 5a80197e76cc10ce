"""The QoS profiles of the team's topics, in one place.

Nodes take these profiles; no callback or node builds its own. The simulator steps in lock-step: every step it publishes
one observation per robot and waits (up to a timeout) for one action per robot, so the two topics on that loop must not
lose messages, and must not replay old ones to a robot that (re)joins late.
"""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

__all__ = ["ACTION_QOS", "DIAGNOSTICS_QOS", "EPISODE_QOS", "OBSERVATION_QOS"]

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
