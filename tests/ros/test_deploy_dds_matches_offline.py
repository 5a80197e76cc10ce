"""The proof that decentralised execution is the trained policy.

A tiny STSR run on 1s1z_vs_1z is trained and exported with the real CLIs (the ``trained_run`` fixture of
tests/ros/conftest.py); then the simulator node and one agent process per robot play episodes over DDS (loopback, own
domain) with greedy policies and fixed seeds. Every action of every robot at every step, and every episode's outcome,
must equal the offline greedy evaluation of the same run on the same seeds (the trainer's own rollout code, recorded
by ``stsr_train.robots.export.greedy_reference``).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import pytest

from stsr_ros.export_manifest import ExportManifest
from stsr_train.robots.export import greedy_reference

if TYPE_CHECKING:
    from conftest import Processes

pytestmark = pytest.mark.ros

SEEDS = [2000, 2001, 2002]


def test_dds_episodes_reproduce_offline_greedy_evaluation(
    processes: Processes, trained_run: tuple[Path, Path], tmp_path: Path
) -> None:
    run_dir, export_dir = trained_run
    manifest = ExportManifest.read(export_dir)
    trace, summary = tmp_path / "trace.jsonl", tmp_path / "summary.json"
    team = processes.start(
        "team",
        [
            sys.executable,
            "-m",
            "stsr_ros.team",
            "--export",
            str(export_dir),
            "--with-sim",
            "--episodes",
            str(len(SEEDS)),
            "--seed",
            str(SEEDS[0]),
            "--step-timeout-s",
            "5.0",
            "--trace-file",
            str(trace),
            "--summary-file",
            str(summary),
        ],
    )
    assert team.wait(100.0) == 0, team.output()
    # One process per robot.
    for agent in manifest.agent_names:
        assert team.stderr().count(f"started agent {agent} (pid") == 1

    lines = [json.loads(line) for line in trace.read_text().splitlines()]
    offline = greedy_reference(run_dir, SEEDS)
    distinct_actions = set()
    for episode, reference in enumerate(offline):
        steps = [line for line in lines if line["episode"] == episode and "actions" in line]
        (outcome,) = [line for line in lines if line["episode"] == episode and line.get("done")]
        assert outcome["seed"] == reference.seed
        assert all(not step["missing"] for step in steps), "a robot missed a step: the comparison would be void"
        for step, (dds, expected) in enumerate(zip([s["actions"] for s in steps], reference.actions, strict=True)):
            assert dds == expected, f"episode {episode} step {step}: DDS {dds} != offline {expected}"
            distinct_actions.update(dds.values())
        assert (outcome["length"], outcome["won"]) == (reference.length, reference.won)
        assert outcome["return"] == pytest.approx(reference.episode_return, abs=1e-4)
    assert len(distinct_actions) > 2, "the policy barely acts: the comparison would not test much"
    report = json.loads(summary.read_text())
    assert (report["missing_actions"], report["fallback_actions"], report["invalid_actions"]) == (0, 0, 0)
