"""PettingZoo `ParallelEnv` face over one world of the skirmish core (no game rule lives here).

SMAC conventions: every agent gets the shaped team reward; dead agents stay in `agents` and may only no-op;
all agents terminate or truncate together when the episode ends. `infos[agent]` holds `action_mask` (int8),
`agent_type`, `won` (the sparse win flag) and `invalid_actions` (this step, the whole team).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import numpy.typing as npt
from gymnasium import spaces
from pettingzoo import ParallelEnv

from sim_node.core import SkirmishCore
from sim_node.errors import SimError
from sim_node.scenarios import Scenario

__all__ = ["SkirmishParallelEnv"]

F32 = npt.NDArray[np.float32]


class SkirmishParallelEnv(ParallelEnv[str, F32, int]):  # type: ignore[misc]
    metadata: ClassVar[dict[str, Any]] = {
        "name": "stsr_skirmish_v0",
        "render_modes": ["rgb_array"],
        "is_parallelizable": True,
    }

    def __init__(self, scenario: Scenario | str | Path = "3s5z", strict: bool = False, render_mode: str | None = None):
        if render_mode not in (None, "rgb_array"):
            raise SimError(f"render_mode={render_mode!r} is not supported; use None or 'rgb_array'")
        self.core = SkirmishCore(scenario, 1, strict=strict)
        self.spec = self.core.spec
        self.render_mode = render_mode
        self.possible_agents = list(self.spec.agent_names)
        self.agents: list[str] = []
        self._type_of = {a: t.name for t in self.spec.types for a in t.agent_names}
        self._index_in_type = {a: i for t in self.spec.types for i, a in enumerate(t.agent_names)}
        self._observation_spaces = {
            a: spaces.Box(-np.inf, np.inf, (self.spec[self._type_of[a]].obs_size,), np.float32)
            for a in self.possible_agents
        }
        self._action_spaces = {a: spaces.Discrete(self.spec[self._type_of[a]].n_actions) for a in self.possible_agents}
        self.state_space = spaces.Box(-np.inf, np.inf, (self.spec.state_size,), np.float32)
        self._seeds = np.random.SeedSequence()

    def observation_space(self, agent: str) -> spaces.Box:
        return self._observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Discrete:
        return self._action_spaces[agent]

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, F32], dict[str, dict[str, Any]]]:
        if seed is None:
            seed = int(self._seeds.spawn(1)[0].generate_state(1)[0])
        else:
            self._seeds = np.random.SeedSequence(seed)
        self.core.reset([seed])
        self.agents = list(self.possible_agents)
        return self._observations(), self._infos(0)

    def step(
        self, actions: dict[str, int]
    ) -> tuple[dict[str, F32], dict[str, float], dict[str, bool], dict[str, bool], dict[str, dict[str, Any]]]:
        if not self.agents:
            raise SimError("step() after the episode ended; call reset() first")
        batched = {t.name: np.ones((1, t.n_agents), dtype=np.int64) for t in self.spec.types}
        masks = self.core.action_masks()
        for t in self.spec.types:  # default for agents the caller left out: stop if alive, no-op if dead
            batched[t.name][0] = np.where(masks[t.name][0, :, 0], 0, 1)
        for agent, action in actions.items():
            if agent not in self._type_of:
                raise SimError(f"action for unknown agent {agent!r}; agents are {self.possible_agents!r}")
            batched[self._type_of[agent]][0, self._index_in_type[agent]] = int(action)
        out = self.core.step(batched)
        reward = float(out.reward[0])
        terminated, truncated = bool(out.terminated[0]), bool(out.truncated[0])
        observations = self._observations()
        infos = self._infos(int(out.invalid_actions[0]))
        agents = self.agents
        if terminated or truncated:
            self.agents = []
        return (
            observations,
            dict.fromkeys(agents, reward),
            dict.fromkeys(agents, terminated),
            dict.fromkeys(agents, truncated),
            {a: infos[a] for a in agents},
        )

    def state(self) -> F32:
        state: F32 = self.core.state()[0]
        return state

    def render(self) -> npt.NDArray[np.uint8] | None:
        if self.render_mode is None:
            return None
        from sim_node.render import draw_frame  # noqa: PLC0415 - pillow only when rendering

        return draw_frame(self.core, 0)

    def close(self) -> None:
        return None

    def _observations(self) -> dict[str, F32]:
        obs = self.core.observations()
        return {a: obs[self._type_of[a]][0, self._index_in_type[a]] for a in self.possible_agents}

    def _infos(self, invalid: int) -> dict[str, dict[str, Any]]:
        masks = self.core.action_masks()
        won = bool(self.core.won[0])
        return {
            a: {
                "action_mask": masks[self._type_of[a]][0, self._index_in_type[a]].astype(np.int8),
                "agent_type": self._type_of[a],
                "won": won,
                "invalid_actions": invalid,
            }
            for a in self.possible_agents
        }
