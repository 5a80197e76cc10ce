"""Frozen code: a sweep's jobs import the copy taken at grid start, not later edits of the working tree."""

from __future__ import annotations

import json
from pathlib import Path

from lab.code_snapshot import code_digest, freeze_code
from lab.execution import execute_job
from lab.grid import Job
from lab.tasks import Task


def _tree(root: Path, value: int) -> None:
    package = root / "stsr_train"
    package.mkdir(parents=True, exist_ok=True)
    (package / "__init__.py").write_text("")
    (package / "marker.py").write_text(f"VALUE = {value}\n")


def test_jobs_import_the_frozen_copy(tmp_path: Path) -> None:
    root, out = tmp_path / "repo", tmp_path / "out"
    _tree(root, 1)
    snapshot = freeze_code(root, out)
    _tree(root, 2)  # an edit after the grid started
    assert code_digest(root) != snapshot.digest
    job_dir = out / "job"
    code = (
        f"import pathlib, stsr_train.marker as m; pathlib.Path({str(job_dir / 'value.txt')!r}).write_text(str(m.VALUE))"
    )
    job = Job("j", "train", Task("tests.helpers.fake_jobs:python", {"code": code}), job_dir, (job_dir / "value.txt",))
    assert execute_job(job, code=snapshot).status == "done"
    assert (job_dir / "value.txt").read_text() == "1"
    assert json.loads(job.marker_path.read_text())["code"] == snapshot.digest


def test_freezing_twice_reuses_the_snapshot(tmp_path: Path) -> None:
    root, out = tmp_path / "repo", tmp_path / "out"
    _tree(root, 1)
    first = freeze_code(root, out)
    second = freeze_code(root, out)
    assert first == second
    assert (first.path / "stsr_train" / "marker.py").read_text() == "VALUE = 1\n"
    assert json.loads((first.path / "SNAPSHOT.json").read_text())["digest"] == first.digest


def test_a_snapshot_takes_numbas_compiled_kernels_along_unhashed(tmp_path: Path) -> None:
    """The runs of a sweep load the kernels the checkout compiled (numba checks each against its source's mtime)."""
    root, out = tmp_path / "repo", tmp_path / "out"
    _tree(root, 1)
    digest = code_digest(root)
    cache = root / "stsr_train" / "__pycache__"
    cache.mkdir()
    (cache / "marker.step-3.py311.nbi").write_bytes(b"index")
    (cache / "marker.step-3.py311.1.nbc").write_bytes(b"kernel")
    (cache / "marker.cpython-311.pyc").write_bytes(b"bytecode")
    assert code_digest(root) == digest, "compiled caches are derived: they do not change the code's digest"
    snapshot = freeze_code(root, out)
    frozen = snapshot.path / "stsr_train"
    assert (frozen / "__pycache__" / "marker.step-3.py311.nbi").read_bytes() == b"index"
    assert (frozen / "__pycache__" / "marker.step-3.py311.1.nbc").read_bytes() == b"kernel"
    assert not (frozen / "__pycache__" / "marker.cpython-311.pyc").exists()
    assert (frozen / "marker.py").stat().st_mtime == (root / "stsr_train" / "marker.py").stat().st_mtime
