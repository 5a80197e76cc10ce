"""Batched team environments for the trainer: the skirmish core or any PettingZoo ParallelEnv (numpy only).

`make_env` is the one way a run gets its environment; it refuses environments whose agents carry no type.
"""

from __future__ import annotations

import inspect
from collections.abc import Mapping
from typing import Any, cast

from stsr_ros.contract import TeamEnv, TeamSpec
from stsr_train.envs.errors import EnvAdapterError
from stsr_train.envs.pettingzoo_batch import (
    ADAPTER_KEYS,
    PettingZooBatch,
    call_factory,
    import_factory,
    type_from_prefix,
)
from stsr_train.envs.workers import WorkerTeamEnv, check_workers
from stsr_train.errors import TeamSpecError

__all__ = [
    "ADAPTER_KEYS",
    "EnvAdapterError",
    "PettingZooBatch",
    "check_team_env",
    "import_factory",
    "make_env",
    "type_from_prefix",
]


def make_env(name_or_import_path: str, num_worlds: int, env_kwargs: Mapping[str, Any] | None = None) -> TeamEnv:
    """A TeamEnv: `SkirmishCore` for a scenario name or .json path, `PettingZooBatch` for `package.module:factory`.

    ``env_kwargs`` (``--env-kwargs`` of train) is a mapping, never keyword arguments of this function, so an env
    whose own arguments are called ``scenario`` cannot collide with ours. For a PettingZoo factory, `agent_types`,
    `episode_limit`, `reward`, `strict`, `state` and `builds` go to the adapter (stsr_train/envs/pettingzoo_batch.py)
    and every other key to the factory; ``workers`` (default 1) splits the worlds across that many env processes
    stepping at the same time (stsr_train/envs/workers.py). With ``builds="team_env"`` the factory is called once as
    ``factory(num_worlds=B, **kwargs)`` and returns a natively batched TeamEnv, used as it is. A key the factory does
    not take is an EnvAdapterError naming it; for a skirmish scenario, only `SkirmishCore`'s own keyword arguments
    (``strict``) are accepted.
    """
    kwargs = dict(env_kwargs or {})
    if ":" in name_or_import_path:
        workers = min(check_workers(kwargs.pop("workers", 1)), num_worlds)
        if workers > 1:
            return check_team_env(WorkerTeamEnv(name_or_import_path, num_worlds, kwargs, workers), name_or_import_path)
        if kwargs.get("builds") == "team_env":
            del kwargs["builds"]
            return check_team_env(_team_env(name_or_import_path, num_worlds, kwargs), name_or_import_path)
        adapter = {k: kwargs.pop(k) for k in ADAPTER_KEYS if k in kwargs}
        env = PettingZooBatch(name_or_import_path, kwargs=kwargs, num_worlds=num_worlds, **adapter)
        return check_team_env(env, name_or_import_path)
    from sim_node.core import SkirmishCore
    from sim_node.errors import SimError

    # the scenario and the batch size are ours to give; the rest of SkirmishCore's keyword arguments are the user's
    allowed = [name for name in inspect.signature(SkirmishCore).parameters if name not in ("scenario", "num_worlds")]
    unknown = sorted(set(kwargs) - set(allowed))
    if unknown:
        raise EnvAdapterError(
            f"env_kwargs keys {unknown!r} are not keyword arguments of the skirmish scenario "
            f"{name_or_import_path!r}; it takes only {allowed!r} (--env-kwargs '{{\"strict\": true}}'), so remove the "
            "others (keys such as agent_types belong to PettingZoo factories 'package.module:factory')"
        )
    try:
        return SkirmishCore(name_or_import_path, num_worlds, **kwargs)  # implements TeamEnv
    except SimError as error:
        raise EnvAdapterError(
            f"{name_or_import_path!r} is not a skirmish scenario ({error}); give a scenario name, "
            "a .json path or 'package.module:factory' for a PettingZoo env"
        ) from error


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
