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
from stsr_ros.contract.observation import WorldDescription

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
    """Builds the marker arrays of world 0 of a core."""

    def __init__(self, core: SkirmishCore, scenario: str) -> None:
        self.core = core
        self.scenario = scenario
        self.world = describe_world(core.scenario)

    def array(self, episode_id: int, step: int, stamp: Time) -> MarkerArray:
        """The markers of the world now."""
        return _markers(self.core, self.world, self.scenario, episode_id=episode_id, step=step, stamp=stamp)


def _markers(
    core: SkirmishCore, world: WorldDescription, scenario: str, *, episode_id: int, step: int, stamp: Time
) -> MarkerArray:
    positions, health, alive = core.positions[0], core.health[0], core.alive[0]
    targets = core.commanded_targets[0]
    markers: list[Marker] = []

    def marker(namespace: str, identity: int, kind: int) -> Marker:
        m = Marker()
        m.header.stamp = stamp
        m.header.frame_id = topics.WORLD_FRAME
        m.ns, m.id, m.type, m.action = namespace, identity, kind, Marker.ADD
        m.pose.orientation.w = 1.0
        return m

    status = marker("status", 0, Marker.TEXT_VIEW_FACING)
    status.text = f"{scenario} {STATUS_PREFIX} {episode_id} step {step}"
    status.pose.position.x, status.pose.position.y = world.width / 2, world.height + 1.0
    status.scale.z = 1.0
    status.color = ColorRGBA(r=1.0, g=1.0, b=1.0, a=1.0)
    markers.append(status)
    for u, unit in enumerate(world.units):
        x, y = float(positions[u, 0]), float(positions[u, 1])
        body = marker("units", u, Marker.CYLINDER)
        body.pose.position.x, body.pose.position.y, body.pose.position.z = x, y, 0.25
        body.scale.x = body.scale.y = 2 * unit.radius
        body.scale.z = 0.5
        body.color = _color(unit.team, unit.kind, world.n_kinds, bool(alive[u]))
        body.text = unit.archetype
        label = marker("labels", u, Marker.TEXT_VIEW_FACING)
        label.pose.position.x, label.pose.position.y, label.pose.position.z = x, y + unit.radius + 0.4, 0.5
        label.scale.z = 0.5
        label.color = ColorRGBA(r=1.0, g=1.0, b=1.0, a=0.9 if alive[u] else 0.3)
        label.text = f"{unit.name} {100.0 * float(health[u]) / unit.max_health:.0f}%"
        arrow = marker("targets", u, Marker.ARROW)
        target = int(targets[u])
        if alive[u] and 0 <= target < len(world.units):
            arrow.points = [
                Point(x=x, y=y, z=0.5),
                Point(x=float(positions[target, 0]), y=float(positions[target, 1]), z=0.5),
            ]
            arrow.scale.x, arrow.scale.y, arrow.scale.z = 0.08, 0.2, 0.2
            arrow.color = _HEAL if unit.is_healer else _ATTACK
        else:
            arrow.action = Marker.DELETE
        markers.extend((body, label, arrow))
    array = MarkerArray()
    array.markers = markers
    return array
