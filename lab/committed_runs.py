"""Experiment scripts whose finished runs keep their compact artefacts in git, so that they continue on any clone.

A script (experiments/scale_invariance.py, experiments/mpe2_stability.py) declares its runs as `script_job` values:
one of the script's own functions that trains a run in process (``path/to/script.py:name`` with JSON keyword
arguments, see ``lab.tasks``), the scratch directory under ``runs/`` it trains in (git-ignored: checkpoints, replay,
full logs; an interrupted run resumes there from its checkpoint on the same machine) and its artefact folder beside
the script. `run_script_jobs` runs them with the lab's one runner (``lab.execution.run_jobs``, the one grids and
campaigns use): each job in its own worker process; when it finishes its artefacts are stored (``lab.artefacts``:
config.json, eval.csv, final_eval.json, the script's job description, a metrics summary, COMPLETE.json last) and the
artefact root is committed. A job whose COMPLETE.json is committed is done on every clone; a run cut off on another
machine is trained again.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Protocol, TextIO

from lab.artefacts import COMPLETE_MARKER, TRAIN_ARTEFACTS, commit, is_complete
from lab.execution import LocalBackend, run_jobs
from lab.grid import Job
from lab.tasks import Task

__all__ = [
    "COMPLETE",
    "COPIED",
    "ScriptRun",
    "experiment_parser",
    "is_complete",
    "run_script_jobs",
    "script_job",
    "training_jobs",
]

COPIED = (*TRAIN_ARTEFACTS, "experiment.json")
"""Files of a finished run's scratch directory kept as they are (experiment.json: the script's job description)."""
COMPLETE = COMPLETE_MARKER


def experiment_parser(description: str, smoke_help: str) -> argparse.ArgumentParser:
    """The arguments every such script takes: --report, --parallel, --smoke."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--report", action="store_true", help="only summarise the committed runs")
    parser.add_argument("--parallel", type=int, default=2, help="runs at a time (default 2: one per core)")
    parser.add_argument("--smoke", action="store_true", help=smoke_help)
    return parser


def script_job(
    script: str | Path,
    function: str,
    kwargs: Mapping[str, Any],
    *,
    label: str,
    scratch: Path,
    dest: Path,
    files: Sequence[str] = COPIED,
    done_file: str = "final_eval.json",
) -> Job:
    """One run of an experiment script: ``script``'s ``function(**kwargs)`` trains it into ``scratch`` (resuming
    there) and writes ``done_file`` last; ``files`` of it are stored in ``dest`` once it has."""
    return Job(
        job_id=label,
        kind="train",
        task=Task(f"{Path(script).resolve()}:{function}", dict(kwargs)),
        directory=scratch,
        outputs=(scratch / done_file,),
        keep=tuple(files),
        artefact_dir=dest,
        resume_interrupted=True,
    )


class ScriptRun(Protocol):
    """A script's description of one run: a dataclass that knows its folder under a root."""

    def run_dir(self, root: Path) -> Path: ...


def training_jobs(
    script: str | Path,
    runs: Sequence[ScriptRun],
    *,
    root: Path,
    artefacts: Path,
    budget: int,
    eval_interval: int,
    files: Sequence[str] = COPIED,
    done_file: str = "final_eval.json",
) -> list[Job]:
    """Each run as a `script_job` of the script's ``train_task(job, root, budget, eval_interval)`` (``job``: the run
    as a dict), training under ``root`` and stored at the same relative folder under ``artefacts``."""
    return [
        script_job(
            script,
            "train_task",
            {"job": dataclasses.asdict(run), "root": str(root), "budget": budget, "eval_interval": eval_interval},  # type: ignore[call-overload]
            label=str(run.run_dir(root).relative_to(root)),
            scratch=run.run_dir(root),
            dest=run.run_dir(artefacts),
            files=files,
            done_file=done_file,
        )
        for run in runs
    ]


def run_script_jobs(
    jobs: Sequence[Job], parallel: int, *, script: str | Path, commit_root: Path | None, stream: TextIO | None = None
) -> int:
    """Run the jobs not complete yet, ``parallel`` at a time in the given order, on the working tree's code; after
    each one, commit ``commit_root`` (a folder whose commit failed earlier goes in with the next) unless it is
    ``None``. Returns the number of jobs that failed."""
    out = stream if stream is not None else sys.stderr

    def committed(job: Job) -> None:
        if commit_root is not None:
            print(f"{job.job_id}: {commit(commit_root, f'{Path(script).stem}: {job.job_id} done')}", file=out)

    progress = run_jobs(jobs, LocalBackend(parallel), stream=out, on_done=committed)
    counts = progress.counts()
    return counts["failed"] + counts["skipped"]
