"""The recorder node in a real process over DDS on loopback: lossless at the largest team's rate, a clean bag on
SIGTERM, and a bag that `repair` makes readable after kill -9."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from rosbags.rosbag2 import Reader

from sim_node.core import SkirmishCore
from stsr_ros.bags import TransitionStats, iter_transitions, repair_bag

ROOT = Path(__file__).resolve().parents[2]
pytestmark = [pytest.mark.ros, pytest.mark.timeout(180)]


def run_load(tmp_path: Path, ros_env: dict[str, str], *, storage: str, stop: signal.Signals) -> tuple[Path, int]:
    env = dict(ros_env, PYTHONPATH=str(ROOT))
    bag = tmp_path / "bag"
    recorder = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "stsr_ros.recorder_node",
            "--ros-args",
            "-p",
            f"output:={bag}",
            "-p",
            f"storage:={storage}",
            "-p",
            "flush_period_s:=0.2",
        ],
        env=env,
    )
    try:
        subprocess.run(
            [
                sys.executable,
                "-m",
                "tests.helpers.load_publisher",
                "--scenario",
                "27m_vs_30m",
                "--rate-hz",
                "20",
                "--seconds",
                "2",
                "--count-file",
                str(tmp_path / "sent.json"),
            ],
            env=env,
            timeout=90,
            check=True,
        )
        time.sleep(0.6)  # three flush periods
        recorder.send_signal(stop)
        recorder.wait(timeout=30)
    finally:
        if recorder.poll() is None:
            recorder.kill()
            recorder.wait()
    return bag, int(json.loads((tmp_path / "sent.json").read_text())["sent"])


def test_sigterm_closes_a_lossless_bag(tmp_path: Path, ros_domain: Any) -> None:
    bag, sent = run_load(tmp_path, ros_domain.env(), storage="mcap", stop=signal.SIGTERM)
    assert (bag / "metadata.yaml").exists()
    with Reader(bag) as reader:
        assert reader.message_count == sent == 2 * 27 * 40
    spec = SkirmishCore("27m_vs_30m", num_worlds=1).spec
    stats = TransitionStats()
    bag_transitions = sum(len(b) for _, b in iter_transitions([bag], spec, stats=stats, require_episode_topic=False))
    # no /episode in the load, so read without the scenario check: the load's steps form 39 transitions per robot
    assert bag_transitions == 27 * 39


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_kill_9_then_repair_recovers_every_flushed_message(tmp_path: Path, storage: str, ros_domain: Any) -> None:
    bag, sent = run_load(tmp_path, ros_domain.env(), storage=storage, stop=signal.SIGKILL)
    assert not (bag / "metadata.yaml").exists()
    report = repair_bag(bag)
    assert report.messages == sent


def test_an_existing_output_is_refused_and_left_as_it_was(tmp_path: Path, ros_domain: Any) -> None:
    """It was a WriterError traceback; now one line, exit code 2, and the bag already there untouched."""
    bag = tmp_path / "bag"
    bag.mkdir()
    (bag / "bag_0.mcap").write_bytes(b"recorded earlier")
    for params, message in [
        ([f"output:={bag}"], f"parameter output={str(bag)!r} already exists; a bag is never overwritten"),
        ([f"output:={tmp_path / 'new'}", "flush_period_s:=0.0"], "parameter flush_period_s=0.0 must be > 0"),
    ]:
        args = [arg for param in params for arg in ("-p", param)]
        command = [sys.executable, "-m", "stsr_ros.recorder_node", "--ros-args", *args]
        done = subprocess.run(command, capture_output=True, text=True, timeout=60, env=ros_domain.env(), check=False)
        assert done.returncode == 2, done.stderr
        assert f"recorder: {message}" in done.stderr
        assert "Traceback" not in done.stderr
    assert [p.name for p in bag.iterdir()] == ["bag_0.mcap"]
    assert (bag / "bag_0.mcap").read_bytes() == b"recorded earlier"
    assert not (tmp_path / "new").exists()
