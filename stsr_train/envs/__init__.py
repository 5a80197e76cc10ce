"""Batched team environments for the trainer: the skirmish core or any PettingZoo ParallelEnv (numpy only)."""

from __future__ import annotations

from typing import Any

from stsr_train.envs.errors import EnvAdapterError
from stsr_train.envs.pettingzoo_batch import PettingZooBatch, import_factory, type_from_prefix

__all__ = ["EnvAdapterError", "PettingZooBatch", "import_factory", "make_env", "type_from_prefix"]


def make_env(name_or_import_path: str, num_worlds: int, **kwargs: Any) -> Any:
    """A TeamEnv: `SkirmishCore` for a scenario name or .json path, `PettingZooBatch` for `package.module:factory`.

    For a PettingZoo factory, `agent_types`, `episode_limit`, `reward` and `strict` go to the adapter and every
    other keyword argument to the factory.
    """
    if ":" in name_or_import_path:
        adapter_keys = ("agent_types", "episode_limit", "reward", "strict")
        adapter = {k: kwargs.pop(k) for k in adapter_keys if k in kwargs}
        return PettingZooBatch(name_or_import_path, kwargs=kwargs, num_worlds=num_worlds, **adapter)
    from sim_node.core import SkirmishCore
    from sim_node.errors import SimError

    try:
        return SkirmishCore(name_or_import_path, num_worlds, **kwargs)
    except SimError as error:
        raise EnvAdapterError(f"{name_or_import_path!r} is not a skirmish scenario ({error}); give a scenario name, "
                              "a .json path or 'package.module:factory' for a PettingZoo env") from error  # fmt: skip
