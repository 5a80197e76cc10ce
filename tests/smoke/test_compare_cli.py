"""The real `python -m stsr_train compare` on a tiny grid: trains, skips complete runs on rerun, writes the page."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.smoke

REPO = Path(__file__).resolve().parents[2]
TINY = ["--scenarios", "1s1z_vs_1z", "--budget-steps", "1500", "--eval-interval-steps", "750", "--eval-episodes", "4"]


def _compare(*args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "stsr_train", "compare", *args, "--report-every", "1"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )


def test_compare_trains_skips_and_reports(tmp_path: Path) -> None:
    out = tmp_path / "grid"
    page = tmp_path / "RESULTS.md"
    args = [*TINY, "--methods", "stsr", "qmix", "--seeds", "0", "1", "--out", str(out), "--workers", "2"]
    first = _compare(*args, "--report", str(page))
    assert first.returncode == 0, first.stderr
    assert "4/4 done (0 already complete)" in first.stderr
    for variant in ("stsr", "qmix"):
        for seed in (0, 1):
            run = out / "runs" / "1s1z_vs_1z" / variant / f"seed{seed}"
            assert (run / "COMPLETE.json").is_file()
            assert (run / "compare.log").read_text().count("=== ") == 1
    text = page.read_text()
    assert "| 1s1z_vs_1z (win %) |" in text
    assert "python -m stsr_train compare --scenarios 1s1z_vs_1z" in text

    second = _compare(*args)
    assert second.returncode == 0, second.stderr
    assert "4/4 done (4 already complete)" in second.stderr


def test_compare_reports_a_failed_run_and_finishes_the_rest(tmp_path: Path) -> None:
    out = tmp_path / "grid"
    # a scenario that does not exist fails at start-up; the good run must still complete
    result = _compare(
        "--scenarios",
        "1s1z_vs_1z",
        "no_such_scenario",
        "--budget-steps",
        "1500",
        "--eval-episodes",
        "4",
        "--methods",
        "qmix",
        "--seeds",
        "0",
        "--out",
        str(out),
        "--workers",
        "2",
    )
    assert result.returncode == 1
    assert "FAILED train:no_such_scenario/qmix/seed0" in result.stderr
    assert "no_such_scenario" in result.stderr.split("FAILED", 1)[1]  # the tail of its log names the bad value
    assert (out / "runs" / "1s1z_vs_1z" / "qmix" / "seed0" / "COMPLETE.json").is_file()


def test_compare_on_local_ray(tmp_path: Path) -> None:
    pytest.importorskip("ray")
    out = tmp_path / "grid"
    # The frozen code copy is a new path, so numba compiles the simulator's kernels again in each run (~1 min of CPU):
    # on a machine shared with other jobs that alone took 200 s, hence the longer bound.
    ray_args = ["--methods", "vdn", "--seeds", "0", "1", "--out", str(out), "--ray", "local", "--workers", "2"]
    result = _compare(*TINY, *ray_args, timeout=900)
    assert result.returncode == 0, result.stderr
    assert "2/2 done" in result.stderr
    assert (out / "runs" / "1s1z_vs_1z" / "vdn" / "seed1" / "COMPLETE.json").is_file()
