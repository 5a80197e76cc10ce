"""A task for the runner's tests (``lab.tasks.Task("tests.helpers.fake_jobs:python", {...})``): a snippet of Python
run in the job's worker process as ``python -c CODE ARGV...`` would run it, so a test can fake a trainer cheaply."""

from __future__ import annotations

import sys
from collections.abc import Sequence


def python(code: str, argv: Sequence[str] = ()) -> int:
    sys.argv = ["-c", *argv]
    exec(compile(code, "<fake job>", "exec"), {"__name__": "__main__"})
    return 0
