"""The world's markers of a bag (``/world/markers``, visualization_msgs/MarkerArray) as frames to draw.

Reads with rosbags only (no ROS): each MarkerArray becomes a :class:`MarkerFrame` holding, per unit, its position,
radius, colour and label and the arrow to its target, plus the episode and step of the ``status`` marker that the
simulator writes into every array (``sim_node/ros/markers.py``).
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from stsr_ros import bag_schema
from stsr_ros.bags.errors import BagContentError
from stsr_ros.bags.reader import open_reader
from stsr_ros.topics import MARKERS, MARKERS_TYPE

__all__ = ["MarkerFrame", "MarkerUnit", "marker_frames"]

_STATUS = re.compile(r"^(?P<scenario>\S+) episode (?P<episode>\d+) step (?P<step>\d+)$")
_ADD, _DELETE = 0, 2


@dataclass
class MarkerUnit:
    x: float
    y: float
    radius: float
    color: tuple[float, float, float, float]
    label: str = ""
    target: tuple[float, float] | None = None
    target_color: tuple[float, float, float, float] = (1.0, 1.0, 0.0, 1.0)


@dataclass
class MarkerFrame:
    scenario: str
    episode: int
    step: int
    units: dict[int, MarkerUnit] = field(default_factory=dict)


def marker_frames(bag: Path) -> Iterator[MarkerFrame]:
    """Every MarkerArray of the bag's ``/world/markers`` in recording order, as frames."""
    typestore = bag_schema.stsr_typestore()
    reader = open_reader(Path(bag))
    try:
        connections = [c for c in reader.connections if c.topic == MARKERS and c.msgtype == MARKERS_TYPE]
        if not connections:
            raise BagContentError(
                f"bag {str(bag)!r} has no {MARKERS!r} topic of type {MARKERS_TYPE!r}; record the simulator's markers "
                "(sim node parameter markers:=true, the default) to render an episode"
            )
        for connection, _, raw in reader.messages(connections=connections):
            array: Any = typestore.deserialize_cdr(raw, connection.msgtype)
            frame = MarkerFrame("", -1, -1)
            for marker in array.markers:
                color = (marker.color.r, marker.color.g, marker.color.b, marker.color.a)
                if marker.ns == "status":
                    found = _STATUS.match(marker.text)
                    if found:
                        frame.scenario = found["scenario"]
                        frame.episode, frame.step = int(found["episode"]), int(found["step"])
                elif marker.ns == "units":
                    position = marker.pose.position
                    frame.units[marker.id] = MarkerUnit(position.x, position.y, marker.scale.x / 2, color)
                elif marker.ns == "labels" and marker.id in frame.units:
                    frame.units[marker.id].label = marker.text
                elif marker.ns == "targets" and marker.id in frame.units and marker.action == _ADD and marker.points:
                    frame.units[marker.id].target = (marker.points[-1].x, marker.points[-1].y)
                    frame.units[marker.id].target_color = color
            if frame.episode >= 0:
                yield frame
    finally:
        reader.close()
