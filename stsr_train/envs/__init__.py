"""Batched team environments for the trainer: the skirmish core or any PettingZoo ParallelEnv (numpy only).

`make_env` is the one way a run gets its environment; it refuses environments whose agents carry no type.
"""

from __future__ import annotations

import inspect
from collections.abc import Mapping
from typing import Any

from stsr_ros.contract import TeamEnv
from stsr_train.envs.errors import EnvAdapterError
from stsr_train.envs.in_process import check_team_env, make_in_process_env
from stsr_train.envs.pettingzoo_batch import ADAPTER_KEYS, PettingZooBatch, import_factory, type_from_prefix
from stsr_train.envs.workers import WorkerTeamEnv, check_workers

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
        return make_in_process_env(name_or_import_path, num_worlds, kwargs)
    from sim_node.core import SkirmishCore  # noqa: PLC0415 - numba compiles the skirmish kernels on import; a PettingZoo run skips it
    from sim_node.errors import SimError  # noqa: PLC0415 - numba compiles the skirmish kernels on import; a PettingZoo run skips it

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
