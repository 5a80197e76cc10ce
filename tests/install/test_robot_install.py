"""What a robot installs: the project's `ros` extra (and the stsr_msgs wheel) into a fresh venv, with no torch, numba
or pettingzoo, and an agent node starts there. The ROS wheels come from PyPI (pip's cache makes a rerun fast)."""

from __future__ import annotations

import os
import subprocess
import sys
import venv
from pathlib import Path

import pytest

pytestmark = pytest.mark.install

REPO = Path(__file__).resolve().parents[2]
NOT_ON_A_ROBOT = ("torch", "numba", "pettingzoo", "gymnasium")
"""The trainer's and the simulator's stacks (the one wheel holds their code, which a robot never imports)."""


def _run(command: list[str], cwd: Path, timeout: float) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    return subprocess.run(command, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout, check=False)


@pytest.fixture(scope="module")
def robot_venv(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A fresh venv holding the wheels of the project (with its `ros` extra) and of stsr_msgs, nothing else."""
    root = tmp_path_factory.mktemp("robot")
    wheels = root / "wheels"
    build = [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(wheels)]
    for source in (REPO, REPO / "msg_schemas"):  # built with this venv's build tools, as `make install` builds them
        done = _run([*build, str(source)], root, timeout=900)
        assert done.returncode == 0, done.stderr[-3000:]
    (project,) = wheels.glob("stsr-*.whl")
    (messages,) = wheels.glob("stsr_msgs_interfaces-*.whl")
    env_dir = root / "venv"
    venv.create(env_dir)  # no pip of its own: this venv's pip installs into it (--python), skipping ensurepip
    python = env_dir / "bin" / "python"
    # --no-compile: bytecode is written on first import instead (what is installed is the same).
    install = [sys.executable, "-m", "pip", "--python", str(python), "install", "-q", "--no-compile"]
    done = _run([*install, f"{project}[ros]", str(messages)], root, timeout=1200)
    if done.returncode != 0 and "Could not find a version" in done.stderr:
        pytest.skip(f"the ROS wheels are not reachable from here (PyPI): {done.stderr.strip()[-300:]}")
    assert done.returncode == 0, done.stderr[-3000:]
    return python


def test_the_robot_set_holds_no_trainer_or_simulator_stack(robot_venv: Path, tmp_path: Path) -> None:
    check = f"import importlib.util as u; print([m for m in {NOT_ON_A_ROBOT!r} if u.find_spec(m)])"
    done = _run([str(robot_venv), "-c", check], tmp_path, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


def test_an_agent_starts_from_the_robot_set(robot_venv: Path, tmp_path: Path) -> None:
    done = _run([str(robot_venv), "-m", "stsr_ros.agent_node", "--help"], tmp_path, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "policy (string" in done.stdout
    runtime = "import stsr_ros.policy_runtime, stsr_ros.team, stsr_ros.recorder_node, stsr_msgs.msg; print('ok')"
    done = _run([str(robot_venv), "-c", runtime], tmp_path, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "ok"
