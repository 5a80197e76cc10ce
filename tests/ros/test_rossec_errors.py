"""Bad command lines give one clear line and exit code 2, never a traceback (issue 30: the first round's remaining
tracebacks: a wrong parameter type for the simulator, the agent or the recorder, a bad namespace remap)."""

from __future__ import annotations

import subprocess
import sys

import pytest

pytestmark = pytest.mark.ros


@pytest.mark.parametrize(
    ("module", "arguments", "message"),
    [
        (
            "sim_node.ros.sim_node",
            ["-p", "episodes:=abc"],
            "sim: parameter 'episodes' is of type int (default 1): Trying to set parameter 'episodes' to 'abc'",
        ),
        (
            "stsr_ros.agent_node",
            ["-p", "diagnostics_period_s:=abc"],
            "agent: parameter 'diagnostics_period_s' is of type double (default 1.0)",
        ),
        ("stsr_ros.agent_node", ["-p", "autostart:=7"], "agent: parameter 'autostart' is of type bool (default true)"),
        (
            "stsr_ros.agent_node",
            ["-r", "__ns:=/bad-name"],
            "agent: failed to initialize rcl: Couldn't parse remap rule",
        ),
        ("stsr_ros.recorder_node", ["-p", "output:=5"], "recorder: parameter 'output' is of type string"),
    ],
)
def test_a_bad_command_line_is_one_line_and_exit_code_2(module: str, arguments: list[str], message: str) -> None:
    """Failed on the code of 2026-12-20 with InvalidParameterTypeException / RCLError tracebacks."""
    done = subprocess.run(
        [sys.executable, "-m", module, "--ros-args", *arguments],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert done.returncode == 2, done.stdout + done.stderr
    assert message in done.stderr, done.stderr
    assert "Traceback" not in done.stderr
