"""The world as visualization_msgs/MarkerArray on ``/world/markers``: what RViz and Foxglove draw of an episode.

One array per step, in the ``map`` frame: per unit a cylinder (namespace ``units``: allies blue, opponents red, a
darker shade per unit kind, faded when dead; diameter = the unit's size), a label (``labels``: name and health
percent) and, where the unit was commanded to attack or heal in the last step, an arrow to its target (``targets``:
yellow for attacks, green for heals; DELETE when it has none). A ``status`` text marker says ``<scenario> episode
<e> step <s>``, so a bag's markers alone tell which frame belongs to which episode (``bag-report --render``).
"""

from __future__ import annotations

from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from sim_node.core import SkirmishCore, describe_world
from stsr_ros import topics

__all__ = ["STATUS_PREFIX", "WorldMarkers"]

STATUS_PREFIX = "episode"
_ALLY = (0.20, 0.45, 0.95)
_OPPONENT = (0.90, 0.25, 0.20)
_ATTACK = ColorRGBA(r=1.0, g=0.85, b=0.1, a=0.9)
_HEAL = ColorRGBA(r=0.2, g=0.9, b=0.3, a=0.9)


def _color(team: int, kind: int, n_kinds: int, alive: bool) -> ColorRGBA:
    r, g, b = _ALLY if team == 0 else _OPPONENT
    shade = 1.0 - 0.35 * kind / max(n_kinds - 1, 1)
    return ColorRGBA(r=r * shade, g=g * shade, b=b * shade, a=0.9 if alive else 0.15)


class WorldMarkers:
    """The marker array of world 0 of a core, built once and updated in place each step (building rosidl messages
    is what costs; a 57-unit world's 172 markers are refreshed, not rebuilt)."""

    def __init__(self, core: SkirmishCore, scenario: str) -> None:
        self.core = core
        self.scenario = scenario
        self.world = world = describe_world(core.scenario)
        self._status = self._marker("status", 0, Marker.TEXT_VIEW_FACING)
        self._status.pose.position.x, self._status.pose.position.y = world.width / 2, world.height + 1.0
        self._status.scale.z = 1.0
        self._status.color = ColorRGBA(r=1.0, g=1.0, b=1.0, a=1.0)
        self._bodies, self._labels, self._arrows = [], [], []
        self._colors: list[tuple[ColorRGBA, ColorRGBA]] = []
        for u, unit in enumerate(world.units):
            body = self._marker("units", u, Marker.CYLINDER)
            body.pose.position.z = 0.25
            body.scale.x = body.scale.y = 2 * unit.radius
            body.scale.z = 0.5
            body.text = unit.archetype
            self._colors.append(
                (_color(unit.team, unit.kind, world.n_kinds, True), _color(unit.team, unit.kind, world.n_kinds, False))
            )
            label = self._marker("labels", u, Marker.TEXT_VIEW_FACING)
            label.pose.position.z = 0.5
            label.scale.z = 0.5
            arrow = self._marker("targets", u, Marker.ARROW)
            arrow.scale.x, arrow.scale.y, arrow.scale.z = 0.08, 0.2, 0.2
            arrow.color = _HEAL if unit.is_healer else _ATTACK
            arrow.points = [Point(z=0.5), Point(z=0.5)]
            self._bodies.append(body)
            self._labels.append(label)
            self._arrows.append(arrow)
        self._label_alive = ColorRGBA(r=1.0, g=1.0, b=1.0, a=0.9)
        self._label_dead = ColorRGBA(r=1.0, g=1.0, b=1.0, a=0.3)
        self._array = MarkerArray()
        self._array.markers = [
            self._status,
            *(m for u in zip(self._bodies, self._labels, self._arrows, strict=True) for m in u),
        ]

    @staticmethod
    def _marker(namespace: str, identity: int, kind: int) -> Marker:
        m = Marker()
        m.header.frame_id = topics.WORLD_FRAME
        m.ns, m.id, m.type, m.action = namespace, identity, kind, Marker.ADD
        m.pose.orientation.w = 1.0
        return m

    def array(self, episode_id: int, step: int, stamp: Time) -> MarkerArray:
        """The markers of the world now (the same array object, refreshed)."""
        core, world = self.core, self.world
        positions = core.positions[0].tolist()
        health, alive = core.health[0].tolist(), core.alive[0].tolist()
        targets = core.commanded_targets[0].tolist()
        n_units = len(world.units)
        self._status.header.stamp = stamp
        self._status.text = f"{self.scenario} {STATUS_PREFIX} {episode_id} step {step}"
        for u, unit in enumerate(world.units):
            x, y = positions[u]
            body, label, arrow = self._bodies[u], self._labels[u], self._arrows[u]
            body.header.stamp = label.header.stamp = arrow.header.stamp = stamp
            body.pose.position.x, body.pose.position.y = x, y
            body.color = self._colors[u][0 if alive[u] else 1]
            label.pose.position.x, label.pose.position.y = x, y + unit.radius + 0.4
            label.color = self._label_alive if alive[u] else self._label_dead
            label.text = f"{unit.name} {100.0 * health[u] / unit.max_health:.0f}%"
            target = targets[u]
            if alive[u] and 0 <= target < n_units:
                arrow.action = Marker.ADD
                start, end = arrow.points
                start.x, start.y = x, y
                end.x, end.y = positions[target]
            else:
                arrow.action = Marker.DELETE
        return self._array
