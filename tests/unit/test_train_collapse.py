"""The collapse rule (stsr_train.running.collapse) and what a user sees of it: a warning, eval.csv/metrics.csv flags,
final_eval.json and the train command's summary."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import pytest

from stsr_train.cli.train import print_best
from stsr_train.config import TrainConfig
from stsr_train.running import trainer
from stsr_train.running.checkpoint import BestEvaluation
from stsr_train.running.collapse import COLLAPSE_HIGH, COLLAPSE_LOW, Collapse, first_collapse
from stsr_train.running.run_logs import read_csv
from tests.helpers.toy_env import ToyTeamEnv


@pytest.mark.parametrize(
    ("win_rates", "expected"),
    [
        ([0.1, 0.85, 0.5, 0.15, 0.9, 0.0], Collapse(30, 0.15, 10, 0.85)),  # the first collapse, after the first high
        ([0.1, 0.15, 0.05], None),  # never reached the high mark
        ([0.9, 0.2, 0.5], None),  # 0.2 is not below 0.2
        ([0.79, 0.1], None),  # 0.79 is not 0.8
        ([0.8, 0.19], Collapse(10, 0.19, 0, 0.8)),
    ],
)
def test_a_collapse_is_an_evaluation_below_20_percent_after_one_at_80(
    win_rates: list[float], expected: Collapse | None
) -> None:
    assert (COLLAPSE_HIGH, COLLAPSE_LOW) == (0.8, 0.2)
    assert first_collapse([10 * k for k in range(len(win_rates))], win_rates) == expected


def _scripted_evaluations(win_rates: list[float]) -> object:
    """evaluate_learner replaced by one that returns the scripted win rates in turn (the last one repeats)."""
    calls = iter(win_rates)
    last = [win_rates[-1]]

    def evaluate(env: object, learner: object, seeds: list[int]) -> trainer.EvalResult:
        last[0] = next(calls, last[0])
        return trainer.EvalResult(last[0], 10.0 * last[0], len(seeds), list(seeds), 5.0)

    return evaluate


def _config(run_dir: Path) -> TrainConfig:
    config = TrainConfig(
        scenario="toy",
        method="qmix",
        budget_steps=1000,
        run_dir=str(run_dir),
        num_worlds=8,
        eval_interval_steps=200,
        eval_episodes=8,
        checkpoint_interval_steps=500,
        log_interval_steps=100,
        progress=False,
    )
    config.learner.batch_size = 8
    return config


def test_the_trainer_warns_flags_and_reports_a_collapse(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    caplog: pytest.LogCaptureFixture,
    capsys: pytest.CaptureFixture[str],
) -> None:
    monkeypatch.setattr(trainer, "evaluate_learner", _scripted_evaluations([0.1, 0.9, 0.5, 0.1, 0.05, 0.0]))
    with caplog.at_level(logging.WARNING, logger=trainer.log.name):
        result = trainer.train(_config(tmp_path / "run"), env_factory=lambda n: ToyTeamEnv(n, episode_limit=8))
    evals = read_csv(tmp_path / "run" / "eval.csv")
    assert len(evals) >= 5
    assert [row["collapsed"] for row in evals] == ["0", "0", "0"] + ["1"] * (len(evals) - 3)
    collapse_step = int(evals[3]["env_step"])
    assert result.collapse == Collapse(collapse_step, 0.1, int(evals[1]["env_step"]), 0.9)
    warnings = [r.getMessage() for r in caplog.records if "collapsed" in r.getMessage()]
    assert len(warnings) == 1  # once, at the first collapse
    assert f"test win rate 0.100 at env step {collapse_step} after 0.900" in warnings[0]
    assert "export --best" in warnings[0]
    metrics = read_csv(tmp_path / "run" / "metrics.csv")
    flagged = [int(float(r["env_step"])) for r in metrics if r["test_collapsed"] == "1"]
    assert flagged
    assert min(flagged) >= collapse_step
    assert all(r["test_collapsed"] == "0" for r in metrics if int(float(r["env_step"])) < collapse_step)
    summary = json.loads((tmp_path / "run" / "final_eval.json").read_text())
    assert summary["collapse"]["env_step"] == collapse_step
    assert summary["best_eval"]["win_rate"] == 0.9
    print_best(result)
    out = capsys.readouterr().out
    assert f"best greedy evaluation at {evals[1]['env_step']} env steps: win rate 0.900" in out
    assert f"WARNING: the run collapsed: test win rate 0.100 at {collapse_step} env steps" in out
    # a finished run asked to train again reports the same collapse from its files
    again = trainer.train(_config(tmp_path / "run"), env_factory=lambda n: ToyTeamEnv(n, episode_limit=8))
    assert again.already_finished
    assert again.collapse == result.collapse


def test_a_run_that_holds_its_wins_has_no_collapse_and_the_summary_names_its_best(
    capsys: pytest.CaptureFixture[str],
) -> None:
    final = trainer.EvalResult(0.9, 9.0, 8, list(range(8)), 5.0)
    result = trainer.TrainResult(Path("run"), 1000, final, None, best_eval=BestEvaluation(800, 0.9, 9.0, 8))
    print_best(result)
    out = capsys.readouterr().out
    assert "best greedy evaluation at 800 env steps: win rate 0.900, return 9.00; the final one is not below it" in out
    assert "collapsed" not in out
