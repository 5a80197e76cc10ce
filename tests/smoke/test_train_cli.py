"""Smoke runs of `python -m stsr_train` on tiny budgets: every method, resume, eval/transfer, plot, represent."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.helpers.cli import run_stsr_train
from tests.helpers.tiny_run import SMALL_LEARNER

pytestmark = pytest.mark.smoke

TINY = [
    "--scenario",
    "1s1z_vs_1z",
    "--budget-steps",
    "1200",
    "--num-worlds",
    "8",
    "--eval-interval-steps",
    "600",
    "--eval-episodes",
    "4",
    "--checkpoint-interval-steps",
    "600",
    "--no-progress",
    "--learner.batch-size",
    "8",
    "--forward-model.pretrain-episodes",
    "8",
    "--forward-model.pretrain-updates",
    "5",
]


def _assert_run_dir(run_dir: Path) -> None:
    for name in ("config.json", "spec.json", "metrics.csv", "eval.csv", "final_eval.json", "learning_curve.png"):
        assert (run_dir / name).is_file(), name
    latest = json.loads((run_dir / "checkpoints" / "latest.json").read_text())
    assert (run_dir / "checkpoints" / latest["dir"] / "weights.safetensors").is_file()
    assert (run_dir / "checkpoints" / latest["dir"] / "state.json").is_file()
    assert any((run_dir / "tb").iterdir())


@pytest.mark.parametrize("method", ["stsr", "qmix", "vdn", "iql", "independent"])
def test_train_every_method(tmp_path: Path, method: str) -> None:
    run_dir = tmp_path / method
    done = run_stsr_train("train", *TINY, "--method", method, "--run-dir", str(run_dir))
    assert done.returncode == 0, done.stderr[-3000:]
    _assert_run_dir(run_dir)
    assert "final greedy evaluation" in done.stdout
    final = json.loads((run_dir / "final_eval.json").read_text())
    assert final["env_steps"] >= 1200
    assert final["final_eval"]["episodes"] == 4
    # the summary names the best evaluation and its step, and a collapse when there was one (issue 28)
    assert f"best greedy evaluation at {final['best_eval']['env_step']} env steps" in done.stdout
    assert ("WARNING: the run collapsed" in done.stdout) == (final["collapse"] is not None)


def test_all_ablations_together(tmp_path: Path) -> None:
    run_dir = tmp_path / "ablated"
    done = run_stsr_train(
        "train",
        *TINY,
        "--ablations",
        "no-repr-learning",
        "no-repr-update",
        "no-re",
        "no-rd",
        "no-hard-sharing",
        "--run-dir",
        str(run_dir),
    )
    assert done.returncode == 0, done.stderr[-3000:]
    _assert_run_dir(run_dir)


def test_resume_after_interruption(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    first = run_stsr_train("train", *TINY, "--run-dir", str(run_dir))
    assert first.returncode == 0, first.stderr[-3000:]
    longer = [*TINY[:2], "--budget-steps", "2400", *TINY[4:]]
    second = run_stsr_train("train", *longer, "--run-dir", str(run_dir))
    assert second.returncode == 0, second.stderr[-3000:]
    final = json.loads((run_dir / "final_eval.json").read_text())
    assert final["resumed_from"] >= 1200
    assert final["env_steps"] >= 2400


def test_eval_transfer_plot_and_represent(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    trained = run_stsr_train(
        "train",
        "--scenario",
        "3s5z_vs_3s6z",
        "--budget-steps",
        "300",
        "--num-worlds",
        "4",
        "--eval-interval-steps",
        "100000",
        "--eval-episodes",
        "2",
        *SMALL_LEARNER,
        "--run-dir",
        str(run_dir),
    )
    assert trained.returncode == 0, trained.stderr[-3000:]
    out = tmp_path / "transfer.json"
    done = run_stsr_train("eval", str(run_dir), "--scenario", "4s5z_vs_4s6z", "--episodes", "2", "--out", str(out))
    assert done.returncode == 0, done.stderr[-3000:]
    result = json.loads(out.read_text())
    assert result["transfer"] is True
    assert result["team"] == {"stalker": 4, "zealot": 5}
    assert 0.0 <= result["win_rate"] <= 1.0
    exported = run_stsr_train("export", str(run_dir), "--best", "--out", str(tmp_path / "export"))
    assert exported.returncode == 0, exported.stderr[-3000:]
    best = json.loads((run_dir / "checkpoints" / "best.json").read_text())
    assert json.loads(exported.stdout)["best_eval"]["env_step"] == best["env_step"]
    refused = run_stsr_train("eval", str(run_dir), "--best", "--step", str(best["env_step"]), "--episodes", "2")
    assert refused.returncode != 0
    assert "name two checkpoints; give one of them" in refused.stderr
    assert "Traceback" not in refused.stderr
    plotted = run_stsr_train("plot", str(run_dir), "--out", str(tmp_path / "curves.png"))
    assert plotted.returncode == 0, plotted.stderr[-3000:]
    assert (tmp_path / "curves.png").is_file()
    represented = run_stsr_train(
        "represent", "--run-dir", str(run_dir), "--episodes", "2", "--out", str(tmp_path / "rep")
    )
    assert represented.returncode == 0, represented.stderr[-3000:]
    report = json.loads((tmp_path / "rep" / "representation.json").read_text())
    assert -1.0 <= report["silhouette_rl"] <= 1.0
    # the decoder's features once z is in (where the type bottleneck puts Fig. 8's clusters)
    assert -1.0 <= report["silhouette_decoded"] <= 1.0
    assert report["spread_decoded"] > 0.0
    assert (tmp_path / "rep" / "representation.png").is_file()


def test_config_error_names_field_and_values(tmp_path: Path) -> None:
    done = run_stsr_train(
        "train", "--scenario", "1s1z_vs_1z", "--learner.td-lambda", "2", "--run-dir", str(tmp_path / "x")
    )
    assert done.returncode == 2
    assert "learner.td_lambda=2.0 must lie in [0.0, 1.0]" in done.stderr
