"""The whole loop with real processes: train -> export -> team with simulator and recorder -> replay -> retrain ->
export of the new model version.

The tiny run is the ``trained_run`` fixture (tests/ros/conftest.py: the real ``train`` and ``export`` CLIs); each test
works on a copy of it. Everything else is the real CLIs too: ``python -m stsr_ros.team --with-sim --with-recorder``,
``python -m stsr_train bag-report --compare``, ``retrain-model`` and ``export``.
"""

from __future__ import annotations

import json
import shutil
import signal
import sys
import time
from collections import Counter
from pathlib import Path
from typing import TYPE_CHECKING

import pytest
from rosbags.rosbag2 import Reader

from stsr_ros.export_manifest import ExportManifest
from tests.helpers.cli import CliResult, run_stsr_train

if TYPE_CHECKING:
    from conftest import Processes, StartedProcess

pytestmark = [pytest.mark.ros, pytest.mark.timeout(300)]

ROSOUT_FAILURE = "Failed to publish log message to rosout"
EPISODES = 4
# retrain-model holds out episodes by crc32 of "<bag dir name>:<episode id>": with this name and the default
# holdout of 0.2, episode 3 is held out and episodes 0-2 are trained on.
BAG_NAME = "bag"


def _cli(*args: str) -> CliResult:
    done = run_stsr_train(*args)
    assert done.returncode == 0, f"{args[:2]} exited with {done.returncode}\n{done.stdout}\n{done.stderr}"
    return done


def _bag_counts(bag: Path) -> Counter[str]:
    with Reader(bag) as reader:
        return Counter({c.topic: c.msgcount for c in reader.connections})


def _assert_bag_holds_every_step(bag: Path, agents: tuple[str, ...], summary: dict[str, object]) -> None:
    """Every observation (each step's, and each episode's final one) and every action the simulator exchanged."""
    steps, episodes = int(summary["steps"]), int(summary["episodes"])  # type: ignore[call-overload]
    counts = _bag_counts(bag)
    for agent in agents:
        assert counts[f"/{agent}/observation"] == steps + episodes, (agent, counts)
        assert counts[f"/{agent}/action"] == steps, (agent, counts)
    assert counts["/episode"] == episodes


