"""The layers of the tree as import contracts, checked on grimp's import graph (function-level imports included).

From the bottom up (docs/ARCHITECTURE.md):

1. ``stsr_ros.contract``: the team/type specs, the step output and the TeamEnv protocol; standard library and numpy.
2. ``stsr_ros``: the robot side (ONNX runtime, manifest, QoS, nodes, bag schema and tools); never the simulator, the
   trainer, torch or numba.
3. ``sim_node``: the simulator; outside ``sim_node.ros`` it sees only the contract of ``stsr_ros`` and no ROS at all;
   never the trainer.
4. ``stsr_train``: the trainer, on top of the product.
5. ``lab``: the tooling that runs our experiments (grids, campaigns, results pages, git commits of artefacts), not in
   the wheel; it imports the product, and the product (``stsr_ros``, ``sim_node``, ``stsr_train``) never imports it.
"""

from __future__ import annotations

import sys
from collections.abc import Iterable
from dataclasses import dataclass

import grimp

__all__ = [
    "PACKAGES",
    "PRODUCT",
    "Violation",
    "build_graph",
    "component",
    "component_edges",
    "layer_violations",
    "mermaid_diagram",
    "module_cycles",
]

PACKAGES = ("stsr_ros", "sim_node", "stsr_train", "lab")
PRODUCT = ("stsr_ros", "sim_node", "stsr_train")
ROS_MODULES = ("rclpy", "stsr_msgs", "rcl_interfaces", "lifecycle_msgs", "std_msgs", "builtin_interfaces")


@dataclass(frozen=True)
class Violation:
    importer: str
    imported: str
    rule: str

    def __str__(self) -> str:
        return f"{self.importer} imports {self.imported}: {self.rule}"


def build_graph(packages: Iterable[str] = PACKAGES) -> grimp.ImportGraph:
    return grimp.build_graph(*packages, include_external_packages=True, cache_dir=None)


def _top(module: str) -> str:
    return module.split(".", 1)[0]


def _inside(module: str, package: str) -> bool:
    return module == package or module.startswith(package + ".")


def layer_violations(graph: grimp.ImportGraph) -> list[Violation]:
    """Every direct import that breaks a rule of the module docstring."""
    stdlib = set(sys.stdlib_module_names) | {"__future__"}
    found: list[Violation] = []
    for importer in sorted(graph.modules):
        top = _top(importer)
        if top not in PACKAGES:
            continue
        for imported in sorted(graph.find_modules_directly_imported_by(importer)):
            other = _top(imported)
            if top in PRODUCT and other == "lab":
                found.append(Violation(importer, imported, "the product never imports the lab"))
            elif _inside(importer, "stsr_ros.contract") and other not in stdlib | {"numpy"}:
                found.append(Violation(importer, imported, "the contract imports the standard library and numpy only"))
            elif top == "stsr_ros" and other in ("sim_node", "stsr_train"):
                found.append(Violation(importer, imported, "the robot side never imports the simulator or trainer"))
            elif top == "stsr_ros" and other in ("torch", "numba"):
                found.append(Violation(importer, imported, "the robot side never imports torch or numba"))
            elif top == "sim_node" and other == "stsr_train":
                found.append(Violation(importer, imported, "the simulator never imports the trainer"))
            elif top == "sim_node" and not _inside(importer, "sim_node.ros"):
                if other == "stsr_ros" and not _inside(imported, "stsr_ros.contract"):
                    found.append(Violation(importer, imported, "the simulator core sees only stsr_ros.contract"))
                elif other in ROS_MODULES:
                    found.append(Violation(importer, imported, "only sim_node.ros imports ROS"))
    return found


