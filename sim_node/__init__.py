"""STSR skirmish simulator: a batched numpy core, scenarios as data, a PettingZoo face and (in `ros/`) a ROS node."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from sim_node.pettingzoo_env import SkirmishParallelEnv

__all__ = ["parallel_env"]


def parallel_env(**kwargs: Any) -> SkirmishParallelEnv:
    """PettingZoo-style constructor: `sim_node.parallel_env(scenario="MMM2")`."""
    from sim_node.pettingzoo_env import SkirmishParallelEnv  # noqa: PLC0415 - pettingzoo only when the PettingZoo face is used

    return SkirmishParallelEnv(**kwargs)
