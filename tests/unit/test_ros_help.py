"""`--help` / `-h` of every ROS executable: its parameters with their defaults and meaning, exit 0, and ROS never
started (no ``rclpy.init``), which works in any clone, with or without the ROS 2 command-line clients."""

from __future__ import annotations

import subprocess
import sys

import pytest

from stsr_ros._params import ParameterSpec, help_text, wants_help

NODE_MODULES = ["stsr_ros.agent_node", "stsr_ros.recorder_node", "sim_node.ros.sim_node"]


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (["agent", "--help"], True),
        (["agent", "-h"], True),
        (["agent", "--ros-args", "-p", "policy:=x", "--", "-h"], True),
        (["agent", "--ros-args", "-p", "policy:=x"], False),
        (["agent", "--ros-args", "-r", "--help"], False),  # inside --ros-args it belongs to ROS, not to us
        (["--help"], False),  # argv[0] is the program
        (["agent"], False),
    ],
)
def test_wants_help_reads_only_the_node_arguments(argv: list[str], expected: bool) -> None:
    assert wants_help(argv) is expected


def test_help_text_lists_type_default_and_meaning() -> None:
    text = help_text(
        "ros2 run p exe",
        "What it does.",
        (
            ParameterSpec("policy", "", "Export directory."),
            ParameterSpec("autostart", True, "Configure at start."),
            ParameterSpec("topics", [""], "Topics."),
            ParameterSpec("period_s", 0.5, "Seconds."),
            ParameterSpec("threads", 1, "Threads."),
        ),
    )
    assert text.splitlines()[:3] == [
        "usage: ros2 run p exe [--ros-args -p NAME:=VALUE ... -r __ns:=/NAMESPACE]",
        "",
        "What it does.",
    ]
    for line in [
        "  policy (string, default '')",
        "  autostart (bool, default true)",
        "  topics (string[], default [''])",
        "  period_s (double, default 0.5)",
        "  threads (int, default 1)",
        "      Export directory.",
    ]:
        assert line in text.splitlines(), line


@pytest.mark.parametrize("module", NODE_MODULES)
def test_every_node_answers_help_without_starting_ros(module: str) -> None:
    imported = __import__(module, fromlist=["PARAMETERS"])
    # A domain id rclpy.init cannot parse: if --help started ROS, the process would fail.
    env = {"ROS_DOMAIN_ID": "not-a-domain", "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "PATH": "/usr/bin:/bin"}
    done = subprocess.run(
        [sys.executable, "-m", module, "--help"], capture_output=True, text=True, timeout=120, env=env, check=False
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert done.stdout.startswith("usage: ros2 run ")
    for parameter in imported.PARAMETERS:
        assert f"  {parameter.name} (" in done.stdout, parameter.name


def test_rclpy_init_really_fails_with_that_domain_id() -> None:
    """The check above means something: with that domain id, starting the simulator node fails."""
    env = {"ROS_DOMAIN_ID": "not-a-domain", "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "PATH": "/usr/bin:/bin"}
    done = subprocess.run(
        [sys.executable, "-m", "sim_node.ros.sim_node", "--ros-args", "-p", "start_timeout_s:=0.1"],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
        check=False,
    )
    assert done.returncode != 0, done.stdout + done.stderr
    assert "ROS_DOMAIN_ID is not an integral number" in done.stderr


def test_team_help_shows_every_default() -> None:
    done = subprocess.run(
        [sys.executable, "-m", "stsr_ros.team", "--help"], capture_output=True, text=True, timeout=60, check=False
    )
    assert done.returncode == 0, done.stderr
    flat = " ".join(done.stdout.split())
    for text in ["(default: 1)", "(default: 60.0)", "(default: 5)", "(default: 5.0)"]:
        assert text in flat, text
