"""A tiny campaign through the real `python -m stsr_train compare`: artefacts committed, a fresh clone runs nothing.

The campaign lives in a throw-away git repository laid out like the project (its .gitignore files copied), so the
test also shows that the committed artefact folders are not swallowed by the top-level ``runs/`` ignore rule.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from lab.campaign import flat_hyperparameters
from stsr_train.config import TrainConfig

pytestmark = pytest.mark.smoke

REPO = Path(__file__).resolve().parents[2]
RUN_IDS = ("1s1z_vs_1z/stsr/seed0", "1s1z_vs_1z/qmix/seed0")


def _campaign() -> dict[str, object]:
    return {
        "name": "tiny",
        "seeds": [0],
        "scenarios": {
            "1s1z_vs_1z": {
                "composition": "heterogeneous",
                "budget_steps": 1500,
                "eval_interval_steps": 750,
                "eval_episodes": 4,
                "train_args": ["--preset", "none"],
            }
        },
        "sections": [{"name": "main", "scenarios": ["1s1z_vs_1z"], "variants": ["stsr", "qmix"]}],
        "campaign": {
            "blocks": [{"name": "a", "title": "both methods", "sections": ["main"]}],
            "hyperparameters": flat_hyperparameters(TrainConfig()),
        },
    }


def _git(cwd: Path, *args: str) -> str:
    return subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, check=True, timeout=60).stdout


def _compare(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "stsr_train", "compare", *args, "--report-every", "1"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )


def _repo_with_campaign(root: Path) -> Path:
    """A git repository holding the campaign file and the project's two .gitignore files; returns the file."""
    root.mkdir()
    _git(root, "init", "-q", "-b", "main")
    _git(root, "config", "user.email", "campaign@test")
    _git(root, "config", "user.name", "campaign test")
    shutil.copy(REPO / ".gitignore", root / ".gitignore")
    folder = root / "experiments" / "campaigns" / "tiny"
    folder.mkdir(parents=True)
    shutil.copy(REPO / "experiments" / "campaigns" / ".gitignore", folder.parent / ".gitignore")
    (folder / "campaign.json").write_text(json.dumps(_campaign(), indent=1))
    _git(root, "add", "-A")
    _git(root, "commit", "-q", "-m", "declare the tiny campaign")
    return folder / "campaign.json"


def test_campaign_commits_each_run_and_a_fresh_clone_runs_nothing(tmp_path: Path) -> None:
    origin = tmp_path / "origin"
    campaign = _repo_with_campaign(origin)
    (origin / "unrelated.txt").write_text("staged by someone else\n")
    _git(origin, "add", "unrelated.txt")

    # --only: one run now, the other left for a later invocation
    only = _compare(
        "--grid", str(campaign), "--out", str(tmp_path / "scratch"), "--commit-results", "--only", "*/qmix/*"
    )
    assert only.returncode == 0, only.stderr
    assert "1/1 done (0 already complete)" in only.stderr
    assert not (campaign.parent / "runs" / RUN_IDS[0]).exists()
    first = _compare("--grid", str(campaign), "--out", str(tmp_path / "scratch"), "--commit-results")
    assert first.returncode == 0, first.stderr
    assert "2/2 done (1 already complete)" in first.stderr
    for run_id in RUN_IDS:
        folder = campaign.parent / "runs" / run_id
        names = sorted(p.name for p in folder.iterdir())
        assert names == ["COMPLETE.json", "config.json", "eval.csv", "final_eval.json", "metrics_summary.csv"]
        assert (folder / "metrics_summary.csv").stat().st_size < 50_000
        marker = json.loads((folder / "COMPLETE.json").read_text())
        assert len(marker["git_commit"]) == 40
        assert marker["git_dirty"] in ("yes", "no")
        assert marker["env_steps"] >= 1500
        assert marker["duration_s"] > 0
        assert marker["env_steps_per_s"] > 0
        # the commit holds this run's folder and nothing else; the file someone else staged stays staged
        log = _git(origin, "log", "--format=%s", f"--grep={run_id}")
        assert log.strip() == f"campaign tiny: {run_id} done"
        touched = _git(origin, "log", "--format=", "--name-only", f"--grep={run_id}").split()
        assert touched
        assert all(t.startswith(f"experiments/campaigns/tiny/runs/{run_id}/") for t in touched)
    assert _git(origin, "diff", "--cached", "--name-only").split() == ["unrelated.txt"]
    assert _git(origin, "status", "--porcelain", "--", "experiments").strip() == ""

    clone = tmp_path / "clone"
    _git(tmp_path, "clone", "-q", str(origin), str(clone))
    cloned = clone / "experiments" / "campaigns" / "tiny" / "campaign.json"
    fresh = tmp_path / "fresh_scratch"
    second = _compare("--grid", str(cloned), "--out", str(fresh), "--report", str(tmp_path / "RESULTS.md"))
    assert second.returncode == 0, second.stderr
    assert "2/2 done (2 already complete)" in second.stderr
    assert not (fresh / "runs").exists()  # nothing trained on the clone
    page = (tmp_path / "RESULTS.md").read_text()
    assert "| 1s1z_vs_1z (win %) |" in page
    assert "n=1 | " in page
    assert f"python -m stsr_train compare --grid {cloned} --commit-results" in page  # how it continues

    status = _compare("--grid", str(cloned), "--out", str(fresh), "--status")
    assert status.returncode == 0, status.stderr
    assert "block a (both methods): 2/2 done, 0 running, 0 left" in status.stdout
    assert "measured: 1s1z_vs_1z" in status.stdout
    assert "ETA: nothing left" in status.stdout
