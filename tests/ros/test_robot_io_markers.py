"""The world's markers in a recorded bag: the simulator publishes them, the recorder keeps them, the mcap library's own
ROS 2 decoder (mcap-ros2-support, what Foxglove's stack uses) reads them, and ``bag-report --render`` draws an
episode from them alone."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from PIL import Image

from stsr_ros.topics import MARKERS, MARKERS_TYPE
from tests.helpers.cli import run_stsr_train

if TYPE_CHECKING:
    from conftest import Processes

pytestmark = pytest.mark.ros


def test_a_recorded_bag_holds_the_world_markers_and_renders_from_them(
    processes: Processes, trained_run: tuple[Path, Path], tmp_path: Path
) -> None:
    bag = tmp_path / "bag"
    team = processes.start(
        "team",
        [
            sys.executable,
            "-m",
            "stsr_ros.team",
            "--export",
            str(trained_run[1]),
            "--with-sim",
            "--with-recorder",
            str(bag),
            "--episodes",
            "2",
            "--seed",
            "10",
            "--step-timeout-s",
            "5.0",
        ],
    )
    assert team.wait(240.0) == 0, team.output()
    frames = []
    with next(bag.glob("*.mcap")).open("rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for schema, channel, _, array in reader.iter_decoded_messages(topics=[MARKERS]):
            assert (channel.topic, schema.name) == (MARKERS, MARKERS_TYPE)
            frames.append(array)
    assert len(frames) > 10
    last = frames[-1]
    by_namespace: dict[str, list[object]] = {}
    for marker in last.markers:
        by_namespace.setdefault(marker.ns, []).append(marker)
    assert sorted(by_namespace) == ["labels", "status", "targets", "units"]
    assert len(by_namespace["units"]) == 3  # stalker_0, zealot_0, opponent_0
    assert by_namespace["status"][0].text.startswith("1s1z_vs_1z episode 1 step ")
    labels = sorted(m.text.split(" ")[0] for m in by_namespace["labels"])
    assert labels == ["opponent_0", "stalker_0", "zealot_0"]
    assert any(m.action == 0 and len(m.points) == 2 for f in frames for m in f.markers if m.ns == "targets"), (
        "no unit ever had a target: the target arrows were not checked"
    )

    png = tmp_path / "episode.png"
    done = run_stsr_train("bag-report", str(bag), "--render", str(png), "--render-episode", "0")
    assert done.returncode == 0, done.stdout + done.stderr
    assert f"wrote {png}: episode 0" in done.stdout
    pixels = np.asarray(Image.open(png).convert("RGB")).reshape(-1, 3).astype(int)
    red, green, blue = pixels[:, 0], pixels[:, 1], pixels[:, 2]
    allies = ((blue > red + 80) & (blue > green + 40)).sum()
    opponents = ((red > green + 80) & (red > blue + 80)).sum()
    assert allies > 500, "no ally drawn"
    assert opponents > 500, "no opponent drawn"
