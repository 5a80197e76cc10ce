"""The team launcher: one agent process per robot, supervision (a killed agent is restarted and rejoins at the next
observation), and shutdown that leaves no process behind, on SIGTERM and even when the launcher is SIGKILLed."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

import pytest

if TYPE_CHECKING:
    from conftest import Processes, StartedProcess

pytestmark = pytest.mark.ros

SCENARIO = "1s1z_vs_1z"


def _agent_pids(team: StartedProcess) -> dict[str, list[int]]:
    pids: dict[str, list[int]] = {}
    for name, pid in re.findall(r"\[team\] started agent (\S+) \(pid (\d+)\)", team.stderr()):
        pids.setdefault(name, []).append(int(pid))
    return pids


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie that its parent has not reaped yet is gone for our purposes.
    return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"


def _wait_for(condition: object, timeout: float, what: str, team: StartedProcess) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():  # type: ignore[operator]
            return
        time.sleep(0.05)
    pytest.fail(f"timed out waiting for {what}\n{team.output()}")


def test_killed_agent_is_restarted_and_rejoins(processes: Processes, export_dir: Path, tmp_path: Path) -> None:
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
            "3",
            "--seed",
            "5",
            "--step-period-s",
            "0.05",
            "--step-timeout-s",
            "0.05",
            "--trace-file",
            str(trace),
            "--summary-file",
            str(summary),
        ],
    )
    _wait_for(lambda: trace.exists() and trace.stat().st_size > 0, 60.0, "the first steps", team)
    victim = _agent_pids(team)["zealot_0"][0]
    os.kill(victim, signal.SIGKILL)
    _wait_for(lambda: len(_agent_pids(team).get("zealot_0", [])) == 2, 10.0, "the restart", team)
    assert team.wait(120.0) == 0, team.output()
    assert "agent zealot_0 exited with code -9; restart 1/5" in team.stderr()
    steps = [json.loads(line) for line in trace.read_text().splitlines()]
    steps = [s for s in steps if "actions" in s]
    missing = [i for i, s in enumerate(steps) if "zealot_0" in s["missing"]]
    assert missing, "the killed agent left no gap: the test did not test a restart"
    rejoined = [s for s in steps[missing[-1] + 1 :] if "zealot_0" not in s["missing"]]
    assert len(rejoined) >= 10, "the restarted agent did not answer the steps after its restart"
    assert json.loads(summary.read_text())["episodes"] == 3


def test_sigterm_stops_every_process(processes: Processes, export_dir: Path) -> None:
    # A generous grace: on a loaded machine an agent still starting up can take seconds to reach its SIGINT handler;
    # what this test checks is that SIGINT alone stops it, not how fast.
    team = processes.start(
        "team", [sys.executable, "-m", "stsr_ros.team", "--export", str(export_dir), "--grace-s", "30"]
    )
    _wait_for(lambda: len(_agent_pids(team)) == 2, 30.0, "both agents", team)
    pids = [p[0] for p in _agent_pids(team).values()]
    time.sleep(1.0)  # let the agents reach spin, so the shutdown is the clean path, not an interrupted import
    team.popen.send_signal(signal.SIGTERM)
    assert team.wait(60.0) == 130
    assert not [p for p in pids if _alive(p)]
    assert "pid" not in team.stderr().split("stop requested", 1)[1]  # no child needed SIGKILL


def test_children_die_with_a_killed_launcher(processes: Processes, export_dir: Path) -> None:
    team = processes.start("team", [sys.executable, "-m", "stsr_ros.team", "--export", str(export_dir)])
    _wait_for(lambda: len(_agent_pids(team)) == 2, 30.0, "both agents", team)
    pids = [p[0] for p in _agent_pids(team).values()]
    os.kill(team.popen.pid, signal.SIGKILL)
    team.popen.wait(10.0)
    _wait_for(lambda: not [p for p in pids if _alive(p)], 20.0, "the orphaned agents to exit", team)


def test_launch_file_compiles_and_uses_the_launcher_team() -> None:
    source = (Path(__file__).parents[2] / "stsr_ros" / "launch" / "team.launch.py").read_text()
    compile(source, "team.launch.py", "exec")
    assert "team_members(export_dir, scenario)" in source
    assert 'executable="agent"' in source
    assert 'executable="sim"' in source


def test_killed_recorder_is_restarted_into_a_new_bag_and_the_first_is_kept(
    processes: Processes, export_dir: Path, tmp_path: Path
) -> None:
    from rosbags.rosbag2 import Reader

    from stsr_ros.bags import repair_bag

    bag, trace = tmp_path / "bag", tmp_path / "trace.jsonl"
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
            "4",
            "--seed",
            "5",
            "--step-period-s",
            "0.05",
            "--step-timeout-s",
            "0.1",
            "--with-recorder",
            str(bag),
            "--trace-file",
            str(trace),
        ],
    )
    _wait_for(lambda: trace.exists() and len(trace.read_text().splitlines()) > 20, 60.0, "the first steps", team)
    time.sleep(1.5)  # at least one flush of the first bag
    recorder = int(re.findall(r"\[team\] started recorder \(pid (\d+)\)", team.stderr())[0])
    os.kill(recorder, signal.SIGKILL)
    _wait_for(lambda: "recorder exited with code -9; restart 1/5" in team.stderr(), 10.0, "the restart", team)
    assert team.wait(120.0) == 0, team.output()
    first = repair_bag(bag)  # killed: what it flushed is still there
    assert first.messages > 0
    with Reader(tmp_path / "bag.1") as reader:  # the restarted recorder's bag, closed at the team's end
        topics = {c.topic for c in reader.connections if c.msgcount}
        assert reader.message_count > 0
    assert {"/episode", "/zealot_0/observation", "/zealot_0/action"} <= topics


def test_launch_errors_are_one_clear_line_and_exit_code_2(export_dir: Path, tmp_path: Path) -> None:
    """Both were tracebacks: the --agent-param check ran outside main's try, and a scenario error was not caught."""
    cases = {
        ("--agent-param", "log_throttle_s=1"): "--agent-param 'log_throttle_s=1' is not NAME:=VALUE",
        ("--scenario", "no_such_scenario"): "unknown scenario 'no_such_scenario'",
        ("--with-recorder", str(tmp_path)): f"--with-recorder {str(tmp_path)!r} already exists",
    }
    for extra, message in cases.items():
        done = subprocess.run(
            [sys.executable, "-m", "stsr_ros.team", "--export", str(export_dir), *extra],
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
        )
        assert done.returncode == 2, done.stderr
        assert done.stderr.startswith("error: "), done.stderr
        assert message in done.stderr, done.stderr
        assert "Traceback" not in done.stderr
