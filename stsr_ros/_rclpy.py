"""The one place ``stsr_ros`` imports rclpy and stsr_msgs, so that a missing ROS install fails with the fix.

Node modules import ROS through here, never directly (isort would put a direct ``import rclpy`` above this guard)::

    from stsr_ros._rclpy import msg, rclpy

    class AgentNode(rclpy.node.Node): ...

The submodules imported below are usable as attributes (``rclpy.node``, ``rclpy.qos``, ...). Importing this module
also sets ``AMENT_PREFIX_PATH`` to ``sys.prefix`` when it is unset: the pip-installed ROS packages (stsr_msgs, and
the ament index markers of stsr_ros and sim_node) live under ``sys.prefix``, and ament_index lookups find nothing
without it. A value the user set is never changed.
"""

from __future__ import annotations

import os
import sys

from stsr_ros.errors import RosNotInstalledError

__all__ = ["INSTALL_HINT", "RosNotInstalledError", "msg", "rclpy"]

INSTALL_HINT = (
    "in the STSR checkout run `make install` (it creates .venv with everything), or in your own environment run "
    "`pip install -e '.[ros]'` and then `pip install ./msg_schemas`; on a ROS 2 Jazzy install you can instead "
    "build msg_schemas with colcon and source its install/setup.bash"
)


def _missing(what: str, error: ImportError) -> RosNotInstalledError:
    return RosNotInstalledError(
        f"stsr_ros needs {what}, which cannot be imported by {sys.executable!r} ({error}). "
        f"To install it, {INSTALL_HINT}."
    )


os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)

try:
    import rclpy
    import rclpy.executors
    import rclpy.node
    import rclpy.qos
    import rclpy.serialization
except ImportError as error:
    raise _missing("rclpy (ROS 2 Jazzy)", error) from error

try:
    from stsr_msgs import msg
except ImportError as error:
    raise _missing("the stsr_msgs interfaces (msg_schemas/)", error) from error
