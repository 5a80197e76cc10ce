"""The paper's claims judged from synthetic run folders, and the time-to-threshold and wall-clock aggregates."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from lab.aggregate import (
    GridResults,
    collect,
    reach_summary,
    read_curve,
    stability,
    time_band,
)
from lab.artefacts import COMPLETE_MARKER
from lab.claims import judge_claim
from lab.grid import ClaimSpec, CompareError, expand_jobs, grid_from_json
from lab.results_page import write_results_page

Rows = list[tuple[int, float, float]]  # (env step, wall seconds, test win rate)


def _eval_csv(run_dir: Path, rows: Rows) -> None:
    run_dir.mkdir(parents=True, exist_ok=True)
    lines = ["env_step,episodes,wall_s,test_win_rate,test_return"]
    lines += [f"{step},1,{wall},{win},{10 * win}" for step, wall, win in rows]
    (run_dir / "eval.csv").write_text("\n".join(lines) + "\n")
    marker = {"duration_s": rows[-1][1], "code": "abc", "git_commit": "1234567890abcdef", "git_dirty": "no"}
    (run_dir / COMPLETE_MARKER).write_text(json.dumps(marker))


def _grid(claims: list[dict[str, Any]]) -> dict[str, Any]:
    return {
        "name": "c",
        "seeds": [0, 1, 2],
        "scenarios": {"MMM2": {"budget_steps": 400, "composition": "heterogeneous"}},
        "sections": [
            {"name": "main", "scenarios": ["MMM2"], "variants": ["stsr", "qmix", "vdn"]},
            {"name": "ablation", "budget_steps": 200, "scenarios": ["MMM2"], "variants": ["stsr", "stsr-no-re"]},
        ],
        "transfer": {"source_scenario": "MMM2", "source_variant": "stsr", "targets": ["MMM2", "big"], "episodes": 4},
        "represent": {"scenario": "MMM2", "variant": "stsr", "seeds": [0, 1, 2]},
        "claims": claims,
    }


def _results(tmp_path: Path, grid_obj: dict[str, Any], curves: dict[str, list[Rows]]) -> GridResults:
    """Write each (variant -> one Rows per seed) as finished runs; a variant not named did not run."""
    grid = grid_from_json(grid_obj)
    out = tmp_path / "out"
    jobs = expand_jobs(grid, out)
    for job in jobs:
        if job.kind == "train" and job.run is not None and job.run.variant.name in curves:
            _eval_csv(job.directory, curves[job.run.variant.name][job.run.seed])
    return collect(grid, out, jobs)


def _flat(win: float, budget: int = 400) -> Rows:
    return [(100, 10.0, win / 2), (budget, 40.0, win)]


def _claim(test: str, **fields: Any) -> dict[str, Any]:
    return {"id": f"c-{test}", "paper": "the paper says so", "test": test, **fields}


BEATS = _claim("beats", section="main", scenario="MMM2", variant="stsr", against=["qmix"])


@pytest.mark.parametrize(
    ("stsr", "qmix", "status"),
    [
        ([0.8, 0.9, 1.0], [0.1, 0.2, 0.3], "reproduced"),
        ([0.1, 0.2, 0.3], [0.8, 0.9, 1.0], "not reproduced"),
        ([0.5, 0.7, 0.9], [0.4, 0.6, 0.8], "undecided"),
    ],
)
def test_beats_follows_the_iqr_rule(tmp_path: Path, stsr: list[float], qmix: list[float], status: str) -> None:
    results = _results(tmp_path, _grid([BEATS]), {"stsr": [_flat(w) for w in stsr], "qmix": [_flat(w) for w in qmix]})
    verdict = judge_claim(results, results.grid.claims[0])
    assert verdict.status == status
    assert verdict.evidence.startswith("test win rate at 400: stsr ")


def test_a_claim_with_runs_missing_is_not_tested_yet_and_shows_the_numbers_so_far(tmp_path: Path) -> None:
    results = _results(tmp_path, _grid([BEATS]), {"stsr": [_flat(0.9)] * 3})
    verdict = judge_claim(results, results.grid.claims[0])
    assert verdict.status == "not tested yet"
    assert verdict.evidence.startswith("3 of 6 runs finished; so far: test win rate at 400: stsr 90 [90, 90] %")
    assert "qmix not run" in verdict.evidence


def test_worst_needs_every_other_line_to_beat_it(tmp_path: Path) -> None:
    claim = _claim("worst", section="main", scenario="MMM2", variant="vdn", against=["stsr", "qmix"])
    low, high = [_flat(w) for w in (0.0, 0.05, 0.1)], [_flat(w) for w in (0.8, 0.9, 1.0)]
    results = _results(tmp_path / "a", _grid([claim]), {"stsr": high, "qmix": high, "vdn": low})
    assert judge_claim(results, results.grid.claims[0]).status == "reproduced"
    results = _results(tmp_path / "b", _grid([claim]), {"stsr": high, "qmix": low, "vdn": low})
    assert judge_claim(results, results.grid.claims[0]).status == "undecided"
    results = _results(tmp_path / "c", _grid([claim]), {"stsr": high, "qmix": low, "vdn": high})
    assert judge_claim(results, results.grid.claims[0]).status == "not reproduced"


def _rising(reach_at: int | None, budget: int = 400) -> Rows:
    """0 % until ``reach_at`` (never, if None), 100 % from there; one evaluation every 50 steps, 1 s per step."""
    return [(s, float(s), 1.0 if reach_at is not None and s >= reach_at else 0.0) for s in range(50, budget + 1, 50)]


def test_faster_compares_steps_to_the_threshold_and_counts_a_miss_as_the_budget(tmp_path: Path) -> None:
    claim = _claim("faster", section="main", scenario="MMM2", variant="stsr", against=["qmix"], threshold=0.8)
    fast, slow = [_rising(s) for s in (100, 100, 150)], [_rising(s) for s in (300, None, None)]
    results = _results(tmp_path / "a", _grid([claim]), {"stsr": fast, "qmix": slow})
    verdict = judge_claim(results, results.grid.claims[0])
    assert verdict.status == "reproduced"
    assert "stsr 100 [100, 125] (3/3 reached); qmix 400 [350, 400] (1/3 reached)" in verdict.evidence
    never = [_rising(None)] * 3
    results = _results(tmp_path / "b", _grid([claim]), {"stsr": never, "qmix": never})
    assert judge_claim(results, results.grid.claims[0]).status == "undecided"  # both missed: equal lower bounds
    results = _results(tmp_path / "c", _grid([claim]), {"stsr": slow, "qmix": fast})
    assert judge_claim(results, results.grid.claims[0]).status == "not reproduced"


def test_reach_summary_reads_steps_and_minutes_up_to_the_budget(tmp_path: Path) -> None:
    for seed, reach_at in enumerate((100, 200, None)):
        _eval_csv(tmp_path / str(seed), _rising(reach_at, budget=400))
    curves = [read_curve(tmp_path / str(seed)) for seed in range(3)]
    reach = reach_summary(curves, "win_rate", 0.8, 400)
    assert (reach.reached, reach.runs) == (2, 3)
    assert reach.steps.median == 200
    assert reach.steps.q75 == 300
    assert reach.minutes.median == pytest.approx(200 / 60)
    # at a shorter budget (an ablation table read from longer runs) a later crossing does not count
    assert reach_summary(curves, "win_rate", 0.8, 150).reached == 1


def _wins(values: list[float]) -> Rows:
    """One evaluation every 50 steps with these test win rates."""
    return [(50 * (i + 1), float(50 * (i + 1)), v) for i, v in enumerate(values)]


def test_stability_finds_a_drop_after_a_high_score_and_whether_it_recovered(tmp_path: Path) -> None:
    _eval_csv(tmp_path / "collapse", _wins([0.1, 0.9, 1.0, 0.5, 0.1, 0.0, 0.05, 0.1]))
    st = stability(read_curve(tmp_path / "collapse"), "win_rate", 400, window=3)
    assert st is not None
    assert st.final == pytest.approx(0.1)
    assert st.last_mean == pytest.approx((0.0 + 0.05 + 0.1) / 3)
    assert (st.best, st.best_step) == (1.0, 150)
    assert st.drop == (250, 0.0)  # first below 20 % at step 250, lowest 0 % after it
    assert not st.recovered
    _eval_csv(tmp_path / "back", _wins([0.9, 0.1, 0.0, 0.85, 0.9]))
    st = stability(read_curve(tmp_path / "back"), "win_rate", 250)
    assert st is not None
    assert st.drop == (100, 0.0)
    assert st.recovered
    # a low start before ever reaching the high score is learning, not a drop; and a shorter budget (an ablation
    # table read from a longer run) sees only the evaluations up to it
    _eval_csv(tmp_path / "late", _wins([0.0, 0.1, 0.9, 0.9, 0.0]))
    st = stability(read_curve(tmp_path / "late"), "win_rate", 200)
    assert st is not None
    assert st.drop is None
    assert st.final == pytest.approx(0.9)
    st = stability(read_curve(tmp_path / "late"), "win_rate", 250)
    assert st is not None
    assert st.drop == (250, 0.0)
    with pytest.raises(CompareError, match="low < high"):
        stability(read_curve(tmp_path / "late"), "win_rate", 250, high=0.2, low=0.8)


def test_time_band_puts_each_run_on_its_own_clock(tmp_path: Path) -> None:
    _eval_csv(tmp_path / "fast", [(100, 60.0, 0.5), (200, 120.0, 1.0)])
    _eval_csv(tmp_path / "slow", [(100, 120.0, 0.0), (200, 240.0, 0.5)])
    band = time_band([read_curve(tmp_path / "fast"), read_curve(tmp_path / "slow")], "win_rate", 200, points=4)
    assert band["minutes"].tolist() == [1.0, 2.0, 3.0, 4.0]
    assert band["median"][0] == pytest.approx(0.5)  # only the fast run has evaluated after 1 minute
    assert band["median"][1] == pytest.approx(0.5)  # fast 1.0 (its end), slow 0.0
    assert band["median"][3] == pytest.approx(0.5)  # the fast run has ended; the slow one's score at its end
    assert not np.isnan(band["median"]).any()


def test_transfer_claim_needs_every_target_to_keep_winning(tmp_path: Path) -> None:
    claim = _claim("transfer", threshold=0.0)
    grid = grid_from_json(_grid([claim]))
    out = tmp_path / "out"
    jobs = expand_jobs(grid, out)
    wins = {"MMM2": [0.9, 0.9, 0.9], "big": [0.0, 0.2, 0.4]}
    for job in jobs:
        if job.kind == "transfer" and job.run is not None:
            job.directory.mkdir(parents=True)
            win = wins[job.meta["target"]][job.run.seed]
            job.outputs[0].write_text(json.dumps({"win_rate": win, "mean_return": 1.0, "episodes": 4}))
            job.marker_path.write_text("{}")
    verdict = judge_claim(collect(grid, out, jobs), grid.claims[0])
    assert verdict.status == "reproduced"  # big: 25th percentile 0.1 > 0
    assert "big 20 [10, 30] %" in verdict.evidence
    assert "source map under the same protocol: 90 [90, 90] %" in verdict.evidence


@pytest.mark.parametrize(
    ("test", "values", "status"),
    [
        ("separation", [(0.5, 0.6), (0.4, 0.3), (0.3, 0.45)], "reproduced"),
        ("separation", [(0.08, 0.07), (0.4, 0.3), (0.1, 0.45)], "not reproduced"),
        ("separation", [(0.2, 0.3), (0.4, 0.3), (0.3, 0.45)], "undecided"),
        ("denser", [(0.9, 0.5), (0.8, 0.6), (0.7, 0.6)], "reproduced"),
        ("denser", [(0.95, 0.99), (0.8, 0.9), (0.7, 0.75)], "not reproduced"),
        ("denser", [(0.95, 0.9), (0.8, 0.9), (0.7, 0.75)], "undecided"),
    ],
)
def test_representation_claims(tmp_path: Path, test: str, values: list[tuple[float, float]], status: str) -> None:
    grid = grid_from_json(_grid([_claim(test, threshold=0.25) if test == "separation" else _claim(test)]))
    out = tmp_path / "out"
    jobs = expand_jobs(grid, out)
    kind = "silhouette" if test == "separation" else "spread"
    for job in jobs:
        if job.kind == "represent" and job.run is not None:
            job.directory.mkdir(parents=True)
            job.outputs[0].write_bytes(b"png")
            rl, predictor = values[job.run.seed]
            job.outputs[1].write_text(json.dumps({f"{kind}_rl": rl, f"{kind}_predictor": predictor}))
            job.marker_path.write_text("{}")
    assert judge_claim(collect(grid, out, jobs), grid.claims[0]).status == status


def test_a_transfer_claim_needs_a_target_besides_the_source() -> None:
    obj = _grid([_claim("transfer")])
    obj["transfer"]["targets"] = ["MMM2"]
    with pytest.raises(CompareError, match=r"a 'transfer' claim needs the grid's 'transfer' jobs, to a map besides"):
        grid_from_json(obj)


def test_untested_claim_says_why(tmp_path: Path) -> None:
    results = _results(tmp_path, _grid([_claim("untested", why="QPLEX is not implemented here")]), {})
    verdict = judge_claim(results, results.grid.claims[0])
    assert (verdict.status, verdict.evidence) == ("not tested", "QPLEX is not implemented here")


@pytest.mark.parametrize(
    ("claim", "message"),
    [
        (_claim("prettier"), r"claims\[0\]: test='prettier' is not allowed; choose one of beats, worst, faster"),
        ({**BEATS, "section": "nope"}, r"claim 'c-beats': section 'nope' is not one of \['ablation', 'main'\]"),
        ({**BEATS, "against": ["stsr-no-re"]}, r"\['stsr-no-re'\] are not"),
        ({**BEATS, "scenario": "3s5z"}, r"scenario '3s5z' is not in section 'main'"),
        ({**BEATS, "test": "faster", "threshold": 80}, r"threshold=80.0 must be a test win rate in \(0, 1\]"),
        (_claim("untested"), r"an 'untested' claim says why in 'why'"),
        ({**BEATS, "colour": "red"}, r"colour"),
    ],
)
def test_bad_claims_are_refused_when_the_grid_loads(claim: dict[str, Any], message: str) -> None:
    with pytest.raises(CompareError, match=message):
        grid_from_json(_grid([claim]))


def test_the_results_page_lists_claims_reach_times_and_wall_clock_curves(tmp_path: Path) -> None:
    grid = grid_from_json(_grid([BEATS]))
    out = tmp_path / "out"
    jobs = expand_jobs(grid, out)
    for job in jobs:
        if job.kind == "train" and job.run is not None and job.run.variant.name in ("stsr", "qmix"):
            _eval_csv(job.directory, _rising(100 if job.run.variant.name == "stsr" else None))
    page = write_results_page([(collect(grid, out, jobs), jobs)], tmp_path / "docs" / "R.md", ["cmd"])
    text = page.read_text()
    row = "| `c-beats` | the paper says so | beats on MMM2 | test win rate at 400: stsr 100 [100, 100] %"
    assert row + "; qmix 0 [0, 0] % | **reproduced** |" in text
    assert "So far: 1 reproduced." in text
    # VDN has not run: the table's verdict is marked, not stated as if all lines were in
    assert "- **MMM2**: stsr win rate: wins (IQR above the best baseline, qmix) (provisional: 0 of 3 seeds in" in text
    assert "| MMM2 | stsr | 100 [100, 100]; 2 [2, 2] min; 3/3 |" in text  # 100 steps, 100 s
    assert "| MMM2 | qmix | >=400 [>=400, >=400]; 7 [7, 7] min; 0/3 |" in text
    # the stability table: qmix never reached 80 %, so nothing "dropped"; the runs that did not run say so
    assert "| MMM2 | stsr | 100 [100, 100] | 100 [100, 100] | 100 [100, 100] | 0/3 |" in text
    assert "| MMM2 | vdn | not run | not run | not run | - |" in text
    assert (tmp_path / "docs" / "results" / "c_main_wall.png").stat().st_size > 1000
    # no snapshot folder here (a fresh clone of a campaign): the commit comes from the committed markers
    assert "- `abc`: 6 jobs (git commit `1234567890`)" in text


def test_claims_follow_the_sections_a_selection_keeps() -> None:
    from lab.grid_select import select_sections

    grid = grid_from_json(_grid([BEATS, {**BEATS, "id": "abl", "section": "ablation", "against": ["stsr-no-re"]}]))
    kept = select_sections(grid, ["ablation"])
    assert [c.id for c in kept.claims] == ["abl"]
    assert isinstance(kept.claims[0], ClaimSpec)
