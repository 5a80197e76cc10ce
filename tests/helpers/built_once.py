"""A shared test fixture made once per session, across pytest-xdist workers (a trained tiny run, say)."""

from __future__ import annotations

import fcntl
import os
import shutil
from collections.abc import Callable
from pathlib import Path

import pytest


def built_once(tmp_path_factory: pytest.TempPathFactory, name: str, build: Callable[[Path], None]) -> Path:
    """A folder that ``build(folder)`` fills once per test session, shared by every pytest-xdist worker: the first
    worker to ask builds it under a file lock, the others wait and reuse it. Read-only for the tests (copy it to
    change it)."""
    base = tmp_path_factory.getbasetemp()
    # Under xdist each worker's base temp is <session temp>/popen-gw<N>; their parent is the session's.
    root = base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base
    folder = root / f"built-once-{name}"
    with (root / f"built-once-{name}.lock").open("w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not (folder / ".built").is_file():
            shutil.rmtree(folder, ignore_errors=True)
            folder.mkdir(parents=True)
            build(folder)
            (folder / ".built").touch()
    return folder
