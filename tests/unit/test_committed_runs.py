"""Experiment runs whose compact artefacts are committed as each finishes (lab.committed_runs), on the lab's runner."""

from __future__ import annotations

import io
import json
import subprocess
from pathlib import Path

from lab.committed_runs import COMPLETE, COPIED, is_complete, run_script_jobs, script_job
from lab.grid import Job

# A stand-in for a script's training function: writes what a finished run directory holds, or fails for seed 1.
_FINISHED_RUN = """
import json, sys
from pathlib import Path
scratch, seed, budget = Path(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
if seed == 1:
    sys.exit(3)  # a failed run
scratch.mkdir(parents=True, exist_ok=True)
rows = "".join(f"{k * 10},{k}\\n" for k in range(200))
for name, text in {
    "config.json": "{}\\n",
    "eval.csv": "env_step,win_rate\\n100,0.5\\n",
    "experiment.json": json.dumps({"seed": seed}) + "\\n",
    "metrics.csv": "env_step,episodes\\n" + rows,
}.items():
    (scratch / name).write_text(text)
(scratch / "checkpoints").mkdir(exist_ok=True)
(scratch / "checkpoints" / "big.bin").write_bytes(b"0" * 1000)
(scratch / "final_eval.json").write_text(json.dumps({"env_steps": budget, "final_eval": {"win_rate": 0.5}}) + "\\n")
open(Path(sys.argv[4]), "a").write(f"seed{seed}\\n")
"""
FAKE_SCRIPT = Path(__file__).resolve().parents[1] / "helpers" / "fake_jobs.py"


def _git(repo: Path, *args: str) -> str:
    return subprocess.run(["git", *args], cwd=repo, capture_output=True, text=True, check=True, timeout=60).stdout


def _jobs(tmp_path: Path, artefacts: Path, seeds: tuple[int, ...]) -> list[Job]:
    ran = tmp_path / "ran.log"
    return [
        script_job(
            FAKE_SCRIPT,
            "python",
            {"code": _FINISHED_RUN, "argv": [str(tmp_path / "runs" / f"seed{s}"), str(s), "100", str(ran)]},
            label=f"task/seed{s}",
            scratch=tmp_path / "runs" / f"seed{s}",
            dest=artefacts / "task" / f"seed{s}",
        )
        for s in seeds
    ]


def test_a_finished_run_is_stored_and_committed_alone(tmp_path: Path) -> None:
    repo = tmp_path / "repo"
    repo.mkdir()
    _git(repo, "init", "-q")
    _git(repo, "config", "user.email", "t@example.org")
    _git(repo, "config", "user.name", "t")
    (repo / "other.txt").write_text("work in progress\n")
    _git(repo, "add", "other.txt")  # staged by someone else: must not go into the run's commit
    artefacts = repo / "experiments" / "x" / "runs"
    said = io.StringIO()
    failed = run_script_jobs(_jobs(tmp_path, artefacts, (0,)), 1, script="x.py", commit_root=artefacts, stream=said)
    assert failed == 0
    assert "task/seed0: committed: x: task/seed0 done" in said.getvalue()
    dest = artefacts / "task" / "seed0"
    assert is_complete(dest)
    assert sorted(p.name for p in dest.iterdir()) == sorted([*COPIED, "metrics_summary.csv", COMPLETE])
    marker = json.loads((dest / COMPLETE).read_text())
    assert marker["env_steps"] == 100
    assert marker["duration_s"] > 0
    assert len((dest / "metrics_summary.csv").read_text().splitlines()) == 51  # header + 50 rows of 200
    assert _git(repo, "log", "-1", "--format=%s").strip() == "x: task/seed0 done"
    committed = _git(repo, "show", "--name-only", "--format=", "HEAD").split()
    assert len(committed) == 6
    assert all(name.startswith("experiments/x/runs/task/seed0/") for name in committed)
    assert "other.txt" in _git(repo, "diff", "--cached", "--name-only")  # still staged, untouched


def test_without_commit_the_folder_is_only_written(tmp_path: Path) -> None:
    artefacts = tmp_path / "out"
    assert (
        run_script_jobs(_jobs(tmp_path, artefacts, (0,)), 1, script="x.py", commit_root=None, stream=io.StringIO()) == 0
    )
    dest = artefacts / "task" / "seed0"
    assert is_complete(dest)
    assert not (dest / "checkpoints").exists()


def test_the_runner_trains_stores_and_then_skips_a_run_and_reports_a_failed_one(tmp_path: Path) -> None:
    artefacts = tmp_path / "artefacts"
    said = io.StringIO()
    failed = run_script_jobs(_jobs(tmp_path, artefacts, (0, 1)), 2, script="x.py", commit_root=None, stream=said)
    assert failed == 1
    assert json.loads((artefacts / "task" / "seed0" / COMPLETE).read_text())["env_steps"] == 100
    assert "FAILED task/seed1: exited with code 3" in said.getvalue()
    assert not is_complete(artefacts / "task" / "seed1")
    # again: seed0 is complete and does not run; seed1 fails again
    assert run_script_jobs(_jobs(tmp_path, artefacts, (0, 1)), 2, script="x.py", commit_root=None, stream=said) == 1
    assert (tmp_path / "ran.log").read_text().split() == ["seed0"]
