"""The batched numpy skirmish core (no ROS, no torch)."""

from sim_node.core._tables import MOVE_NAMES, N_BASE_ACTIONS, TypeLayout, UnitTable, compile_scenario, describe_world
from sim_node.core.skirmish import SkirmishCore

__all__ = [
    "MOVE_NAMES",
    "N_BASE_ACTIONS",
    "SkirmishCore",
    "TypeLayout",
    "UnitTable",
    "compile_scenario",
    "describe_world",
]
