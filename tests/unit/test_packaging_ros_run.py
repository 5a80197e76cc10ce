"""`ros2 run <pkg> <exe>` and `ros2 launch stsr_ros team.launch.py` resolve, in the editable venv and in a regular
install.

There is no ros2cli here, so the test resolves executables the way ros2run does it
(ros2run/api/__init__.py, Jazzy): ``ament_index_python.get_package_prefix(pkg)``, then every executable file under
``<prefix>/lib/<pkg>/`` (folders starting with '.' skipped) whose basename is the executable name, exactly one.
Launch files the way ros2launch does it (``get_share_file_path_from_package``, Jazzy):
``get_package_share_directory(pkg)``, then every file under it whose basename is the file name, exactly one.
"""

from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
from collections.abc import Callable
from importlib.metadata import distribution
from pathlib import Path

import pytest
from ament_index_python.packages import get_package_prefix, get_package_share_directory

pytestmark = pytest.mark.slow  # builds and installs the wheel: make test-fast skips this file

REPO = Path(__file__).resolve().parents[2]

# (ROS package, executable, console script, entry point): the contract between ros_resources/ and pyproject.toml.
EXECUTABLES = [
    ("stsr_ros", "agent", "stsr-agent", "stsr_ros.agent_node:main"),
    ("stsr_ros", "team", "stsr-team", "stsr_ros.team:main"),
    ("stsr_ros", "recorder", "stsr-recorder", "stsr_ros.recorder_node:main"),
    ("sim_node", "sim", "stsr-sim", "sim_node.ros.sim_node:main"),
]


# (ROS package, launch file): what `ros2 launch <pkg> <file>` must find under share/<pkg>/, and its source.
LAUNCH_FILES = [("stsr_ros", "team.launch.py", REPO / "stsr_ros" / "launch" / "team.launch.py")]


class ResolutionError(Exception):
    """ros2run would fail to pick one executable, or ros2launch one launch file."""


def _with_ament_prefix_path(ament_prefix_path: str, lookup: Callable[[str], str], package: str) -> str:
    old = os.environ.get("AMENT_PREFIX_PATH")
    os.environ["AMENT_PREFIX_PATH"] = ament_prefix_path
    try:
        return lookup(package)
    finally:
        if old is None:
            del os.environ["AMENT_PREFIX_PATH"]
        else:
            os.environ["AMENT_PREFIX_PATH"] = old


def resolve_launch_file_like_ros2launch(package: str, file_name: str, ament_prefix_path: str) -> Path:
    """The file `ros2 launch package file_name` would load with this AMENT_PREFIX_PATH."""
    share = _with_ament_prefix_path(ament_prefix_path, get_package_share_directory, package)
    candidates = [os.path.join(root, name) for root, _, files in os.walk(share) for name in files if name == file_name]
    if len(candidates) != 1:
        raise ResolutionError(f"{package} {file_name}: {len(candidates)} candidates {candidates!r} under {share!r}")
    return Path(candidates[0])


def resolve_like_ros2run(package: str, executable: str, ament_prefix_path: str) -> Path:
    """The path `ros2 run package executable` would run with this AMENT_PREFIX_PATH."""
    prefix = _with_ament_prefix_path(ament_prefix_path, get_package_prefix, package)
    base = os.path.join(prefix, "lib", package)
    candidates: list[str] = []
    for dirpath, dirnames, filenames in os.walk(base):
        dirnames[:] = sorted(d for d in dirnames if not d.startswith("."))
        for filename in sorted(filenames):
            path = os.path.join(dirpath, filename)
            if os.access(path, os.X_OK) and filename == executable:
                candidates.append(path)
    if len(candidates) != 1:
        raise ResolutionError(f"{package} {executable}: {len(candidates)} candidates {candidates!r} under {base!r}")
    return Path(candidates[0])


