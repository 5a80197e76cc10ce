"""Build the batched team environment a run trains on, and check that its agents have types.

`scenario` goes to `stsr_train.envs.make_env`: a skirmish scenario name or .json path, or ``package.module:factory``
of a PettingZoo ParallelEnv (agent types from `agent_types` in env_kwargs, else from the `<type>_<n>` agent names).
"""

from __future__ import annotations

from typing import Any, cast

from sim_node.spec import TeamSpec
from stsr_train.errors import TeamSpecError
from stsr_train.rollout import TeamEnv

__all__ = ["build_env", "check_team_env"]


def build_env(scenario: str, num_worlds: int, **kwargs: Any) -> TeamEnv:
    from stsr_train.envs import make_env

    return check_team_env(make_env(scenario, num_worlds, **dict(kwargs)), scenario)


def check_team_env(env: object, source: str) -> TeamEnv:
    """Refuse environments whose agents carry no type, saying how to give the mapping."""
    spec = getattr(env, "spec", None)
    if not isinstance(spec, TeamSpec):
        agents = getattr(env, "possible_agents", None)
        hint = (
            f"it looks like a PettingZoo ParallelEnv with agents {list(agents)!r}, whose agents have no type; "
            "give 'package.module:factory' as the scenario and map every agent to a type with --env-kwargs "
            '\'{"agent_types": {"<type>": ["<agent>", ...], ...}}\' (agents of a type share observation and '
            "action sizes)"
            if agents is not None
            else "return an object with the TeamEnv interface of docs/ARCHITECTURE.md (spec, reset, observations, "
            "action_masks, state, step)"
        )
        raise TeamSpecError(f"environment from {source!r} has no TeamSpec `spec` (got {type(spec).__name__}); {hint}")
    for needed in ("reset", "observations", "action_masks", "state", "step"):
        if not callable(getattr(env, needed, None)):
            raise TeamSpecError(f"environment from {source!r} lacks method {needed!r} of the TeamEnv contract")
    return cast(TeamEnv, env)
