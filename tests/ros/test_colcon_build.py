"""``colcon build --base-paths msg_schemas`` as a Jazzy user runs it, and two processes talking with that build.

colcon (colcon-core, colcon-cmake, colcon-ros, colcon-bash from the dev extra) builds the interface package with
ament_cmake and the rosidl generators of the ros-jazzy-* wheels. The venv plays the part of the sourced
``/opt/ros/jazzy`` underlay (AMENT_PREFIX_PATH and CMAKE_PREFIX_PATH point at it); the checkout's msg_schemas/ is
copied to a temporary workspace so the build leaves nothing in the checkout. Then a talker and a listener, each
started by bash after ``source install/setup.bash``, exchange an AgentObservation; each says which stsr_msgs module
and typesupport libraries it loaded, which must be the colcon build's and not the venv's pip-installed copy.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import pytest

if TYPE_CHECKING:
    from conftest import Processes

pytestmark = pytest.mark.ros

REPO_ROOT = Path(__file__).resolve().parents[2]

_REPORT_LOADED = """
import json, stsr_msgs
def loaded():
    libs = {line.split()[-1] for line in open("/proc/self/maps") if "libstsr_msgs__" in line}
    return {"module": stsr_msgs.__file__, "libs": sorted(libs)}
"""

_LISTENER = (
    _REPORT_LOADED
    + """
import rclpy
from stsr_msgs.msg import AgentObservation
rclpy.init()
node = rclpy.create_node("colcon_listener")
received = []
node.create_subscription(AgentObservation, "/colcon_check", received.append, 10)
while not received:
    rclpy.spin_once(node, timeout_sec=0.1)
msg = received[0]
print(json.dumps({**loaded(), "agent_id": msg.agent_id, "agent_type": msg.agent_type, "step": msg.step,
                  "observation": [float(x) for x in msg.observation], "action_mask": [bool(x) for x in msg.action_mask],
                  "reward": msg.reward, "truncated": msg.truncated}), flush=True)
"""
)

_TALKER = (
    _REPORT_LOADED
    + """
import time, rclpy
from stsr_msgs.msg import AgentObservation
rclpy.init()
node = rclpy.create_node("colcon_talker")
publisher = node.create_publisher(AgentObservation, "/colcon_check", 10)
msg = AgentObservation(agent_id="stalker_0", agent_type="stalker", episode_id=4, step=17,
                       observation=[0.5, -1.25, 3.0], action_mask=[True, False, True], reward=0.75, truncated=True)
print(json.dumps(loaded()), flush=True)
while True:
    publisher.publish(msg)
    time.sleep(0.1)
"""
)


@pytest.fixture(scope="module")
def colcon_workspace(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A workspace holding msg_schemas/, built by `colcon build --base-paths msg_schemas` (install/ inside)."""
    workspace = tmp_path_factory.mktemp("colcon_ws")
    shutil.copytree(REPO_ROOT / "msg_schemas", workspace / "msg_schemas")
    venv_bin = str(Path(sys.executable).parent)
    env = {key: value for key, value in os.environ.items() if not key.startswith(("AMENT_", "CMAKE_", "COLCON_"))}
    env.update(
        PATH=f"{venv_bin}:{env.get('PATH', '/usr/bin:/bin')}",
        AMENT_PREFIX_PATH=sys.prefix,
        CMAKE_PREFIX_PATH=sys.prefix,
    )
    done = subprocess.run(
        [str(Path(venv_bin) / "colcon"), "build", "--base-paths", "msg_schemas", "--event-handlers", "console_direct-"],
        cwd=workspace,
        env=env,
        capture_output=True,
        text=True,
        timeout=420,
        check=False,
    )
    logs = "\n".join(p.read_text(errors="replace") for p in (workspace / "log").rglob("stderr.log"))
    assert done.returncode == 0, done.stdout + done.stderr + logs
    return workspace


def test_colcon_build_installs_the_interface_package(colcon_workspace: Path) -> None:
    install = colcon_workspace / "install"
    assert (install / "setup.bash").is_file()
    package = install / "stsr_msgs"
    for name in ("AgentObservation", "AgentAction", "EpisodeStatus", "AgentDiagnostics"):
        assert (package / "share" / "stsr_msgs" / "msg" / f"{name}.msg").is_file(), name
    assert (package / "share" / "ament_index" / "resource_index" / "packages" / "stsr_msgs").is_file()
    assert list((package / "lib").glob("libstsr_msgs__rosidl_typesupport_c.so"))
    assert list((package / "lib").glob("python3.11/site-packages/stsr_msgs/msg/_agent_observation.py"))


def test_messages_pass_between_two_processes_of_the_colcon_build(processes: Processes, colcon_workspace: Path) -> None:
    setup = colcon_workspace / "install" / "setup.bash"
    built = str(colcon_workspace / "install" / "stsr_msgs")

    def sourced(code: str) -> list[str]:
        return ["bash", "-c", f'source "{setup}" && exec "{sys.executable}" -c "$0"', code]

    listener = processes.start("listener", sourced(_LISTENER))
    talker = processes.start("talker", sourced(_TALKER))
    talker.wait_for_output("libs", 60.0)
    assert listener.wait(60.0) == 0, listener.output() + talker.output()
    heard = json.loads(listener.stdout().strip().splitlines()[-1])
    said = json.loads(talker.stdout().strip().splitlines()[-1])
    for side in (heard, said):
        assert side["module"].startswith(built), side  # not the venv's pip-installed stsr_msgs
        assert side["libs"], side
        assert all(lib.startswith(built) for lib in side["libs"]), side
    assert heard["agent_id"] == "stalker_0"
    assert heard["agent_type"] == "stalker"
    assert heard["step"] == 17
    assert heard["observation"] == [0.5, -1.25, 3.0]
    assert heard["action_mask"] == [True, False, True]
    assert heard["reward"] == 0.75
    assert heard["truncated"] is True
