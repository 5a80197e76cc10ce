"""The contract every package shares: the team of heterogeneous agents and the batched team-environment protocol.

The lowest layer of the tree (numpy only): the simulator implements `TeamEnv`, the trainer consumes it, the robots
and the bag tools read `TeamSpec`.

Heterogeneity is data: a team is a tuple of agent types, each with its own observation and action sizes.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

__all__ = ["AgentTypeSpec", "StepOutput", "TeamEnv", "TeamSpec", "safe_action_index"]


def safe_action_index(action_names: tuple[str, ...]) -> int:
    """The action a robot falls back to: ``stop`` where the type has one (the skirmish layout), else action 0."""
    return action_names.index("stop") if "stop" in action_names else 0


@dataclass(frozen=True)
class AgentTypeSpec:
    """One agent type: every agent of a type shares observation size, action set and (in STSR) one policy."""

    name: str
    agent_names: tuple[str, ...]
    obs_size: int
    n_actions: int
    action_names: tuple[str, ...]

    def __post_init__(self) -> None:
        if len(self.action_names) != self.n_actions:
            raise ValueError(
                f"type {self.name!r}: {len(self.action_names)} action names for n_actions={self.n_actions}; "
                "give one name per action"
            )
        if self.obs_size <= 0 or self.n_actions <= 0 or not self.agent_names:
            raise ValueError(
                f"type {self.name!r}: obs_size={self.obs_size}, n_actions={self.n_actions}, "
                f"agents={self.agent_names!r}; all must be positive / non-empty"
            )

    @property
    def n_agents(self) -> int:
        return len(self.agent_names)

    @property
    def safe_action(self) -> int:
        """The action a robot falls back to: ``stop`` where the type has one (the skirmish layout), else action 0."""
        return safe_action_index(self.action_names)


@dataclass(frozen=True)
class TeamSpec:
    """A team: its agent types in a stable order, the global state size and the episode limit."""

    types: tuple[AgentTypeSpec, ...]
    state_size: int
    episode_limit: int

    @property
    def type_names(self) -> tuple[str, ...]:
        return tuple(t.name for t in self.types)

    @property
    def agent_names(self) -> tuple[str, ...]:
        """All agents, types in order, agents of a type in order."""
        return tuple(a for t in self.types for a in t.agent_names)

    @property
    def n_agents(self) -> int:
        return sum(t.n_agents for t in self.types)

    def type_of(self, agent_name: str) -> AgentTypeSpec:
        for t in self.types:
            if agent_name in t.agent_names:
                return t
        raise KeyError(f"agent {agent_name!r} is not in this team; agents are {self.agent_names!r}")

    def agent_types(self) -> dict[str, list[str]]:
        """The mapping type name -> agent names, as the trainer takes it."""
        return {t.name: list(t.agent_names) for t in self.types}

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON data (spec.json of a run, `python -m sim_node spec`)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TeamSpec:
        types = tuple(
            AgentTypeSpec(
                t["name"], tuple(t["agent_names"]), int(t["obs_size"]), int(t["n_actions"]), tuple(t["action_names"])
            )
            for t in data["types"]
        )
        return cls(types, int(data["state_size"]), int(data["episode_limit"]))

    def __getitem__(self, type_name: str) -> AgentTypeSpec:
        for t in self.types:
            if t.name == type_name:
                return t
        raise KeyError(f"type {type_name!r} is not in this team; types are {self.type_names!r}")


@dataclass
class StepOutput:
    """What one step of B worlds returns. Arrays have a leading world axis of size B."""

    reward: npt.NDArray[np.float32]
    terminated: npt.NDArray[np.bool_]
    truncated: npt.NDArray[np.bool_]
    won: npt.NDArray[np.bool_]
    invalid_actions: npt.NDArray[np.int64]
    extras: dict[str, npt.NDArray[np.generic]] = field(default_factory=dict)


class TeamEnv(Protocol):
    """The team-environment contract of docs/ARCHITECTURE.md."""

    spec: TeamSpec
    num_worlds: int

    def reset(self, seeds: list[int]) -> None: ...
    def observations(self) -> dict[str, npt.NDArray[np.float32]]: ...
    def action_masks(self) -> dict[str, npt.NDArray[np.bool_]]: ...
    def state(self) -> npt.NDArray[np.float32]: ...
    def step(self, actions: dict[str, npt.NDArray[np.int64]]) -> StepOutput: ...
