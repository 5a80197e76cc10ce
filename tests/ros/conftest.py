"""Fixtures of the ROS tier shared by several test modules."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.helpers.built_once import built_once
from tests.helpers.cli import run_stsr_train

TINY_RUN_SCENARIO = "1s1z_vs_1z"


@pytest.fixture(scope="session")
def trained_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A real run of the real trainer CLI on a tiny budget, exported by the real export CLI (both run in this
    process, ``run_stsr_train``): (run dir, export dir).

    Shared by the session and its xdist workers (built once, ``built_once``), so a test that changes the run
    (retraining, re-exporting) works on a copy.
    """
    run_dir = built_once(tmp_path_factory, "trained-run", _train_and_export) / "tiny"
    return run_dir, run_dir / "export"


def _train_and_export(folder: Path) -> None:
    run_dir = folder / "tiny"
    train = [
        "train",
        "--scenario",
        TINY_RUN_SCENARIO,
        "--budget-steps",
        "3000",
        "--num-worlds",
        "8",
        "--eval-interval-steps",
        "1500",
        "--eval-episodes",
        "8",
        "--seed",
        "3",
        "--run-dir",
        str(run_dir),
        "--no-progress",
        "--forward-model.pretrain-episodes",
        "8",
        "--forward-model.pretrain-updates",
        "10",
    ]
    done = run_stsr_train(*train)
    assert done.returncode == 0, done.stdout + done.stderr
    done = run_stsr_train("export", str(run_dir), "--out", str(run_dir / "export"))
    assert done.returncode == 0, done.stdout + done.stderr
