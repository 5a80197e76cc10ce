"""Any PettingZoo `ParallelEnv` as a batched TeamEnv: B instances stepped one after another (numpy only).

- Types: the explicit `agent_types` mapping, else what the env says in its reset infos (`infos[agent]["agent_type"]`
  or `["unit_type"]`), else the agent-name prefix (`adversary_0` -> `adversary`). Agents of one type must share
  observation and action sizes. A team that lands in one type is trained as homogeneous: a warning says so.
- Masks: `infos[agent]["action_mask"]`, else an observation dict's "action_mask", else all actions valid.
- Global state (`state`): "auto" (default) uses `env.state()` where it is implemented and differs from the agents'
  observations concatenated, and that concatenation (which costs nothing more) where it is the same at reset, as in
  MPE; "env" and "observations" force one.
- Construction (`builds`): "env" (default) calls the factory once per world; "worlds" calls it once as
  `factory(num_worlds=B, **kwargs)` and takes the B ParallelEnvs it returns, so that instances can share what is
  expensive to build (a compiled kernel, loaded assets). A natively batched env that steps all worlds in one call
  implements the TeamEnv contract itself: `stsr_train.envs.make_env` takes it with `builds="team_env"`.
- Agents that leave `env.agents` mid-episode: zero observation, only action 0 valid, their action is ignored.
- Team reward (`reward`): "auto" (default) looks at the first step with two live agents: equal rewards are a team
  reward the env hands to each agent and count once ("shared", their mean) from then on; differing ones are individual
  rewards and are summed ("sum"); a warning says which. "sum", "mean" and "shared" force one rule.
- `won` is True only where an agent's info says `won` (PettingZoo has no win notion).
- A world is done when every agent has terminated or truncated, or `env.agents` is empty; it is truncated if no
  agent terminated. Done worlds stay frozen until reset.
- A masked or out-of-range action: in strict mode an error; otherwise the first valid action, counted.
"""

from __future__ import annotations

import importlib
import inspect
import logging
import re
import warnings
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from stsr_ros.contract import AgentTypeSpec, StepOutput, TeamSpec
from stsr_train.envs.errors import EnvAdapterError

__all__ = ["ADAPTER_KEYS", "PettingZooBatch", "call_factory", "import_factory", "type_from_prefix"]

F32 = npt.NDArray[np.float32]
B8 = npt.NDArray[np.bool_]
_NUMBERED = re.compile(r"^(?P<type>.+?)_\d+$")
_TYPE_INFO_KEYS = ("agent_type", "unit_type")
_UNEXPECTED_KEYWORD = re.compile(r"unexpected keyword argument '(?P<key>[^']+)'")
REWARD_MODES = ("auto", "sum", "mean", "shared")
STATE_MODES = ("auto", "env", "observations")
BUILD_MODES = ("env", "worlds", "team_env")
# the --env-kwargs keys PettingZooBatch takes itself (its keyword arguments); make_env passes every other to the factory
ADAPTER_KEYS = ("agent_types", "episode_limit", "reward", "strict", "state", "builds")
log = logging.getLogger(__name__)


def import_factory(factory_path: str) -> Callable[..., Any]:
    """`package.module:factory` -> the callable."""
    module_name, sep, attribute = factory_path.partition(":")
    if not sep or not module_name or not attribute:
        raise EnvAdapterError(f"factory_path={factory_path!r} must look like 'package.module:factory'")
    try:
        factory = getattr(importlib.import_module(module_name), attribute)
    except (ImportError, AttributeError) as error:
        raise EnvAdapterError(
            f"factory_path={factory_path!r}: cannot import {attribute!r} from {module_name!r} "
            f"({error}); check the module and the name"
        ) from error
    if not callable(factory):
        raise EnvAdapterError(f"factory_path={factory_path!r} names {type(factory).__name__}, not a callable")
    return factory  # type: ignore[no-any-return]


