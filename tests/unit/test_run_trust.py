"""A run directory never makes the CLI import code the user did not name (issue 13, finding C)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from stsr_train.cli import main
from stsr_train.config import TrainConfig
from stsr_train.running.trainer import train
from tests.helpers.toy_env import ToyTeamEnv


@pytest.fixture(scope="module")
def poisoned_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A real (toy) run whose config.json was then edited to name os:system with a command."""
    run = tmp_path_factory.mktemp("shared") / "run"
    config = TrainConfig(
        scenario="toy",
        budget_steps=200,
        run_dir=str(run),
        num_worlds=4,
        eval_interval_steps=200,
        eval_episodes=2,
        progress=False,
    )
    config.learner.batch_size = 4
    config.forward_model.pretrain_episodes = 4
    config.forward_model.pretrain_updates = 1
    train(config, env_factory=lambda n: ToyTeamEnv(n, episode_limit=4))
    marker = run.parent / "pwned"
    data = json.loads((run / "config.json").read_text())
    data["scenario"], data["env_kwargs"] = "os:system", {"command": f"touch {marker}"}
    (run / "config.json").write_text(json.dumps(data))
    return run, marker


@pytest.mark.parametrize("command", [["eval", "--episodes", "1"], ["represent", "--episodes", "1"]])
def test_a_run_that_names_an_import_path_is_refused_unless_trusted(
    poisoned_run: tuple[Path, Path], command: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    run, marker = poisoned_run
    assert main([command[0], str(run), *command[1:]]) == 2
    err = capsys.readouterr().err
    assert "names scenario 'os:system', an import path: building it would run code" in err
    assert "--trust-run" in err
    assert not marker.exists()
