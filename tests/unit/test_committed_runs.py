"""Experiment runs whose compact artefacts are committed as each finishes (lab.committed_runs)."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

from lab.committed_runs import COMPLETE, COPIED, is_complete, store_run, train_and_store


def _git(repo: Path, *args: str) -> str:
    return subprocess.run(["git", *args], cwd=repo, capture_output=True, text=True, check=True, timeout=60).stdout


def _finished_run(scratch: Path) -> None:
    scratch.mkdir(parents=True)
    (scratch / "config.json").write_text("{}\n")
    (scratch / "eval.csv").write_text("env_step,win_rate\n100,0.5\n")
    (scratch / "final_eval.json").write_text(json.dumps({"env_steps": 100, "final_eval": {"win_rate": 0.5}}) + "\n")
    (scratch / "experiment.json").write_text('{"seed": 0}\n')
    rows = "".join(f"{k * 10},{k}\n" for k in range(200))
    (scratch / "metrics.csv").write_text("env_step,episodes\n" + rows)
    (scratch / "checkpoints").mkdir()
    (scratch / "checkpoints" / "big.bin").write_bytes(b"0" * 1000)


def test_a_finished_run_is_stored_and_committed_alone(tmp_path: Path) -> None:
    repo = tmp_path / "repo"
    repo.mkdir()
    _git(repo, "init", "-q")
    _git(repo, "config", "user.email", "t@example.org")
    _git(repo, "config", "user.name", "t")
    (repo / "other.txt").write_text("work in progress\n")
    _git(repo, "add", "other.txt")  # staged by someone else: must not go into the run's commit
    scratch = tmp_path / "scratch" / "seed0"
    _finished_run(scratch)
    artefacts = repo / "experiments" / "x" / "runs"
    dest = artefacts / "task" / "seed0"
    said = store_run(
        scratch, dest, repo=repo, artefact_root=artefacts, duration_s=12.3, commit=True, message="x: task/seed0 done"
    )
    assert said == "committed"
    assert is_complete(dest)
    assert sorted(p.name for p in dest.iterdir()) == sorted([*COPIED, "metrics_summary.csv", COMPLETE])
    marker = json.loads((dest / COMPLETE).read_text())
    assert marker["env_steps"] == 100
    assert marker["duration_s"] == 12.3
    assert len((dest / "metrics_summary.csv").read_text().splitlines()) == 51  # header + 50 rows of 200
    assert _git(repo, "log", "-1", "--format=%s").strip() == "x: task/seed0 done"
    committed = _git(repo, "show", "--name-only", "--format=", "HEAD").split()
    assert len(committed) == 6
    assert all(name.startswith("experiments/x/runs/task/seed0/") for name in committed)
    assert "other.txt" in _git(repo, "diff", "--cached", "--name-only")  # still staged, untouched
    again = store_run(
        scratch, dest, repo=repo, artefact_root=artefacts, duration_s=12.3, commit=True, message="x: again"
    )
    assert again in {"stored, already committed", "committed"}  # the finished time changes; nothing else does


def test_without_commit_the_folder_is_only_written(tmp_path: Path) -> None:
    scratch = tmp_path / "scratch"
    _finished_run(scratch)
    dest = tmp_path / "out" / "seed0"
    said = store_run(
        scratch, dest, repo=tmp_path, artefact_root=tmp_path / "out", duration_s=1.0, commit=False, message="-"
    )
    assert said == "stored"
    assert is_complete(dest)
    assert not (dest / "checkpoints").exists()


_CHILD = """
import json, sys
from pathlib import Path
args = sys.argv[1:]
job = json.loads(args[args.index("--one") + 1])
scratch = Path(args[args.index("--runs") + 1]) / f"seed{job['seed']}"
if job["seed"] == 1:
    sys.exit(3)  # a failed run
scratch.mkdir(parents=True, exist_ok=True)
for name, text in {
    "config.json": "{}",
    "eval.csv": "env_step,win_rate\\n100,0.5\\n",
    "final_eval.json": json.dumps({"env_steps": int(args[args.index("--budget") + 1])}),
    "experiment.json": json.dumps(job),
    "metrics.csv": "env_step,episodes\\n10,1\\n",
}.items():
    (scratch / name).write_text(text + "\\n")
"""


def test_train_and_store_runs_the_child_stores_its_run_and_then_skips_it(tmp_path: Path) -> None:
    script = tmp_path / "experiment_x.py"
    script.write_text(_CHILD)
    runs, artefacts = tmp_path / "runs", tmp_path / "artefacts"

    def one(seed: int) -> str:
        return train_and_store(
            str(script),
            {"seed": seed},
            runs_root=runs,
            scratch=runs / f"seed{seed}",
            dest=artefacts / f"seed{seed}",
            repo=tmp_path,
            artefact_root=artefacts,
            budget=100,
            eval_interval=50,
            commit=False,
            label=f"seed{seed}",
        )

    assert one(0) == "seed0: stored"
    assert json.loads((artefacts / "seed0" / COMPLETE).read_text())["env_steps"] == 100
    assert one(0) == "seed0: already complete"
    failed = one(1)
    assert failed.startswith("seed1: exit 3, see ")
    assert failed.endswith("train.log")
    assert not is_complete(artefacts / "seed1")
