"""One definition of a ROS node's parameters, read both by its ``declare_parameter`` calls and by its ``--help``.

A node module keeps a module-level tuple of :class:`ParameterSpec` and declares it with :func:`declare_parameters`;
its ``main()`` answers ``--help``/``-h`` with :func:`help_text` before ``rclpy.init``, so asking for help never starts
ROS (no context, no DDS participant) and the defaults shown are the ones the node declares::

    PARAMETERS = (ParameterSpec("policy", "", "Export directory."), ...)

    def main(args=None):
        argv = list(args) if args is not None else sys.argv
        if wants_help(argv):
            print(help_text("ros2 run stsr_ros agent", __doc__, PARAMETERS))
            return 0
        rclpy.init(args=argv)

This module imports nothing of ROS at import time (``rcl_interfaces`` only inside :func:`declare_parameters`).
"""

from __future__ import annotations

import textwrap
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

from stsr_ros.errors import ParameterTypeError

__all__ = [
    "AWAITING_CONFIGURE",
    "HELP_FLAGS",
    "ParameterSpec",
    "ParameterValue",
    "declare_parameters",
    "help_text",
    "parse_value",
    "shown_value",
    "wants_help",
]

ParameterValue = bool | int | float | str | list[str]
HELP_FLAGS = ("-h", "--help")
# The agent logs this at start-up with autostart false, once its lifecycle services exist; team.launch.py then
# configures it (read here so that the launch process does not import the agent node and onnxruntime).
AWAITING_CONFIGURE = "autostart is false: waiting for a lifecycle manager to configure this node"


@dataclass(frozen=True)
class ParameterSpec:
    """A ROS parameter: its name, its default (which also fixes its type) and what it means."""

    name: str
    default: ParameterValue
    description: str


class _DeclaringNode(Protocol):
    def declare_parameter(self, name: str, value: ParameterValue, descriptor: object) -> object: ...


def declare_parameters(node: _DeclaringNode, parameters: Sequence[ParameterSpec]) -> None:
    """Declare every parameter on ``node`` with its default and its description as the descriptor."""
    from rcl_interfaces.msg import ParameterDescriptor  # noqa: PLC0415 - ROS messages only once a node declares its parameters
    from rclpy.exceptions import InvalidParameterTypeException  # noqa: PLC0415 - as above

    for parameter in parameters:
        descriptor = ParameterDescriptor(description=parameter.description)
        try:
            node.declare_parameter(parameter.name, parameter.default, descriptor)
        except InvalidParameterTypeException as error:  # a command-line value of another type: one clear line
            shown = _shown(parameter.default)
            raise ParameterTypeError(
                f"parameter {parameter.name!r} is of type {_type_name(parameter.default)} (default {shown}): {error}; "
                f"write e.g. -p {parameter.name}:={shown}"
            ) from None


def wants_help(argv: Sequence[str]) -> bool:
    """Whether ``-h`` or ``--help`` is among the node's own arguments (outside a ``--ros-args ... --`` section)."""
    in_ros_args = False
    for argument in argv[1:]:
        if argument == "--ros-args":
            in_ros_args = True
        elif argument == "--" and in_ros_args:
            in_ros_args = False
        elif not in_ros_args and argument in HELP_FLAGS:
            return True
    return False


def shown_value(value: ParameterValue) -> str:
    """A value as written on a command line (``true``, ``1.5``, ``''`` for the empty string)."""
    return _shown(value)


def parse_value(parameter: ParameterSpec, text: str) -> ParameterValue:
    """``text`` (a launch argument, a ``NAME:=VALUE`` flag) as a value of ``parameter``'s type, or a ``ValueError``
    naming the parameter, the text and the type expected. ``''`` as shown by :func:`shown_value` is the empty
    string; a string[] is given as ``[a, b]``."""
    default = parameter.default
    if isinstance(default, bool):
        lowered = text.strip().lower()
        if lowered not in {"true", "false"}:
            raise ValueError(f"parameter {parameter.name!r} is a bool: give true or false, not {text!r}")
        return lowered == "true"
    if isinstance(default, str):
        return "" if text in {"''", '""'} else text
    if isinstance(default, list):
        inner = text.strip()
        if not (inner.startswith("[") and inner.endswith("]")):
            raise ValueError(f"parameter {parameter.name!r} is a string[]: write [a, b], not {text!r}")
        return [item.strip().strip("'\"") for item in inner[1:-1].split(",") if item.strip()]
    try:
        return type(default)(text)
    except ValueError:
        raise ValueError(
            f"parameter {parameter.name!r} is a{'n int' if isinstance(default, int) else ' double'}: {text!r} is "
            "not one"
        ) from None


def _shown(value: ParameterValue) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"  # as ROS writes it on the command line
    if isinstance(value, str):
        return repr(value) if value == "" else value
    if isinstance(value, list):
        return "[" + ", ".join(repr(item) for item in value) + "]"
    return str(value)


def _type_name(value: ParameterValue) -> str:
    if isinstance(value, list):
        return "string[]"
    return {bool: "bool", int: "int", float: "double", str: "string"}[type(value)]


def help_text(program: str, summary: str, parameters: Sequence[ParameterSpec], width: int = 100) -> str:
    """The ``--help`` page: usage, the summary, then every parameter as ``name (type, default ...): meaning``."""
    lines = [
        f"usage: {program} [--ros-args -p NAME:=VALUE ... -r __ns:=/NAMESPACE]",
        "",
        summary.strip(),
        "",
        "parameters (set with --ros-args -p NAME:=VALUE):",
    ]
    for parameter in parameters:
        head = f"  {parameter.name} ({_type_name(parameter.default)}, default {_shown(parameter.default)})"
        lines.append(head)
        lines += textwrap.wrap(parameter.description, width=width, initial_indent="      ", subsequent_indent="      ")
    return "\n".join(lines)
