"""``python -m lab.worker TASK.json``: run one job's task (``lab.tasks``) in this process; exit with its code.

The runner (``lab.execution``) starts one such process per job, inside the frozen copy of the packages for a grid,
so a crash fails that job only and the code cannot change under a running sweep.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from pathlib import Path

from lab.errors import LabError
from lab.tasks import Task, run_task


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) != 1:
        print("usage: python -m lab.worker TASK.json", file=sys.stderr)
        return 2
    task = Task.from_json(json.loads(Path(args[0]).read_text()))
    try:
        return run_task(task)
    except Exception as error:
        if not _said_to_the_user(error):
            raise
        print(f"error: {error}", file=sys.stderr)
        return 2


def _said_to_the_user(error: Exception) -> bool:
    """An error of the project's own classes: its message says what to do, as the CLI prints it (no traceback)."""
    # Imported here, after the task ran: the worker itself imports only the lab, so that it starts on any code.
    from sim_node.errors import SimError  # noqa: PLC0415 - after the task ran: the worker itself imports only the lab
    from stsr_ros.errors import StsrRosError  # noqa: PLC0415 - after the task ran: the worker itself imports only the lab
    from stsr_train.errors import StsrTrainError  # noqa: PLC0415 - after the task ran: the worker itself imports only the lab

    return isinstance(error, LabError | StsrTrainError | StsrRosError | SimError)


if __name__ == "__main__":
    raise SystemExit(main())
