"""The loop closes: a run trained on one scenario, bags from a variant with other unit stats, retraining on the bags
lowers the held-out prediction error on the variant; bad bags leave no model version behind."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from safetensors.torch import load_file

from tests.helpers.bag_rollouts import write_rollout_bag
from tests.helpers.cli import run_stsr_train

ROOT = Path(__file__).resolve().parents[2]
BASE = "1s1z_vs_1z"
pytestmark = pytest.mark.smoke


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from stsr_train.config import ForwardModelConfig, TrainConfig
    from stsr_train.running.trainer import train

    run = tmp_path_factory.mktemp("run") / "run"
    train(
        TrainConfig(
            scenario=BASE,
            method="stsr",
            budget_steps=2000,
            run_dir=str(run),
            num_worlds=8,
            eval_interval_steps=2000,
            eval_episodes=2,
            checkpoint_interval_steps=2000,
            log_interval_steps=1000,
            progress=False,
            forward_model=ForwardModelConfig(pretrain_episodes=16, pretrain_updates=50),
        )
    )
    return run


def variant_file(directory: Path) -> Path:
    """The base scenario with other unit stats: a slow, hard-hitting stalker and fast, tough zealots."""
    data = json.loads((ROOT / "sim_node" / "scenarios" / f"{BASE}.json").read_text())
    data["name"] = f"{BASE}_variant"
    data["archetypes"] = {
        "stalker": {"from": "stalker", "speed": 1.5, "damage": 40},
        "zealot": {"from": "zealot", "speed": 6.0, "health": 300},
    }
    path = directory / "variant.json"
    path.write_text(json.dumps(data))
    return path


def test_retraining_on_variant_bags_lowers_held_out_error(trained: Path, tmp_path: Path) -> None:
    variant = variant_file(tmp_path)
    bags = [tmp_path / f"bag{i}" for i in range(2)]
    for index, bag in enumerate(bags):
        write_rollout_bag(bag, variant, episodes=12, seed=100 * index, storage=("mcap", "sqlite3")[index])
    result = run_stsr_train(
        "retrain-model",
        "--run",
        str(trained),
        "--bags",
        *map(str, bags),
        "--scenario",
        f"{BASE}_variant",
        "--epochs",
        "15",
        "--holdout",
        "0.3",
    )
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout.strip().splitlines()[-1])
    assert report["stats"]["dropped"] == {"missing_action": 0, "missing_next_observation": 0, "missing_team_action": 0}
    assert report["holdout_team_steps"] > 0
    assert report["error_after"] < 0.9 * report["error_before"]
    versions = trained / "model_versions"
    assert json.loads((versions / "latest.json").read_text())["dir"] == "v0001"
    weights = load_file(str(versions / "v0001" / "weights.safetensors"))
    base = load_file(
        str(
            trained
            / "checkpoints"
            / json.loads((trained / "checkpoints" / "latest.json").read_text())["dir"]
            / "weights.safetensors"
        )
    )
    assert set(weights) == set(base)
    changed = [k for k in weights if k.startswith("forward_model.") and not (weights[k] == base[k]).all()]
    assert changed
    # representation=sync: the agents' RL branch now holds the fine-tuned representation.
    assert (
        weights[
            "agent.shared_layer.weight"
            if "agent.shared_layer.weight" in weights
            else next(k for k in weights if k.startswith("agent.") and "shared_layer.weight" in k)
        ]
        == weights["forward_model.shared_layer.weight"]
    ).all()

    replay = run_stsr_train("bag-report", str(bags[0]), "--run", str(trained), "--scenario", f"{BASE}_variant")
    assert replay.returncode == 0, replay.stderr
    assert "episodes 12 (+0 incomplete)" in replay.stdout


def test_bags_from_another_scenario_write_nothing(trained: Path, tmp_path: Path) -> None:
    bag = tmp_path / "bag"
    write_rollout_bag(bag, variant_file(tmp_path), episodes=2, seed=0)
    before = (
        sorted(p.name for p in (trained / "model_versions").glob("*")) if (trained / "model_versions").exists() else []
    )
    result = run_stsr_train("retrain-model", "--run", str(trained), "--bags", str(bag), "--epochs", "1")
    assert result.returncode == 2
    assert f"topic '/episode', field 'scenario': '{BASE}_variant' where '{BASE}' is expected" in result.stderr
    after = (
        sorted(p.name for p in (trained / "model_versions").glob("*")) if (trained / "model_versions").exists() else []
    )
    assert after == before


def test_a_team_deployed_with_export_best_is_retrained_and_compared_from_that_checkpoint(
    trained: Path, tmp_path: Path
) -> None:
    bag = tmp_path / "bag"
    write_rollout_bag(bag, ROOT / "sim_node" / "scenarios" / f"{BASE}.json", episodes=4, seed=7)
    result = run_stsr_train(
        "retrain-model", "--run", str(trained), "--bags", str(bag), "--epochs", "1", "--base", "best"
    )
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout.strip().splitlines()[-1])
    best = json.loads((trained / "checkpoints" / "best.json").read_text())
    assert report["base"] == f"checkpoints/{best['dir']}"
    weights = load_file(str(Path(report["version_dir"]) / "weights.safetensors"))
    base = load_file(str(trained / "checkpoints" / best["dir"] / "weights.safetensors"))
    assert set(weights) == set(base)
    mixer = [k for k in base if k.startswith("mixer.")]
    assert mixer
    assert all((weights[k] == base[k]).all() for k in mixer)  # untouched by retraining: the best checkpoint's own

    compared = run_stsr_train("bag-report", str(bag), "--compare", str(trained), "--best")
    assert compared.returncode == 0, compared.stderr
    assert f"offline evaluation of {trained / 'checkpoints' / best['dir']}" in compared.stdout
    refused = run_stsr_train("bag-report", str(bag), "--best")
    assert refused.returncode != 0
    assert "--best chooses the checkpoint --compare RUN evaluates" in refused.stderr