def call_factory(factory: Callable[..., Any], source: str, kwargs: Mapping[str, Any], **ours: Any) -> Any:
    """``factory(**ours, **kwargs)``; a key of ``kwargs`` (--env-kwargs) the factory does not take is named.

    Only a TypeError that names one of the user's keys as unexpected is translated; any other TypeError (one of ours,
    such as ``num_worlds``, or a bug inside the factory) propagates as it is.
    """
    try:
        return factory(**ours, **kwargs)
    except TypeError as error:
        unexpected = _UNEXPECTED_KEYWORD.search(str(error))
        if unexpected is None or unexpected["key"] not in kwargs:
            raise
        key = unexpected["key"]
        raise EnvAdapterError(
            f"--env-kwargs key {key!r} goes to the factory {source!r} as {key}=..., and the factory does not take it "
            f"({error}); remove it or spell it as one of the factory's keyword arguments{_keywords_of(factory)} "
            f"(the adapter itself takes {', '.join(ADAPTER_KEYS)}, and make_env workers)"
        ) from error


def _keywords_of(factory: Callable[..., Any]) -> str:
    """' (a, b, c)': the factory's named parameters where its signature can be read, else ''."""
    try:
        parameters = inspect.signature(factory).parameters.values()
    except (TypeError, ValueError):  # builtins and some C extensions have no signature
        return ""
    named = [p.name for p in parameters if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]
    return f" ({', '.join(named)})" if named else ""


def type_from_prefix(agent: str) -> str | None:
    """The type of a numbered agent name (`adversary_0` -> `adversary`), or None if the name has no number."""
    match = _NUMBERED.match(agent)
    return match.group("type") if match else None


def _space_sizes(env: Any, agent: str) -> tuple[int, int, bool]:
    """(observation size, number of actions, observation is a dict with 'observation'/'action_mask')."""
    obs_space, act_space = env.observation_space(agent), env.action_space(agent)
    is_dict = hasattr(obs_space, "spaces") and "observation" in getattr(obs_space, "spaces", {})
    inner = obs_space["observation"] if is_dict else obs_space
    shape = getattr(inner, "shape", None)
    if shape is None or len(shape) != 1:
        raise EnvAdapterError(
            f"agent {agent!r}: observation space {inner!r} is not a flat Box; give a flat vector "
            "observation (wrap the env with a flattening wrapper)"
        )
    n = getattr(act_space, "n", None)
    if n is None:
        raise EnvAdapterError(
            f"agent {agent!r}: action space {act_space!r} is not Discrete; the trainer needs discrete actions"
        )
    return int(shape[0]), int(n), bool(is_dict)


