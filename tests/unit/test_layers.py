"""The packages' layers point one way (tests/helpers/layers.py), and the robot runtime needs no torch or numba."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

from tests.helpers.layers import PACKAGES, build_graph, layer_violations, module_cycles

ROOT = Path(__file__).resolve().parents[2]


def test_the_tree_keeps_its_layers() -> None:
    assert [str(v) for v in layer_violations(build_graph())] == []


def _check_copy(tmp_path: Path, edits: dict[str, str]) -> dict[str, Any]:
    """The contract and cycle checks on a copy of the packages with ``edits`` (path -> line appended), in a fresh
    interpreter: ``{"violations": [...], "cycles": [[module, ...], ...]}``."""
    for package in PACKAGES:
        shutil.copytree(ROOT / package, tmp_path / package, ignore=shutil.ignore_patterns("__pycache__"))
    for path, line in edits.items():
        with (tmp_path / path).open("a") as file:
            file.write("\n" + line + "\n")
    script = textwrap.dedent("""
        import json
        from tests.helpers.layers import build_graph, layer_violations, module_cycles
        import stsr_ros
        assert stsr_ros.__file__.startswith(%r), stsr_ros.__file__
        graph = build_graph()
        print(json.dumps({"violations": [str(v) for v in layer_violations(graph)], "cycles": module_cycles(graph)}))
    """) % str(tmp_path)
    env = {"PYTHONPATH": f"{tmp_path}:{ROOT}", "PATH": "/usr/bin:/bin"}
    done = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120, check=False
    )
    assert done.returncode == 0, done.stderr
    return dict(json.loads(done.stdout))


def _violations_of_copy(tmp_path: Path, edits: dict[str, str]) -> list[str]:
    return list(_check_copy(tmp_path, edits)["violations"])


def test_a_forbidden_import_breaks_a_contract(tmp_path: Path) -> None:
    found = _violations_of_copy(
        tmp_path,
        {
            "stsr_ros/policy_runtime.py": "import torch",
            "stsr_ros/bags/reader.py": "def _late():\n    from sim_node.core import SkirmishCore",
            "sim_node/core/skirmish.py": "from stsr_ros.qos import ACTION_QOS",
            "stsr_ros/contract/__init__.py": "import onnxruntime",
            "stsr_train/config.py": "def _late():\n    from lab.grid import load_grid",
        },
    )
    assert found == [
        "sim_node.core.skirmish imports stsr_ros.qos: the simulator core sees only stsr_ros.contract",
        "stsr_ros.bags.reader imports sim_node.core: the robot side never imports the simulator or trainer",
        "stsr_ros.contract imports onnxruntime: the contract imports the standard library and numpy only",
        "stsr_ros.policy_runtime imports torch: the robot side never imports torch or numba",
        "stsr_train.config imports lab.grid: the product never imports the lab",
    ]


BLOCKED_IMPORTS = """
import importlib.abc, sys
BLOCKED = ("torch", "numba", "sim_node", "stsr_train")
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ImportError(f"blocked: {name}")
        return None
sys.meta_path.insert(0, Block())
import stsr_ros.contract, stsr_ros.policy_runtime, stsr_ros.export_manifest, stsr_ros.qos, stsr_ros.bag_schema
import stsr_ros.bags, stsr_ros.bags.reader, stsr_ros.bags.writer, stsr_ros.bags.transitions, stsr_ros.team
import stsr_ros.agent_node, stsr_ros.recorder_node
print(sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED))
"""


def test_the_robot_runtime_imports_with_torch_numba_and_the_simulator_blocked() -> None:
    done = subprocess.run(
        [sys.executable, "-c", BLOCKED_IMPORTS], capture_output=True, text=True, timeout=120, check=False
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


def test_the_architecture_picture_is_drawn_from_the_code() -> None:
    from tests.helpers.layers import BEGIN, END, mermaid_diagram

    page = (ROOT / "docs" / "ARCHITECTURE.md").read_text()
    drawn = page.split(BEGIN, 1)[1].split(END, 1)[0].strip()
    assert drawn == mermaid_diagram(build_graph()), "run `python -m tests.helpers.layers` to redraw it"


def test_the_parts_of_the_tree_import_each_other_without_cycles() -> None:
    from tests.helpers.layers import component_edges

    edges = component_edges(build_graph())
    reachable = {a: {b for x, b in edges if x == a} for a, _ in edges}
    for _ in reachable:  # enough rounds to close over every path
        reachable = {a: set(bs).union(*(reachable.get(b, set()) for b in bs)) for a, bs in reachable.items()}
    assert sorted(a for a, bs in reachable.items() if a in bs) == []


def test_no_two_modules_import_each_other() -> None:
    """Module level, inside one component too (the component picture cannot show envs <-> envs.workers)."""
    assert module_cycles(build_graph()) == []


def test_a_planted_module_cycle_is_found(tmp_path: Path) -> None:
    found = _check_copy(tmp_path, {"sim_node/errors.py": "def _late():\n    from sim_node.core import SkirmishCore"})
    planted = [set(c) for c in found["cycles"] if "sim_node.errors" in c]
    assert len(planted) == 1
    assert {"sim_node.core", "sim_node.errors"} <= planted[0]