@pytest.fixture(scope="module")
def regular_prefix(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The project built as a wheel and installed (no deps) into a throwaway prefix, as a non-editable user would."""
    root = tmp_path_factory.mktemp("regular")
    wheel_dir = root / "wheels"
    pip = [sys.executable, "-m", "pip"]
    subprocess.run(
        [*pip, "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(wheel_dir), str(REPO)],
        check=True,
        timeout=300,
    )
    (wheel,) = wheel_dir.glob("stsr-*.whl")
    prefix = root / "prefix"
    # --ignore-installed: without it pip uninstalls the venv's own (editable) stsr before installing into --prefix.
    subprocess.run(
        [*pip, "install", "--no-deps", "--ignore-installed", "--no-compile", "-q", "--prefix", str(prefix), str(wheel)],
        check=True,
        timeout=300,
    )
    return prefix


def test_console_scripts_match_the_shims() -> None:
    entry_points = {ep.name: ep.value for ep in distribution("stsr").entry_points if ep.group == "console_scripts"}
    for package, executable, script, target in EXECUTABLES:
        assert entry_points.get(script) == target, (package, executable)
        shim = (REPO / "ros_resources" / "lib" / package / executable).read_text()
        assert f'/../../bin/{script}"' in shim


@pytest.mark.parametrize(("package", "executable", "script", "target"), EXECUTABLES)
def test_editable_venv_resolves(package: str, executable: str, script: str, target: str) -> None:
    path = resolve_like_ros2run(package, executable, sys.prefix)
    assert path == Path(sys.prefix) / "lib" / package / executable
    assert path.read_bytes() == (REPO / "ros_resources" / "lib" / package / executable).read_bytes(), (
        "the installed shim is stale: re-run `make install`"
    )
    console_script = path.parent / "../../bin" / script
    assert os.access(console_script, os.X_OK)
    module, function = target.split(":")
    assert f"from {module} import {function}" in console_script.read_text()
    assert (Path(sys.prefix) / "share" / package / "package.xml").read_text().count(f"<name>{package}</name>") == 1


@pytest.mark.parametrize(("package", "executable", "script", "target"), EXECUTABLES)
def test_regular_install_resolves_and_execs_its_console_script(
    regular_prefix: Path, package: str, executable: str, script: str, target: str
) -> None:
    # The throwaway prefix comes first, as a sourced overlay would.
    path = resolve_like_ros2run(package, executable, f"{regular_prefix}{os.pathsep}{sys.prefix}")
    assert path == regular_prefix / "lib" / package / executable
    scripts_dir = Path(sysconfig.get_path("scripts", vars={"base": str(regular_prefix)}))
    console_script = scripts_dir / script
    assert f"from {target.split(':', maxsplit=1)[0]} import" in console_script.read_text()

    # Swap the console script of the throwaway install for a probe, to see the shim exec it with ros2run's args.
    console_script.write_text('#!/bin/sh\necho "probe $0 $*"\n')
    result = subprocess.run(
        [str(path), "--ros-args", "-r", "__ns:=/stalker_0"], capture_output=True, text=True, timeout=30, check=True
    )
    assert result.stdout.strip().endswith(f"/bin/{script} --ros-args -r __ns:=/stalker_0")


def test_shim_names_the_fix_when_the_console_script_is_missing(tmp_path: Path) -> None:
    shim = tmp_path / "lib" / "stsr_ros" / "team"
    shim.parent.mkdir(parents=True)
    shim.write_bytes((REPO / "ros_resources" / "lib" / "stsr_ros" / "team").read_bytes())
    shim.chmod(0o755)
    result = subprocess.run([str(shim)], capture_output=True, text=True, timeout=30, check=False)
    assert result.returncode == 127
    assert "console script" in result.stderr
    assert "make install" in result.stderr


def test_unknown_executable_does_not_resolve() -> None:
    with pytest.raises(ResolutionError, match=r"stsr_ros trainer: 0 candidates"):
        resolve_like_ros2run("stsr_ros", "trainer", sys.prefix)


@pytest.mark.parametrize(("package", "file_name", "source"), LAUNCH_FILES)
def test_editable_venv_resolves_the_launch_file(package: str, file_name: str, source: Path) -> None:
    path = resolve_launch_file_like_ros2launch(package, file_name, sys.prefix)
    assert path == Path(sys.prefix) / "share" / package / "launch" / file_name
    assert path.read_bytes() == source.read_bytes(), "the installed launch file is stale: re-run `make install`"


@pytest.mark.parametrize(("package", "file_name", "source"), LAUNCH_FILES)
def test_regular_install_resolves_the_launch_file(
    regular_prefix: Path, package: str, file_name: str, source: Path
) -> None:
    path = resolve_launch_file_like_ros2launch(package, file_name, f"{regular_prefix}{os.pathsep}{sys.prefix}")
    assert path == regular_prefix / "share" / package / "launch" / file_name
    assert path.read_bytes() == source.read_bytes()


def test_unknown_launch_file_does_not_resolve() -> None:
    with pytest.raises(ResolutionError, match=r"stsr_ros robots.launch.py: 0 candidates"):
        resolve_launch_file_like_ros2launch("stsr_ros", "robots.launch.py", sys.prefix)


def test_regular_install_carries_the_native_policy_source(regular_prefix: Path) -> None:
    """The wheel holds stsr_ros/native/policy_step.c, which the robot's default backend compiles on first use."""
    site = Path(sysconfig.get_path("purelib", vars={"base": str(regular_prefix)}))
    installed = site / "stsr_ros" / "native" / "policy_step.c"
    assert installed.read_bytes() == (REPO / "stsr_ros" / "native" / "policy_step.c").read_bytes()


def test_the_wheel_holds_the_product_and_not_the_lab(regular_prefix: Path) -> None:
    """The lab (grids, campaigns, results pages, git commits of artefacts) stays in the checkout."""
    site = Path(sysconfig.get_path("purelib", vars={"base": str(regular_prefix)}))
    assert sorted(p.name for p in site.iterdir() if (p / "__init__.py").is_file()) == [
        "sim_node",
        "stsr_ros",
        "stsr_train",
    ]
