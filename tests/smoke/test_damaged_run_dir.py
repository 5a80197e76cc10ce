"""A damaged run directory gets a clear error from every CLI that reads it, never a traceback, and no file is lost.

Each case damages one file of a finished tiny run the way a full disk, a killed copy or a hand edit would (truncated
JSON, a JSON of the wrong shape, a truncated weights file, a garbled log) and runs `eval`, `export`, `represent` and
a resume: each exits 2 with a message naming the file, and the damaged file is left as it was (issue 30).
"""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path

import pytest

from stsr_train.cli import main
from tests.helpers.cli import run_stsr_train
from tests.helpers.tiny_run import TINY_1S1Z

pytestmark = pytest.mark.smoke

TINY = [*TINY_1S1Z, "--budget-steps", "400"]


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    run = tmp_path_factory.mktemp("damaged") / "run"
    done = run_stsr_train("train", *TINY, "--run-dir", str(run))
    assert done.returncode == 0, done.stderr[-3000:]
    return run


def _step_dir(run: Path) -> Path:
    return next(p for p in sorted((run / "checkpoints").glob("step_*")) if p.is_dir())


def _write(relative: str, text: str) -> Callable[[Path], Path]:
    def damage(run: Path) -> Path:
        path = run / relative
        path.write_text(text)
        return path

    return damage


def _in_step(name: str, text: str | None = None, truncate: int | None = None) -> Callable[[Path], Path]:
    def damage(run: Path) -> Path:
        path = _step_dir(run) / name
        if truncate is not None:
            path.write_bytes(path.read_bytes()[:truncate])
        else:
            path.write_text(text or "")
        return path

    return damage


DAMAGE = {
    "config.json truncated": (_write("config.json", '{"scenario": "1s1'), "is damaged"),
    "config.json a list": (_write("config.json", "[1, 2]"), "not a JSON object"),
    "spec.json truncated": (_write("spec.json", "{"), "is damaged"),
    "spec.json a list": (_write("spec.json", "[]"), "does not describe a team"),
    "latest.json garbled": (_write("checkpoints/latest.json", "x"), "is damaged"),
    "latest.json without dir": (_write("checkpoints/latest.json", '{"step": 1}'), "has no field 'dir'"),
    "state.json empty object": (_in_step("state.json", "{}"), "has no field"),
    "weights truncated": (_in_step("weights.safetensors", truncate=100), "cannot be read"),
}
COMMANDS = {
    "eval": lambda run, tmp: ["eval", str(run), "--episodes", "2"],
    "export": lambda run, tmp: ["export", str(run), "--out", str(tmp / "export")],
    "represent": lambda run, tmp: ["represent", str(run), "--out", str(tmp / "r.png")],
}


@pytest.mark.parametrize("command", sorted(COMMANDS))
@pytest.mark.parametrize("case", sorted(DAMAGE))
def test_a_damaged_file_is_named_not_a_traceback(
    finished_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], case: str, command: str
) -> None:
    run = tmp_path / "run"
    shutil.copytree(finished_run, run)
    damage, says = DAMAGE[case]
    damaged = damage(run)
    before = damaged.read_bytes()
    code = main(COMMANDS[command](run, tmp_path))
    err = capsys.readouterr().err
    assert code == 2, err[-2000:]
    assert "Traceback" not in err
    assert says in err, err[-2000:]
    assert damaged.name in err, err[-2000:]
    assert damaged.read_bytes() == before, "the damaged file was changed"


@pytest.mark.parametrize(
    "damage",
    [
        ("eval.csv", "garbage\n1,2\n", "has a row without a readable env_step"),
        ("metrics.csv", "env_step,x\nnot-a-step,1\n", "has a row without a readable env_step"),
        ("config.json", "{", "is damaged"),
        ("checkpoints/latest.json", "x", "is damaged"),
    ],
)
def test_a_resume_refuses_a_damaged_run_and_keeps_its_files(
    finished_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], damage: tuple[str, str, str]
) -> None:
    relative, text, says = damage
    run = tmp_path / "run"
    shutil.copytree(finished_run, run)
    (run / relative).write_text(text)
    kept = {p: p.read_bytes() for p in run.rglob("*") if p.is_file()}
    tiny = [a if a != "400" else "800" for a in TINY]
    code = main(["train", *tiny, "--run-dir", str(run)])
    err = capsys.readouterr().err
    assert code == 2, err[-2000:]
    assert "Traceback" not in err
    assert says in err, err[-2000:]
    assert {p: p.read_bytes() for p in run.rglob("*") if p.is_file()} == kept, "a resume refused changed the run"