def module_cycles(graph: grimp.ImportGraph) -> list[tuple[str, ...]]:
    """Every set of the tree's modules that import each other in a circle (function-level imports included), each
    sorted, the list sorted: the strongly connected components of more than one module (Tarjan's algorithm)."""
    modules = sorted(m for m in graph.modules if _top(m) in PACKAGES)
    imports = {m: sorted(i for i in graph.find_modules_directly_imported_by(m) if _top(i) in PACKAGES) for m in modules}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[tuple[str, ...]] = []

    def visit(module: str) -> None:  # recursion depth is the longest import chain: a few dozen modules
        index[module] = low[module] = len(index)
        stack.append(module)
        on_stack.add(module)
        for imported in imports[module]:
            if imported not in index:
                visit(imported)
                low[module] = min(low[module], low[imported])
            elif imported in on_stack:
                low[module] = min(low[module], index[imported])
        if low[module] == index[module]:
            component = []
            while True:
                top = stack.pop()
                on_stack.discard(top)
                component.append(top)
                if top == module:
                    break
            if len(component) > 1:
                found.append(tuple(sorted(component)))

    for module in modules:
        if module not in index:
            visit(module)
    return sorted(found)


def component(module: str) -> str:
    """The box a module is drawn in: a package's sub-folder, or its top-level modules together."""
    parts = module.split(".")
    if parts[0] == "lab":
        return "lab"
    if parts[0] == "stsr_ros":
        if len(parts) > 1 and parts[1] in ("contract", "bags", "robot_io"):
            return f"stsr_ros.{parts[1]}"
        if len(parts) > 1 and parts[1] in ("_params", "sim_parameters"):
            return "stsr_ros (node parameters)"
        nodes = ("agent_node", "recorder_node", "team", "launch")
        return "stsr_ros (nodes)" if len(parts) > 1 and parts[1] in nodes else "stsr_ros (runtime)"
    if parts[0] == "sim_node":
        if len(parts) > 1 and parts[1] in ("core", "scenarios", "ros", "errors"):
            return f"sim_node.{parts[1]}"
        return "sim_node (faces)"
    if len(parts) == 2 and parts[1] == "__main__":
        return "stsr_train.cli"
    if len(parts) > 2 or (len(parts) == 2 and parts[1] in ("cli", "envs")):
        return f"stsr_train.{parts[1]}"
    return "stsr_train (config, errors)"


def component_edges(graph: grimp.ImportGraph) -> list[tuple[str, str]]:
    edges = set()
    for importer in graph.modules:
        if _top(importer) not in PACKAGES:
            continue
        for imported in graph.find_modules_directly_imported_by(importer):
            if _top(imported) in PACKAGES and component(importer) != component(imported):
                edges.add((component(importer), component(imported)))
    return sorted(edges)


def mermaid_diagram(graph: grimp.ImportGraph) -> str:
    """The packages and their import arrows as a Mermaid flowchart (docs/ARCHITECTURE.md embeds it)."""
    edges = component_edges(graph)
    names = sorted({n for edge in edges for n in edge})
    ids = {name: "n" + str(i) for i, name in enumerate(names)}
    lines = ["```mermaid", "flowchart BT"]
    for package in PACKAGES:
        lines.append(f"  subgraph {package}")
        lines += [f'    {ids[n]}["{n}"]' for n in names if n.startswith(package)]
        lines.append("  end")
    lines += [f"  {ids[a]} --> {ids[b]}" for a, b in edges]
    lines.append("```")
    return "\n".join(lines)


BEGIN, END = "<!-- layers:begin (python -m tests.helpers.layers) -->", "<!-- layers:end -->"


def main() -> int:
    """Rewrite the diagram between the markers of docs/ARCHITECTURE.md from the code."""
    from pathlib import Path

    page = Path(__file__).resolve().parents[2] / "docs" / "ARCHITECTURE.md"
    text = page.read_text()
    head, _, rest = text.partition(BEGIN)
    _, _, tail = rest.partition(END)
    page.write_text(f"{head}{BEGIN}\n{mermaid_diagram(build_graph())}\n{END}{tail}")
    print(f"wrote {page}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
