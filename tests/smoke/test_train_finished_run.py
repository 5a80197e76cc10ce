"""`python -m stsr_train train` on a finished run directory says so, exits 0 and changes no file (issue 13, H)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest

from tests.helpers.cli import CliResult, run_stsr_train
from tests.helpers.tiny_run import TINY_1S1Z

pytestmark = pytest.mark.smoke

TINY = ["train", *TINY_1S1Z]


def _train(run_dir: Path, budget: int) -> CliResult:
    return run_stsr_train(*TINY, "--budget-steps", str(budget), "--run-dir", str(run_dir))


def _hashes(run_dir: Path) -> dict[str, str]:
    return {
        str(p.relative_to(run_dir)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(run_dir.rglob("*"))
        if p.is_file()
    }


def test_train_again_on_a_finished_run_changes_nothing_and_a_larger_budget_extends_it(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    first = _train(run_dir, 400)
    assert first.returncode == 0, first.stderr[-3000:]
    trained = json.loads((run_dir / "final_eval.json").read_text())["env_steps"]
    before = _hashes(run_dir)
    again = _train(run_dir, 400)
    assert again.returncode == 0, again.stderr[-3000:]
    assert _hashes(run_dir) == before
    assert f"already finished: trained {trained} env steps, budget_steps=400; nothing was trained" in again.stdout
    extended = _train(run_dir, trained + 200)
    assert extended.returncode == 0, extended.stderr[-3000:]
    final = json.loads((run_dir / "final_eval.json").read_text())
    assert final["resumed_from"] == trained
    assert final["env_steps"] >= trained + 200
