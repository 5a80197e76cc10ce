"""Experiment scripts whose finished runs keep their compact artefacts in git, so that they continue on any clone.

A script (experiments/scale_invariance.py, experiments/mpe2_stability.py) lists its jobs; each job trains in a child
process into a scratch directory under ``runs/`` (git-ignored: checkpoints, replay, full logs; an interrupted run
resumes there from its checkpoint on the same machine). When it finishes, `store_run` copies config.json, eval.csv,
final_eval.json, the script's own job description and a metrics summary beside the script, and COMPLETE.json last
(the code commit, whether the code differed from it, wall time, env steps), then commits only that folder. A job
whose COMPLETE.json is committed is done on every clone; a run cut off on another machine is trained again.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import TypeVar

from lab.campaign import summarise_metrics

__all__ = [
    "COMPLETE",
    "COPIED",
    "child_command",
    "experiment_parser",
    "is_complete",
    "run_child",
    "run_jobs",
    "store_run",
    "train_and_store",
]

COPIED = ("config.json", "eval.csv", "final_eval.json", "experiment.json")
"""Files of a finished run's scratch directory kept as they are (experiment.json: the script's job description)."""
COMPLETE = "COMPLETE.json"
CODE_PATHS = ("stsr_train", "sim_node", "stsr_ros", "experiments")
_GIT = threading.Lock()  # two workers finish at about the same time; git allows one index writer
Job = TypeVar("Job")


def _git(root: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["git", *args], cwd=root, capture_output=True, text=True, timeout=120, check=False)


def is_complete(artefact_dir: Path) -> bool:
    return (artefact_dir / COMPLETE).is_file()


def store_run(
    scratch: Path,
    dest: Path,
    *,
    repo: Path,
    artefact_root: Path,
    duration_s: float,
    commit: bool,
    message: str,
    files: Sequence[str] = COPIED,
) -> str:
    """Copy a finished run's compact artefacts (``files`` and a metrics summary) from ``scratch`` to ``dest``
    (COMPLETE.json last) and commit ``artefact_root`` (a folder whose commit failed earlier goes in with this one);
    say what happened, in words."""
    tmp = dest.with_name(f".{dest.name}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    for name in files:
        shutil.copy2(scratch / name, tmp / name)
    summarise_metrics(scratch / "metrics.csv", tmp / "metrics_summary.csv")
    final = json.loads((scratch / "final_eval.json").read_text())
    marker = {
        "commit": _git(repo, "rev-parse", "HEAD").stdout.strip(),
        "code_differs_from_commit": bool(_git(repo, "status", "--porcelain", "--", *CODE_PATHS).stdout.strip()),
        "duration_s": round(duration_s, 1),
        "env_steps": final.get("env_steps"),
        "finished": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    (tmp / COMPLETE).write_text(json.dumps(marker, indent=2) + "\n")
    shutil.rmtree(dest, ignore_errors=True)
    tmp.replace(dest)
    if not commit:
        return "stored"
    with _GIT:
        _git(repo, "add", "--", str(artefact_root))
        if _git(repo, "diff", "--cached", "--quiet", "--", str(artefact_root)).returncode == 0:
            return "stored, already committed"
        done = _git(repo, "commit", "--only", "-m", message, "--", str(artefact_root))
    return "committed" if done.returncode == 0 else f"stored, not committed: {(done.stderr or done.stdout).strip()}"


def experiment_parser(
    description: str, smoke_help: str, *, runs: Path, budget: int, eval_interval: int
) -> argparse.ArgumentParser:
    """The arguments every such script takes: --report, --parallel, --smoke, and the hidden ones of a child run."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--report", action="store_true", help="only summarise the committed runs")
    parser.add_argument("--parallel", type=int, default=2, help="runs at a time (default 2: one per core)")
    parser.add_argument("--smoke", action="store_true", help=smoke_help)
    parser.add_argument("--one", default="", help=argparse.SUPPRESS)  # a single run (JSON job), in a child process
    parser.add_argument("--runs", type=Path, default=runs, help=argparse.SUPPRESS)
    parser.add_argument("--budget", type=int, default=budget, help=argparse.SUPPRESS)
    parser.add_argument("--eval-interval", type=int, default=eval_interval, help=argparse.SUPPRESS)
    return parser


def child_command(script: str, job: dict[str, object], root: Path, budget: int, eval_interval: int) -> list[str]:
    """The command line that trains ``job`` in a child process of ``script`` (see `experiment_parser`)."""
    return [
        sys.executable,
        script,
        "--one",
        json.dumps(job),
        "--runs",
        str(root),
        "--budget",
        str(budget),
        "--eval-interval",
        str(eval_interval),
    ]


def run_child(command: Sequence[str], scratch: Path, *, cwd: Path) -> tuple[int, float]:
    """Run one training child process with its output appended to ``scratch/train.log``; (exit code, seconds)."""
    scratch.mkdir(parents=True, exist_ok=True)
    start = time.monotonic()
    with (scratch / "train.log").open("a") as log:
        code = subprocess.call(list(command), stdout=log, stderr=subprocess.STDOUT, cwd=cwd)
    return code, time.monotonic() - start


def train_and_store(
    script: str,
    job: dict[str, object],
    *,
    runs_root: Path,
    scratch: Path,
    dest: Path,
    repo: Path,
    artefact_root: Path,
    budget: int,
    eval_interval: int,
    commit: bool,
    label: str,
    done_file: str = "final_eval.json",
    files: Sequence[str] = COPIED,
) -> str:
    """One job of an experiment script, start to end: skipped if ``dest`` is complete, else trained by a child of
    ``script`` (runs under ``runs_root``) into ``scratch``, resuming there, then stored and committed once
    ``done_file`` exists; says what happened in one line."""
    if is_complete(dest):
        return f"{label}: already complete"
    code, seconds = run_child(child_command(script, job, runs_root, budget, eval_interval), scratch, cwd=repo)
    if code != 0 or not (scratch / done_file).exists():
        return f"{label}: exit {code}, see {scratch / 'train.log'}"
    stored = store_run(
        scratch,
        dest,
        repo=repo,
        artefact_root=artefact_root,
        duration_s=seconds,
        commit=commit,
        message=f"{Path(script).stem}: {label} done",
        files=files,
    )
    return f"{label}: {stored}"


def run_jobs(jobs: Sequence[Job], run_one: Callable[[Job], str], parallel: int) -> None:
    """Run ``run_one`` over the jobs, ``parallel`` at a time in the given order, printing each result line."""
    with ThreadPoolExecutor(parallel) as pool:
        for line in pool.map(run_one, jobs):
            print(line, flush=True)