def _wait_for_stderr(process: StartedProcess, texts: list[str], timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while not all(text in process.stderr() for text in texts):
        if process.popen.poll() is not None or time.monotonic() > deadline:
            pytest.fail(f"{process.name} did not log {texts!r} in {timeout} s\n{process.output()}")
        time.sleep(0.05)


def test_recorded_team_replays_retrains_and_exports_the_new_version(
    processes: Processes, trained_run: tuple[Path, Path], tmp_path: Path
) -> None:
    run = tmp_path / "run"
    shutil.copytree(trained_run[0], run)
    before = ExportManifest.read(run / "export")
    assert before.source_model_version == ""
    bag, summary_file = tmp_path / BAG_NAME, tmp_path / "summary.json"

    team = processes.start(
        "team",
        [
            sys.executable,
            "-m",
            "stsr_ros.team",
            "--export",
            str(run / "export"),
            "--with-sim",
            "--episodes",
            str(EPISODES),
            "--seed",
            "300",
            "--step-timeout-s",
            "5.0",
            "--with-recorder",
            str(bag),
            "--summary-file",
            str(summary_file),
        ],
    )
    assert team.wait(120.0) == 0, team.output()
    # The team stopped the recorder with SIGINT: the bag is closed, and nothing logged through a shut-down context.
    assert "[recorder]: closed bag" in team.stderr(), team.output()
    assert ROSOUT_FAILURE not in team.output()
    assert (bag / "metadata.yaml").exists()
    summary = json.loads(summary_file.read_text())
    assert (summary["episodes"], summary["missing_actions"], summary["fallback_actions"]) == (EPISODES, 0, 0)
    _assert_bag_holds_every_step(bag, before.agent_names, summary)

    replay_file = tmp_path / "replay.json"
    _cli("bag-report", str(bag), "--compare", str(run), "--json", str(replay_file))
    replay = json.loads(replay_file.read_text())
    assert replay["bags"]["episodes"] == EPISODES
    assert (replay["bags"]["incomplete_episodes"], replay["bags"]["missing_actions"]) == (0, 0)
    from_bag = [(e["episode_id"], e["won"], e["length"], e["missing_actions"]) for e in replay["episodes"]]
    assert from_bag == list(zip(range(EPISODES), summary["won"], summary["lengths"], [0] * EPISODES, strict=True))
    assert [e["episode_return"] for e in replay["episodes"]] == pytest.approx(summary["returns"], abs=1e-5)
    assert sum(sum(a["counts"].values()) for a in replay["actions"].values()) == summary["agent_steps"]
    assert replay["offline"]["episodes"] == EPISODES

    done = _cli("retrain-model", "--run", str(run), "--bags", str(bag), "--epochs", "5")
    result = json.loads(done.stdout.strip().splitlines()[-1])
    assert result["holdout_team_steps"] > 0
    assert result["train_team_steps"] > 0
    assert json.loads((run / "model_versions" / "latest.json").read_text())["dir"] == "v0001"
    version = json.loads((run / "model_versions" / "v0001" / "version.json").read_text())
    assert version["bags"] == [str(bag)]

    done = _cli("export", str(run))
    assert json.loads(done.stdout.strip().splitlines()[-1])["model_version"] == "v0001"
    after = ExportManifest.read(run / "export")
    assert after.source_model_version == "v0001"
    assert after.source_step == before.source_step  # the version is built on the run's latest checkpoint
    # The retrained representation was copied into the agents (representation=sync): the graphs are new.
    assert {t.type_name: t.sha256 for t in after.types} != {t.type_name: t.sha256 for t in before.types}


def test_simulator_holds_episode_0_until_the_recorder_subscribes(
    processes: Processes, trained_run: tuple[Path, Path], tmp_path: Path
) -> None:
    export_dir = trained_run[1]
    manifest = ExportManifest.read(export_dir)
    agents = processes.start("agents", [sys.executable, "-m", "stsr_ros.team", "--export", str(export_dir)])
    _wait_for_stderr(agents, [f"agent {agent!r}: type" for agent in manifest.agent_names], 60.0)
    summary_file, bag = tmp_path / "summary.json", tmp_path / "late_bag"
    sim = processes.start(
        "sim",
        [
            sys.executable,
            "-m",
            "sim_node.ros.sim_node",
            "--ros-args",
            "-p",
            f"scenario:={manifest.scenario}",
            "-p",
            "episodes:=2",
            "-p",
            "seed:=40",
            "-p",
            "step_timeout_s:=5.0",
            "-p",
            "start_timeout_s:=60.0",
            "-p",
            "recorders:=1",
            "-p",
            f"summary_file:={summary_file}",
        ],
    )
    # Long enough for the simulator to see the agents and, were it not waiting, to play both episodes (~0.1 s each).
    time.sleep(3.0)
    assert sim.popen.poll() is None, f"the simulator ran without the recorder\n{sim.output()}"
    assert "episode 0" not in sim.stderr()

    recorder = processes.start(
        "recorder", [sys.executable, "-m", "stsr_ros.recorder_node", "--ros-args", "-p", f"output:={bag}"]
    )
    assert sim.wait(60.0) == 0, sim.output()
    recorder.popen.send_signal(signal.SIGINT)
    assert recorder.wait(30.0) == 0, recorder.output()
    assert "[recorder]: closed bag" in recorder.stderr()
    assert ROSOUT_FAILURE not in recorder.output()
    _assert_bag_holds_every_step(bag, manifest.agent_names, json.loads(summary_file.read_text()))
