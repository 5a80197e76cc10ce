"""A frozen copy of the project's Python packages for the runs of one sweep.

A sweep runs for hours while the working tree may change under it (a checkout, an edit). Each run would otherwise
import whatever code is on disk when it starts, and one table would mix trainer versions. ``freeze_code`` copies the
packages into ``<out>/code/<digest>/`` once; the jobs run with that folder first on ``PYTHONPATH`` and as their working
directory, and every completion marker records the digest, so the results page can say which code produced a run.

numba's compiled simulator kernels (``__pycache__/*.nbi`` index and ``*.nbc`` data, written by ``njit(cache=True)``
beside the sources) are copied too, unhashed: the copy of a source file keeps its mtime, and numba takes a cached
kernel only when its index records that source's mtime and size and the machine's CPU, else it compiles again. So
the runs of a sweep load the kernels the checkout already compiled instead of each compiling them (5-10 s of CPU
per run on this machine, and more when two runs compile at once).
"""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

from lab.artefacts import git

__all__ = ["PACKAGES", "CodeSnapshot", "code_digest", "freeze_code", "git_state"]

PACKAGES: tuple[str, ...] = ("stsr_train", "sim_node", "stsr_ros", "lab")
"""Top-level packages of the project that a run may import (the lab too: each job's worker process is lab code)."""

_SUFFIXES = (".py", ".json", ".typed")
_NUMBA_CACHE = (".nbi", ".nbc")


@dataclass(frozen=True)
class CodeSnapshot:
    """Where the frozen packages are and the digest of their contents."""

    path: Path
    digest: str


def _files(root: Path) -> list[Path]:
    found = []
    for package in PACKAGES:
        base = root / package
        if base.is_dir():
            found += [
                p for p in base.rglob("*") if p.is_file() and p.suffix in _SUFFIXES and "__pycache__" not in p.parts
            ]
    return sorted(found)


def _numba_cache(root: Path) -> list[Path]:
    """numba's kernel cache files of the packages (derived from the sources; copied with them, not hashed)."""
    return sorted(
        p
        for package in PACKAGES
        if (root / package).is_dir()
        for p in (root / package).rglob("__pycache__/*")
        if p.is_file() and p.suffix in _NUMBA_CACHE
    )


def code_digest(root: Path) -> str:
    """SHA-256 (first 12 hex digits) over the relative paths and bytes of the packages' source and data files."""
    h = hashlib.sha256()
    for path in _files(root):
        h.update(str(path.relative_to(root)).encode())
        h.update(b"\0")
        h.update(path.read_bytes())
        h.update(b"\0")
    return h.hexdigest()[:12]


def git_state(root: Path) -> dict[str, str]:
    """Commit and whether the packages (``PACKAGES``: what a snapshot freezes) differ from it; empty where git is
    not available."""
    try:
        head = git(["rev-parse", "HEAD"], root)
        status = git(["status", "--porcelain", "--", *PACKAGES], root)
    except (OSError, subprocess.SubprocessError):
        return {}
    if head.returncode != 0 or status.returncode != 0:
        return {}
    return {"git_commit": head.stdout.strip(), "git_dirty": "yes" if status.stdout.strip() else "no"}


def freeze_code(root: Path, out: Path) -> CodeSnapshot:
    """Copy the packages under ``root`` into ``out/code/<digest>`` (once per digest) and return the snapshot."""
    digest = code_digest(root)
    dest = out / "code" / digest
    if not (dest / "SNAPSHOT.json").is_file():
        tmp = out / "code" / f".{digest}.tmp"
        if tmp.exists():
            shutil.rmtree(tmp)
        for path in _files(root) + _numba_cache(root):
            target = tmp / path.relative_to(root)
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(path, target)  # copy2 keeps the mtime numba's index checks
        info = {"digest": digest, "frozen": time.strftime("%Y-%m-%dT%H:%M:%S"), "source": str(root), **git_state(root)}
        (tmp / "SNAPSHOT.json").write_text(json.dumps(info, indent=1) + "\n")
        if dest.exists():
            shutil.rmtree(dest)
        tmp.replace(dest)
    return CodeSnapshot(dest, digest)
