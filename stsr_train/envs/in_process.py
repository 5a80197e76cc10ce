"""A PettingZoo factory's env built in this process: the adapter, or the factory's own batched TeamEnv.

`make_env` (stsr_train/envs/__init__.py) uses it for ``package.module:factory`` envs without workers, and each worker
process of `WorkerTeamEnv` (stsr_train/envs/workers.py) builds its worlds with it, so the two cannot differ.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, cast

from stsr_ros.contract import TeamEnv, TeamSpec
from stsr_train.envs.errors import EnvAdapterError
from stsr_train.envs.pettingzoo_batch import ADAPTER_KEYS, PettingZooBatch, call_factory, import_factory
from stsr_train.errors import TeamSpecError

__all__ = ["check_team_env", "make_in_process_env"]


def make_in_process_env(factory_path: str, num_worlds: int, kwargs: Mapping[str, Any]) -> TeamEnv:
    """The env of ``factory_path`` for ``num_worlds`` worlds in this process: with ``builds="team_env"`` the
    factory's own batched TeamEnv, else the PettingZoo adapter; ``kwargs`` hold no ``workers`` key."""
    kwargs = dict(kwargs)
    if kwargs.get("builds") == "team_env":
        del kwargs["builds"]
        return check_team_env(_team_env(factory_path, num_worlds, kwargs), factory_path)
    adapter = {k: kwargs.pop(k) for k in ADAPTER_KEYS if k in kwargs}
    env = PettingZooBatch(factory_path, kwargs=kwargs, num_worlds=num_worlds, **adapter)
    return check_team_env(env, factory_path)


def _team_env(factory_path: str, num_worlds: int, kwargs: Mapping[str, Any]) -> object:
    """A natively batched env of ``builds="team_env"``: ``factory(num_worlds=B, **kwargs)``."""
    try:
        return call_factory(import_factory(factory_path), factory_path, kwargs, num_worlds=num_worlds)
    except TypeError as error:
        if "num_worlds" not in str(error):
            raise
        raise EnvAdapterError(
            f"{factory_path!r} with builds='team_env' is called as factory(num_worlds=B, **kwargs) "
            f"and must take num_worlds ({error})"
        ) from error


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
