"""Aggregation over seeds and the generated results page, on synthetic run folders."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from lab.aggregate import Summary, collect, curve_band, read_curve, summarise
from lab.artefacts import COMPLETE_MARKER
from lab.grid import CompareError, expand_jobs, grid_from_json
from lab.results_page import write_results_page
from lab.verdict import beats, verdict


def _metrics(run_dir: Path, rows: list[tuple[int, float | None, float | None]]) -> None:
    run_dir.mkdir(parents=True, exist_ok=True)
    lines = ["env_step,episodes,test_win_rate,test_return"]
    for step, win, ret in rows:
        lines.append(f"{step},0.5,{'' if win is None else win},{'' if ret is None else ret}")
    (run_dir / "eval.csv").write_text("\n".join(lines) + "\n")
    (run_dir / COMPLETE_MARKER).write_text(json.dumps({"duration_s": 60.0}))


def test_read_curve_keeps_evaluation_rows_only(tmp_path: Path) -> None:
    _metrics(tmp_path, [(100, None, None), (200, 0.25, 3.0), (300, None, None), (400, 0.5, 4.0)])
    curve = read_curve(tmp_path)
    assert curve.steps.tolist() == [200, 400]
    assert curve.at_budget("win_rate", 400) == 0.5
    assert curve.at_budget("win_rate", 390) == 0.5  # the evaluation of the rollout that crossed the budget
    assert curve.at_budget("win_rate", 200) == 0.25
    assert curve.at_budget("win_rate", 150) == 0.25  # not an earlier, unevaluated point
    assert curve.at_budget("return", 10_000) == 4.0  # cut short: the last evaluation there is


def test_read_curve_names_missing_columns(tmp_path: Path) -> None:
    (tmp_path / "eval.csv").write_text("step,win\n1,0\n")
    with pytest.raises(CompareError, match=r"lacks column\(s\) \['env_step', 'test_return', 'test_win_rate'\]"):
        read_curve(tmp_path)


def test_summarise_is_median_and_iqr() -> None:
    s = summarise([0.0, 0.5, 1.0, 0.25])
    assert (s.median, s.q25, s.q75, s.n) == (0.375, 0.1875, 0.625, 4)
    assert summarise([]).n == 0
    assert s.fmt(percent=True) == "38 [19, 62]"


def test_curve_band_ends_on_the_final_evaluation_past_the_budget(tmp_path: Path) -> None:
    _metrics(tmp_path, [(0, 0.0, 0.0), (80, 0.5, 1.0), (104, 0.25, 2.0)])  # budget 100, final evaluation at 104
    band = curve_band([read_curve(tmp_path)], "win_rate", 100, points=5)
    assert band["median"].tolist() == pytest.approx([0.0, 0.0, 0.0, 0.5, 0.25])


def test_curve_band_holds_the_latest_evaluation(tmp_path: Path) -> None:
    for i, wins in enumerate(([0.0, 0.2], [0.2, 0.4], [0.4, 0.6])):
        _metrics(tmp_path / str(i), [(50, wins[0], 0.0), (100, wins[1], 0.0)])
    curves = [read_curve(tmp_path / str(i)) for i in range(3)]
    band = curve_band(curves, "win_rate", 100, points=4)
    assert band["steps"].tolist() == [25.0, 50.0, 75.0, 100.0]
    assert np.isnan(band["median"][0])  # before the first evaluation
    assert band["median"][1:].tolist() == pytest.approx([0.2, 0.2, 0.4])


@pytest.mark.parametrize(
    ("stsr", "other", "word"),
    [
        (Summary(0.9, 0.8, 0.95, 3), Summary(0.5, 0.4, 0.6, 3), "wins"),
        (Summary(0.3, 0.2, 0.35, 3), Summary(0.5, 0.4, 0.6, 3), "loses"),
        (Summary(0.55, 0.45, 0.7, 3), Summary(0.5, 0.4, 0.6, 3), "ties (IQRs overlap; median ahead of qmix)"),
    ],
)
def test_verdict_rule(stsr: Summary, other: Summary, word: str) -> None:
    assert verdict(stsr, {"qmix": other, "vdn": Summary(0.1, 0.0, 0.2, 3)}).startswith(word)


def test_the_table_verdict_and_the_claims_use_one_pairwise_rule() -> None:
    """``wins`` / ``loses`` against the best line are ``beats`` either way, and ``beats`` is the rule paper_2m's
    campaign.json declares: median higher and IQR entirely above (the second implies the first)."""
    rng = np.random.default_rng(0)

    def summary() -> Summary:
        q25, median, q75 = sorted(float(v) for v in rng.integers(0, 6, 3) / 5)
        return Summary(median, q25, q75, 3)

    for _ in range(2000):
        a, b = summary(), summary()
        word = verdict(a, {"b": b}).split(" ", 1)[0]
        assert (word == "wins") == beats(a, b)
        assert (word == "loses") == beats(b, a)
        assert beats(a, b) == (a.median > b.median and a.q25 > b.q75)


def test_results_page_from_a_grid_folder(tmp_path: Path) -> None:
    grid = grid_from_json(
        {
            "name": "t",
            "seeds": [0, 1, 2],
            "scenarios": {
                "3s5z_vs_3s6z": {"budget_steps": 100, "composition": "heterogeneous", "why": "fits"},
                "swc": {
                    "budget_steps": 100,
                    "composition": "heterogeneous",
                    "env": "mpe2.simple_world_comm_v3:parallel_env",
                    "metric": "return",
                },
            },
            "sections": [{"name": "main", "scenarios": ["3s5z_vs_3s6z", "swc"], "variants": ["stsr", "qmix"]}],
            "transfer": {
                "source_scenario": "3s5z_vs_3s6z",
                "source_variant": "stsr",
                "targets": ["4s5z_vs_4s6z"],
                "episodes": 8,
            },
            "notes": ["paper scale would be 2M steps"],
        }
    )
    out = tmp_path / "out"
    jobs = expand_jobs(grid, out)
    wins = {"stsr": [0.8, 0.9, 1.0], "qmix": [0.1, 0.2, 0.3]}
    for job in jobs:
        if job.kind == "train" and job.run is not None:
            if job.run.run_id == "swc/qmix/seed2":
                continue  # this one "did not run"
            w = wins[job.run.variant.name][job.run.seed]
            _metrics(job.directory, [(50, w / 2, -10.0), (100, w, -5.0 + job.run.seed)])
        elif job.kind == "transfer":
            job.directory.mkdir(parents=True)
            job.outputs[0].write_text(json.dumps({"win_rate": 0.5, "mean_return": 1.5, "episodes": 8}))
            job.marker_path.write_text(json.dumps({"duration_s": 2.0}))
    (out / "grid_status.json").write_text(
        json.dumps({"results": {"train:swc/qmix/seed2": {"status": "failed", "message": "exited with code 1"}}})
    )
    results = collect(grid, out, jobs)
    page = write_results_page(
        [(results, jobs)], tmp_path / "docs" / "RESULTS.md", ["python -m stsr_train compare --grid g.json"]
    )
    text = page.read_text()
    assert "python -m stsr_train compare --grid g.json" in text
    assert "| 3s5z_vs_3s6z (win %) | 90 [85, 95] n=3 | 20 [15, 25] n=3 |" in text
    assert "| swc (return) | -4.00 [-4.50, -3.50] n=3 | -4.50 [-4.75, -4.25] n=2 |" in text
    assert "**3s5z_vs_3s6z**: stsr win rate: wins (IQR above the best baseline, qmix); return: ties" in text
    assert "| 4s5z_vs_4s6z | 50 [50, 50] | 1.50 [1.50, 1.50] | 3 |" in text
    assert "`train:swc/qmix/seed2`: exited with code 1" in text
    assert "paper scale would be 2M steps" in text
    assert (tmp_path / "docs" / "results" / "t_main.png").stat().st_size > 1000
    assert (
        "3s5z_vs_3s6z/stsr/seed0,3s5z_vs_3s6z,stsr,0,100,100,0.8000,-5.0000,60.0"
        in (tmp_path / "docs" / "results" / "t_runs.csv").read_text()
    )
