"""Without rclpy or stsr_msgs, importing the ROS side of stsr_ros fails with the command that installs them."""

from __future__ import annotations

import os
import re
import subprocess
import sys

import pytest

# `sys.modules[name] = None` makes `import name` fail as if the package were not installed.
BLOCK_AND_IMPORT = "import sys; sys.modules[{blocked!r}] = None; import stsr_ros._rclpy"


@pytest.mark.parametrize(
    ("blocked", "named"), [("rclpy", r"rclpy \(ROS 2 Jazzy\)"), ("stsr_msgs", r"the stsr_msgs interfaces")]
)
def test_missing_ros_names_the_install_command(blocked: str, named: str) -> None:
    result = subprocess.run(
        [sys.executable, "-c", BLOCK_AND_IMPORT.format(blocked=blocked)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert result.returncode == 1
    last_line = result.stderr.strip().splitlines()[-1]
    assert last_line.startswith("stsr_ros.errors.RosNotInstalledError: stsr_ros needs ")

    assert re.search(named, last_line)
    assert "`make install`" in last_line
    assert "pip install -e '.[ros]'" in last_line
    assert "pip install ./msg_schemas" in last_line


def test_the_bag_schema_does_not_need_rclpy() -> None:
    code = "import sys; sys.modules['rclpy'] = None; import stsr_ros.bag_schema as b; b.stsr_typestore(); print('ok')"
    env = {k: v for k, v in os.environ.items() if k != "AMENT_PREFIX_PATH"}
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=False, env=env
    )
    assert result.stdout.strip() == "ok", result.stderr
