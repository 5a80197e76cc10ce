"""The real `python -m sim_node` CLI on tiny budgets."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import imageio.v3 as iio
import pytest

pytestmark = pytest.mark.smoke


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "sim_node", *args], capture_output=True, text=True, timeout=300, check=False
    )


def test_render_writes_an_animated_gif(tmp_path: Path) -> None:
    out = tmp_path / "episode.gif"
    done = _run("render", "--scenario", "MMM2", "--out", str(out), "--policy", "random", "--max-steps", "5")
    assert done.returncode == 0, done.stderr
    frames = iio.imread(out)
    assert frames.shape[0] == 6
    assert frames.shape[-1] == 3
    assert len({frames[i].tobytes() for i in range(6)}) > 1  # units move, the frames differ


def test_calibrate_writes_the_table(tmp_path: Path) -> None:
    out = tmp_path / "CALIBRATION.md"
    done = _run("calibrate", "--episodes", "8", "--scenarios", "1s1z_vs_1z", "--out", str(out))
    assert done.returncode == 0, done.stderr
    text = out.read_text()
    assert "python -m sim_node calibrate --episodes 8 --scenarios 1s1z_vs_1z" in text
    assert "| 1s1z_vs_1z | 1 stalker + 1 zealot vs 1 zealot | 60 |" in text


def test_unknown_scenario_is_a_clean_error(tmp_path: Path) -> None:
    done = _run("render", "--scenario", "nope", "--out", str(tmp_path / "x.gif"))
    assert done.returncode == 2
    assert "unknown scenario 'nope'; available scenarios are" in done.stderr
