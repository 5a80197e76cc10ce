"""The compact artefacts of finished jobs, kept in git: which files, the completion marker, storing, committing.

A job trains (or evaluates) in a scratch directory under ``runs/`` (git-ignored: checkpoints, replay, full logs).
When it has finished, `store` copies what the results need into its artefact folder, e.g. for a campaign run::

    experiments/campaigns/<name>/runs/<scenario>/<variant>/seed<k>/
        config.json  eval.csv  final_eval.json  metrics_summary.csv  COMPLETE.json

``COMPLETE.json`` comes last and says the folder is whole, so a fresh clone sees what is done from the committed files
alone. `commit` commits one folder and nothing else. Campaigns and the experiment scripts both store and commit
through this module (the runner, ``lab.execution``, calls it).
"""

from __future__ import annotations

import csv
import json
import shutil
import subprocess
import threading
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from lab.errors import CompareError
from stsr_train.running.run_logs import TRAIN_COLUMNS

__all__ = [
    "COMPLETE_MARKER",
    "GIT_TIMEOUT_S",
    "METRICS_SUMMARY",
    "SUMMARY_ROWS",
    "TRAIN_ARTEFACTS",
    "commit",
    "git",
    "is_complete",
    "one_line",
    "store",
    "summarise_metrics",
]

COMPLETE_MARKER = "COMPLETE.json"
"""Written into a job's directory once its task exited 0 and its outputs exist; a marked job is never rerun. An
artefact folder gets one too, last, once the artefacts are stored there."""
TRAIN_ARTEFACTS = ("config.json", "eval.csv", "final_eval.json")
"""Files of a training run's directory kept as they are."""
METRICS_SUMMARY = "metrics_summary.csv"
"""The run's metrics.csv (``TRAIN_COLUMNS``, the trainer's own list) at most ``SUMMARY_ROWS`` rows: a few kB."""
SUMMARY_ROWS = 50
GIT_TIMEOUT_S = 120.0
"""Every git call of the lab: long enough for a commit on a slow shared disk, short enough not to hang a sweep."""
_GIT_LOCK = threading.Lock()  # two workers finish at about the same time; git allows one index writer


def git(args: Sequence[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, timeout=GIT_TIMEOUT_S, check=False)


def is_complete(folder: Path) -> bool:
    return (folder / COMPLETE_MARKER).is_file()


def summarise_metrics(metrics_csv: Path, dest: Path, rows: int = SUMMARY_ROWS) -> None:
    """Keep the trainer's columns (``TRAIN_COLUMNS``, those the file has: an older run logged fewer) and ``rows``
    evenly spaced rows of ``metrics_csv`` (the first and last included)."""
    with metrics_csv.open(newline="") as f:
        table = list(csv.DictReader(f))
    columns = [c for c in TRAIN_COLUMNS if table and c in table[0]]
    if len(table) > rows:
        picks = sorted({round(i * (len(table) - 1) / (rows - 1)) for i in range(rows)})
        table = [table[i] for i in picks]
    with dest.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=columns, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(table)


def store(scratch: Path, dest: Path, files: Sequence[str], marker: Mapping[str, Any]) -> Path:
    """Copy ``files`` (paths relative to ``scratch``) and, when the run logged one, a summary of its metrics.csv into
    ``dest``, then ``COMPLETE.json`` holding ``marker``; return ``dest``.

    The folder is filled under a temporary name and then renamed, so it is never half-written. A folder that holds a
    file this function does not write (a note staged there by hand) is refused with the files named, never deleted.
    """
    written = {*files, METRICS_SUMMARY, COMPLETE_MARKER}
    if dest.is_dir():
        foreign = sorted(str(p.relative_to(dest)) for p in dest.rglob("*") if p.is_file())
        foreign = [name for name in foreign if name not in written]
        if foreign:
            raise CompareError(
                f"artefact folder {str(dest)!r} holds {foreign!r}, which the lab did not write; storing the run "
                "would replace the folder and delete them. Move them out of the folder (it holds only what a "
                "finished job stores), then run again"
            )
    tmp = dest.with_name(f".{dest.name}.tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    for name in files:
        (tmp / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(scratch / name, tmp / name)
    metrics = scratch / "metrics.csv"
    if metrics.is_file():
        summarise_metrics(metrics, tmp / METRICS_SUMMARY)
    (tmp / COMPLETE_MARKER).write_text(json.dumps(dict(marker), indent=2) + "\n")
    if dest.exists():
        shutil.rmtree(dest)
    tmp.replace(dest)
    return dest


def one_line(message: str, what: str) -> str:
    """A commit subject made from names a grid chose: one line, or an error naming it (a newline would let a name
    add trailer lines, such as ``Signed-off-by:``, to the commit)."""
    if not message or any(c in message for c in "\r\n\x00") or not message.isprintable():
        raise CompareError(
            f"{what} {message!r} is not one printable line; names that go into a commit message cannot hold line "
            "breaks or control characters. Rename it"
        )
    return message


def commit(folder: Path, message: str) -> str:
    """``git add`` the folder and commit only that folder (``git commit --only``: other staged or modified files stay
    as they are); what happened, in words. Never raises for a git failure: the artefacts are on disk, and the next
    commit (or a person) can still add them."""
    subject = one_line(message, "commit message")
    with _GIT_LOCK:
        added = git(["add", "--", str(folder)], folder.parent)
        if added.returncode != 0:
            return f"not committed: git add failed: {added.stderr.strip()}"
        if git(["diff", "--cached", "--quiet", "--", str(folder)], folder.parent).returncode == 0:
            return "already committed"
        done = git(["commit", "--only", "-m", subject, "--", str(folder)], folder.parent)
    if done.returncode != 0:
        return f"not committed: git commit failed: {(done.stderr or done.stdout).strip()}"
    return f"committed: {subject}"
