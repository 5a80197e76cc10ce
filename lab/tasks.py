"""What a job does, as data: a function and its JSON keyword arguments, run in a worker process (``lab.worker``).

A grid's training run is ``lab.trainer_tasks:train`` of a whole `TrainConfig` (as ``config_to_dict`` writes it), a
transfer evaluation ``lab.trainer_tasks:transfer``, a representation job ``lab.trainer_tasks:represent``; an experiment
script names one of its own functions (``experiments/mpe2_stability.py:train_task``). The function runs in the worker
process, on the code that process imports (a frozen copy of the packages, for a grid). Nothing is rendered as a command
line and parsed back. This module imports nothing of the product, so a worker starts on any code.
"""

from __future__ import annotations

import importlib
import importlib.util
import json
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lab.errors import CompareError

__all__ = ["Task", "resolve", "run_task"]


@dataclass(frozen=True)
class Task:
    """A function, ``package.module:name`` or ``path/to/script.py:name``, and its keyword arguments (JSON values)."""

    function: str
    kwargs: Mapping[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {"function": self.function, "kwargs": dict(self.kwargs)}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Task:
        return cls(str(data["function"]), dict(data.get("kwargs", {})))

    def describe(self) -> str:
        """One line for a job's log and ``--dry-run``."""
        return f"{self.function} {json.dumps(dict(self.kwargs), sort_keys=True)}"


def resolve(function: str) -> Callable[..., Any]:
    """The function a task names; errors name the task's function and say what form it takes."""
    module_name, _, name = function.partition(":")
    if not module_name or not name:
        raise CompareError(f"task function {function!r} must be 'package.module:name' or 'path/to/script.py:name'")
    if module_name.endswith(".py"):
        path = Path(module_name).resolve()
        spec = importlib.util.spec_from_file_location(path.stem, path)
        if spec is None or spec.loader is None or not path.is_file():
            raise CompareError(f"task function {function!r}: script {str(path)!r} does not exist")
        module = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = module  # a script's dataclasses look their module up while it runs
        spec.loader.exec_module(module)
    else:
        module = importlib.import_module(module_name)
    found = getattr(module, name, None)
    if not callable(found):
        raise CompareError(f"task function {function!r}: {module_name!r} has no function {name!r}")
    return found  # type: ignore[no-any-return]


def run_task(task: Task) -> int:
    """Call the task's function; its return value (an exit code) or 0."""
    code = resolve(task.function)(**task.kwargs)
    return int(code) if isinstance(code, int) else 0