class PettingZooBatch:
    """B instances of a PettingZoo ParallelEnv behind the TeamEnv contract of docs/ARCHITECTURE.md."""

    def __init__(
        self,
        factory_path: str,
        *,
        kwargs: Mapping[str, Any] | None = None,
        num_worlds: int = 1,
        agent_types: Mapping[str, Sequence[str]] | None = None,
        episode_limit: int | None = None,
        reward: str = "auto",
        strict: bool = False,
        state: str = "auto",
        builds: str = "env",
    ) -> None:
        if reward not in REWARD_MODES:
            raise EnvAdapterError(
                f"reward={reward!r} must be one of {REWARD_MODES!r} (how agents' rewards form the team's); give it "
                'with --env-kwargs \'{"reward": "shared"}\''
            )
        if num_worlds < 1:
            raise EnvAdapterError(f"num_worlds={num_worlds!r} must be a positive integer")
        if state not in STATE_MODES:
            raise EnvAdapterError(f"state={state!r} must be one of {STATE_MODES!r} (where the mixer's state is from)")
        factory = import_factory(factory_path)
        self.num_worlds = int(num_worlds)
        self.strict = strict
        self._reward_mode = reward
        self._reward_seen: set[str] = set()
        self.envs = self._build(factory, dict(kwargs or {}), builds, factory_path)
        first = self.envs[0]
        agents = list(first.possible_agents)
        types = self._types(agents, agent_types, factory_path, self._declared_types(first, agents))
        self._sizes: dict[str, tuple[int, int, bool]] = {}
        type_specs = []
        for name, members in types.items():
            sizes = {a: _space_sizes(first, a) for a in members}
            distinct = {s[:2] for s in sizes.values()}
            if len(distinct) > 1:
                raise EnvAdapterError(
                    f"agents of type {name!r} differ in (observation size, actions): {sizes!r}; "
                    "put agents with different sizes in different types"
                )
            self._sizes[name] = sizes[members[0]]
            obs_size, n_actions, _ = self._sizes[name]
            type_specs.append(
                AgentTypeSpec(name, tuple(members), obs_size, n_actions, tuple(f"action_{i}" for i in range(n_actions)))
            )
        self._state_from_env = self._state_source(first, state) == "env"
        state_size = (
            int(np.asarray(first.state()).size)
            if self._state_from_env
            else sum(t.obs_size * t.n_agents for t in type_specs)
        )
        where = {a: (t.name, i) for t in type_specs for i, a in enumerate(t.agent_names)}
        self._state_slots = [where[a] for a in self._state_order]
        limit = episode_limit if episode_limit is not None else self._episode_limit(first, kwargs or {})
        self.spec = TeamSpec(types=tuple(type_specs), state_size=state_size, episode_limit=limit)
        B = self.num_worlds
        self._obs = {t.name: np.zeros((B, t.n_agents, t.obs_size), dtype=np.float32) for t in type_specs}
        self._masks = {t.name: np.zeros((B, t.n_agents, t.n_actions), dtype=np.bool_) for t in type_specs}
        self._done = np.zeros(B, dtype=np.bool_)
        self._terminated = np.zeros(B, dtype=np.bool_)
        self._truncated = np.zeros(B, dtype=np.bool_)
        self._won = np.zeros(B, dtype=np.bool_)
        self._has_reset = False

    # ------------------------------------------------------------------------------------------- construction
    @staticmethod
    def _declared_types(env: Any, agents: list[str]) -> dict[str, str]:
        """agent -> type, as the env's reset infos say it (`agent_type` / `unit_type`); empty if they do not."""
        _, infos = env.reset(seed=0)
        declared = {}
        for agent in agents:
            info = infos.get(agent, {}) if isinstance(infos, Mapping) else {}
            value = next((info[k] for k in _TYPE_INFO_KEYS if isinstance(info, Mapping) and k in info), None)
            if value is not None:
                declared[agent] = str(value)
        return declared if len(declared) == len(agents) else {}

    @staticmethod
    def _types(
        agents: list[str], agent_types: Mapping[str, Sequence[str]] | None, source: str, declared: Mapping[str, str]
    ) -> dict[str, list[str]]:
        types = PettingZooBatch._mapped_types(agents, agent_types, source, declared)
        if len(types) == 1 and len(agents) > 1:
            warnings.warn(
                f"{source!r}: every agent ({agents!r}) is of one type {next(iter(types))!r}, so the team is trained "
                "as homogeneous; if the agents differ, map them with --env-kwargs "
                '\'{"agent_types": {"<type>": ["<agent>", ...], ...}}\' or report agent_type in the reset infos',
                stacklevel=3,
            )
        return types

    @staticmethod
    def _mapped_types(
        agents: list[str], agent_types: Mapping[str, Sequence[str]] | None, source: str, declared: Mapping[str, str]
    ) -> dict[str, list[str]]:
        if agent_types is None and declared:
            by_info: dict[str, list[str]] = {}
            for agent in agents:
                by_info.setdefault(declared[agent], []).append(agent)
            return by_info
        if agent_types is not None:
            mapped = [a for members in agent_types.values() for a in members]
            unknown = sorted(set(mapped) - set(agents))
            missing = [a for a in agents if a not in mapped]
            if unknown or missing or len(mapped) != len(set(mapped)):
                raise EnvAdapterError(
                    f"agent_types={dict(agent_types)!r} must map every agent of {agents!r} to "
                    f"exactly one type (unknown: {unknown!r}, unmapped: {missing!r})"
                )
            return {name: list(members) for name, members in agent_types.items()}
        types: dict[str, list[str]] = {}
        untyped = []
        for agent in agents:
            name = type_from_prefix(agent)
            if name is None:
                untyped.append(agent)
            else:
                types.setdefault(name, []).append(agent)
        if untyped:
            raise EnvAdapterError(
                f"{source!r}: agents {untyped!r} have no type prefix ('<type>_<n>'); give "
                "agent_types={'<type>': ['<agent>', ...], ...} mapping every agent of "
                f"{agents!r} to a type"
            )
        return types

    def _build(self, factory: Callable[..., Any], kwargs: dict[str, Any], builds: str, source: str) -> list[Any]:
        if builds == "env":
            return [call_factory(factory, source, kwargs) for _ in range(self.num_worlds)]
        if builds != "worlds":
            raise EnvAdapterError(f"builds={builds!r} must be 'env' or 'worlds' here ('team_env' goes to make_env)")
        try:
            envs = call_factory(factory, source, kwargs, num_worlds=self.num_worlds)
        except TypeError as error:
            raise EnvAdapterError(
                f"{source!r} with builds='worlds' is called as factory(num_worlds=B, **kwargs) "
                f"and must take num_worlds ({error})"
            ) from error
        if not isinstance(envs, Sequence) or len(envs) != self.num_worlds:
            raise EnvAdapterError(
                f"{source!r} with builds='worlds' must return a sequence of num_worlds="
                f"{self.num_worlds} ParallelEnvs; it returned {type(envs).__name__}"
            )
        return list(envs)

    def _state_source(self, env: Any, mode: str) -> str:
        """'env' (env.state()) or 'observations' (the team's observations concatenated, in possible_agents order)."""
        self._state_order = list(env.possible_agents)
        if mode == "observations" or not callable(getattr(env, "state", None)):
            return "observations"
        observations, _ = env.reset(seed=0)
        try:
            state = np.asarray(env.state(), dtype=np.float32).ravel()
        except NotImplementedError:
            return "observations"
        if mode == "env":
            return "env"
        parts = [np.asarray(observations[a], dtype=np.float32).ravel() for a in self._state_order if a in observations]
        concatenated = np.concatenate(parts) if parts else np.zeros(0, np.float32)
        same = concatenated.shape == state.shape and np.allclose(concatenated, state, rtol=0, atol=1e-6)
        return "observations" if same else "env"

    @staticmethod
    def _episode_limit(env: Any, kwargs: Mapping[str, Any]) -> int:
        for value in (
            kwargs.get("max_cycles"),
            getattr(env, "max_cycles", None),
            getattr(getattr(env, "unwrapped", None), "max_cycles", None),
        ):
            if isinstance(value, int) and value > 0:
                return value
        raise EnvAdapterError(
            "cannot find the episode length of this env (no max_cycles); give it with --env-kwargs "
            '\'{"episode_limit": N}\' (env_kwargs={"episode_limit": N} in code)'
        )

    # ---------------------------------------------------------------------------------------------- contract
    def reset(self, seeds: Sequence[int]) -> None:
        if len(seeds) != self.num_worlds:
            raise EnvAdapterError(f"reset got {len(seeds)} seeds for {self.num_worlds} worlds; give one per world")
        for b, (env, seed) in enumerate(zip(self.envs, seeds, strict=True)):
            observations, infos = env.reset(seed=int(seed))
            self._record(b, env, observations, infos)
        self._done[:] = False
        self._terminated[:] = False
        self._truncated[:] = False
        self._won[:] = False
        self._has_reset = True

    def observations(self) -> dict[str, F32]:
        self._require_reset()
        return {k: v.copy() for k, v in self._obs.items()}

    def action_masks(self) -> dict[str, B8]:
        self._require_reset()
        return {k: v.copy() for k, v in self._masks.items()}

    def state(self) -> F32:
        self._require_reset()
        if self._state_from_env:
            return np.stack([np.asarray(env.state(), dtype=np.float32).ravel() for env in self.envs])
        return np.concatenate([self._obs[name][:, i] for name, i in self._state_slots], axis=1)

    def step(self, actions: Mapping[str, npt.ArrayLike]) -> StepOutput:
        self._require_reset()
        B = self.num_worlds
        given = {}
        for t in self.spec.types:
            if t.name not in actions:
                raise EnvAdapterError(
                    f"actions lack type {t.name!r}; give int arrays (B, n_agents) for {self.spec.type_names!r}"
                )
            array = np.asarray(actions[t.name])
            if array.shape != (B, t.n_agents):
                raise EnvAdapterError(f"actions[{t.name!r}] has shape {array.shape}; give {(B, t.n_agents)}")
            given[t.name] = array
        reward = np.zeros(B, dtype=np.float32)
        invalid = np.zeros(B, dtype=np.int64)
        stepped = ~self._done
        for b in np.flatnonzero(stepped):
            env = self.envs[b]
            present = set(env.agents)
            joint: dict[str, int] = {}
            for t in self.spec.types:
                mask = self._masks[t.name][b]
                for i, agent in enumerate(t.agent_names):
                    if agent not in present:
                        continue
                    action = int(given[t.name][b, i])
                    if not (0 <= action < t.n_actions and mask[i, action]):
                        if self.strict:
                            raise EnvAdapterError(
                                f"world {b}: agent {agent!r} chose action {action}, which its mask forbids or is "
                                f"outside [0, {t.n_actions}); choose a valid one"
                            )
                        invalid[b] += 1
                        action = int(np.argmax(mask[i]))
                    joint[agent] = action
            observations, rewards, terminations, truncations, infos = env.step(joint)
            reward[b] = self._team_reward([float(r) for r in rewards.values()])
            self._won[b] = any(bool(info.get("won", False)) for info in infos.values())
            ended = {a for a in terminations if terminations[a] or truncations.get(a, False)}
            if not env.agents or ended >= set(present):
                self._done[b] = True
                self._terminated[b] = any(terminations.get(a, False) for a in present)
                self._truncated[b] = not self._terminated[b]
            self._record(int(b), env, observations, infos)
        return StepOutput(
            reward=reward,
            terminated=self._terminated.copy(),
            truncated=self._truncated.copy(),
            won=self._won.copy(),
            invalid_actions=invalid,
            extras={"stepped": stepped},
        )

    # ------------------------------------------------------------------------------------------------ helpers
    def _team_reward(self, values: list[float]) -> float:
        if not values:
            return 0.0
        equal = max(values) - min(values) <= 1e-9 * max(1.0, abs(values[0]))
        if self._reward_mode == "auto" and len(values) > 1:
            # Decided once, on the first step with two live agents, so the reward's scale never changes mid-run.
            self._reward_mode = "shared" if equal else "sum"
            log.warning(
                "reward='auto': the agents' first rewards %s, so the team reward %s from now on; force a rule with "
                '--env-kwargs \'{"reward": "sum"|"mean"|"shared"}\'',
                "are equal (a shared team reward)" if equal else "differ (individual rewards)",
                "counts it once" if equal else "is their sum",
            )
        elif self._reward_mode == "shared" and not equal and "unequal" not in self._reward_seen:
            self._reward_seen.add("unequal")
            log.warning("reward='shared', but the agents' rewards differ (%r); the team reward is their mean", values)
        return sum(values) / (len(values) if self._reward_mode in ("mean", "shared") else 1)

    def _require_reset(self) -> None:
        if not self._has_reset:
            raise EnvAdapterError("the batch has not been reset; call reset(seeds) with one seed per world first")

    def _record(self, b: int, env: Any, observations: Mapping[str, Any], infos: Mapping[str, Any]) -> None:
        present = set(env.agents) if not self._done[b] else set()
        for t in self.spec.types:
            obs, masks = self._obs[t.name][b], self._masks[t.name][b]
            is_dict = self._sizes[t.name][2]
            for i, agent in enumerate(t.agent_names):
                masks[i] = False
                if agent not in present or agent not in observations:
                    obs[i] = 0.0 if agent not in present else obs[i]
                    masks[i, 0] = True
                    continue
                raw = observations[agent]
                obs[i] = np.asarray(raw["observation"] if is_dict else raw, dtype=np.float32).ravel()
                info = infos.get(agent, {}) if isinstance(infos, Mapping) else {}
                if "action_mask" in info:
                    masks[i] = np.asarray(info["action_mask"]).astype(bool)
                elif is_dict and "action_mask" in raw:
                    masks[i] = np.asarray(raw["action_mask"]).astype(bool)
                else:
                    masks[i] = True
