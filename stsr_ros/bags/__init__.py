"""Team bags without ROS: streaming reads, transition rebuilding, repair and crash-tolerant writing (rosbags + numpy).

Nothing here imports rclpy or torch, so the trainer and offline tools use it on machines without ROS.
"""

from stsr_ros.bags.errors import BagContentError, BagError, BagFormatError, BagSchemaError
from stsr_ros.bags.reader import TeamBag, TeamTopics, Window, classify_topics
from stsr_ros.bags.repair import RepairReport, repair_bag
from stsr_ros.bags.transitions import (
    TeamSteps,
    TransitionBatch,
    TransitionBuilder,
    TransitionStats,
    iter_team_steps,
    iter_transitions,
)
from stsr_ros.bags.writer import FlushingWriter, TeamBagWriter

__all__ = [
    "BagContentError",
    "BagError",
    "BagFormatError",
    "BagSchemaError",
    "FlushingWriter",
    "RepairReport",
    "TeamBag",
    "TeamBagWriter",
    "TeamSteps",
    "TeamTopics",
    "TransitionBatch",
    "TransitionBuilder",
    "TransitionStats",
    "Window",
    "classify_topics",
    "iter_team_steps",
    "iter_transitions",
    "repair_bag",
]
