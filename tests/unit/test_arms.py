"""lab.arms: collapsed runs and final win rates per method and arm, read from committed runs only."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from lab.arms import Arm, arm_runs, main, page

REST = ["--scenario", "MMM2", "--methods", "stsr", "--seeds", "0", "--budget-steps"]
HEADER = "env_step,episodes,wall_s,test_win_rate,test_return,test_episodes,eval_seed\n"


def _run(root: Path, method: str, seed: int, wins: list[float]) -> None:
    run = root / "MMM2" / method / f"seed{seed}"
    run.mkdir(parents=True)
    rows = [f"{(i + 1) * 100},{i},{i},{w},0,32,1000000\n" for i, w in enumerate(wins)]
    (run / "eval.csv").write_text(HEADER + "".join(rows))
    (run / "COMPLETE.json").write_text(json.dumps({}))


def test_collapses_finals_and_the_verdict_per_method(tmp_path: Path) -> None:
    reference, arm = tmp_path / "ref", tmp_path / "arm"
    for seed, final in enumerate([0.5, 0.55, 0.6]):
        _run(reference, "stsr", seed, [0.9, 0.1, final])  # every reference run collapses
        _run(arm, "stsr", seed, [0.9, 0.85, final + 0.3])  # none does, and ends higher
        _run(reference, "qmix", seed, [0.5, final])
        _run(arm, "qmix", seed, [0.5, final])
    stsr = arm_runs(Arm("a", arm), "MMM2", "stsr", (0, 1, 2), 300)
    assert stsr.collapsed == []
    assert arm_runs(Arm("r", reference), "MMM2", "stsr", (0, 1, 2), 300).collapsed == [0, 1, 2]
    text = page(
        [Arm("ref", reference), Arm("new", arm)],
        scenario="MMM2",
        methods=("stsr", "qmix"),
        seeds=(0, 1, 2),
        budget_steps=300,
        command="cmd",
    )
    assert "| stsr | new | 0/3 | 85 [82, 88] | better (IQR above the reference's) |" in text
    assert "| qmix | new | 0/3 | 55 [52, 57] | tie (IQRs overlap) |" in text
    assert "ref: 3/6; new: 0/6" in text
    assert "seed 0: 50 % (collapsed at 0.00M, not recovered)" in text


def test_a_run_not_committed_is_named_and_defers_the_verdict(tmp_path: Path) -> None:
    for seed in (0, 1, 2):
        _run(tmp_path / "ref", "stsr", seed, [0.9])
    _run(tmp_path / "arm", "stsr", 0, [0.1])
    (tmp_path / "arm" / "MMM2" / "stsr" / "seed1").mkdir()  # running: no COMPLETE.json
    text = page(
        [Arm("ref", tmp_path / "ref"), Arm("new", tmp_path / "arm")],
        scenario="MMM2",
        methods=("stsr",),
        seeds=(0, 1, 2),
        budget_steps=100,
        command="cmd",
    )
    assert "seed 1: not committed, seed 2: not committed" in text
    assert "no verdict until every seed of both is committed" in text


def test_bad_arguments_are_named(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_:
        main(
            [
                "--arm",
                "no-separator",
                "--scenario",
                "MMM2",
                "--methods",
                "stsr",
                "--seeds",
                "0",
                "--budget-steps",
                "100",
            ]
        )
    assert exit_.value.code == 2
    assert "give NAME=RUNS_FOLDER" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(
            [
                "--arm",
                f"x={tmp_path / 'missing'}",
                "--scenario",
                "MMM2",
                "--methods",
                "stsr",
                "--seeds",
                "0",
                "--budget-steps",
                "100",
            ]
        )
    assert "is not a folder" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--arm", f"x={tmp_path}", *REST, "0"])
    assert "--budget-steps 0" in capsys.readouterr().err
