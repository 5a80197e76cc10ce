"""Episodes drawn for people: units coloured by team, shaped by kind, health bars, attack and heal lines."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import numpy.typing as npt
from PIL import Image, ImageDraw

from sim_node.core import SkirmishCore
from sim_node.errors import SimError
from sim_node.heuristic import Policy

__all__ = ["draw_frame", "record_episode", "write_video"]

_TEAM_COLOURS = ((52, 120, 246), (230, 64, 52))
_HEAL_COLOUR = (60, 200, 90)
_BACKGROUND = (245, 242, 232)
_SIDES = (0, 4, 3, 5, 6, 8)  # circle, square, triangle, pentagon, hexagon, octagon: one per unit kind
_PIXELS_PER_UNIT = 20


def _polygon(cx: float, cy: float, radius: float, sides: int) -> list[tuple[float, float]]:
    return [
        (
            cx + radius * math.cos(2 * math.pi * k / sides - math.pi / 2),
            cy + radius * math.sin(2 * math.pi * k / sides - math.pi / 2),
        )
        for k in range(sides)
    ]


def draw_frame(core: SkirmishCore, world: int = 0) -> npt.NDArray[np.uint8]:
    """An RGB image (H, W, 3) of one world of the core as it is now."""
    u, s = core.units, core.scenario
    scale = _PIXELS_PER_UNIT
    width, height = int(s.width * scale), int(s.height * scale)
    image = Image.new("RGB", (width, height + 24), _BACKGROUND)
    draw = ImageDraw.Draw(image)

    def at(unit: int) -> tuple[float, float]:
        x, y = core.positions[world, unit]
        return float(x * scale), float(height - y * scale)  # north is up

    for unit in range(u.n_units):
        target = int(core.last_attack[world, unit])
        if target >= 0:
            draw.line([at(unit), at(target)], fill=_TEAM_COLOURS[int(u.team[unit])], width=2)
        patient = int(core.last_heal[world, unit])
        if patient >= 0:
            draw.line([at(unit), at(patient)], fill=_HEAL_COLOUR, width=3)
    for unit in range(u.n_units):
        if not core.alive[world, unit]:
            continue
        cx, cy = at(unit)
        radius = max(float(u.radius[unit]) * scale, 4.0)
        colour = _TEAM_COLOURS[int(u.team[unit])]
        sides = _SIDES[int(u.kind[unit]) % len(_SIDES)]
        if sides == 0:
            draw.ellipse([cx - radius, cy - radius, cx + radius, cy + radius], fill=colour, outline=(0, 0, 0))
        else:
            draw.polygon(_polygon(cx, cy, radius * 1.2, sides), fill=colour, outline=(0, 0, 0))
        pool = float(u.max_health[unit] + u.max_shield[unit])
        health = float(core.health[world, unit]) / pool
        shield = float(core.shield[world, unit]) / pool
        left, top, bar = cx - radius, cy - radius - 6, 2 * radius
        draw.rectangle([left, top, left + bar, top + 3], fill=(90, 90, 90))
        draw.rectangle([left, top, left + bar * health, top + 3], fill=(40, 180, 60))
        draw.rectangle([left + bar * health, top, left + bar * (health + shield), top + 3], fill=(80, 200, 230))
    status = f"{s.name}  t={int(core.t[world])}/{s.episode_limit}"
    if core.won[world]:
        status += "  WON"
    elif core.done[world]:
        status += "  over"
    draw.text((6, height + 6), status, fill=(0, 0, 0))
    return np.asarray(image, dtype=np.uint8)


def record_episode(
    core: SkirmishCore, policy: Policy, seed: int, max_steps: int | None = None
) -> list[npt.NDArray[np.uint8]]:
    """Reset world 0 with `seed`, play `policy` to the end (or max_steps) and return the frames."""
    if core.num_worlds != 1:
        raise SimError(f"record_episode needs a core with one world, got num_worlds={core.num_worlds}")
    core.reset([seed])
    frames = [draw_frame(core)]
    limit = max_steps if max_steps is not None else core.spec.episode_limit
    for _ in range(limit):
        if core.done[0]:
            break
        core.step(policy(core.observations(), core.action_masks()))
        frames.append(draw_frame(core))
    return frames


def write_video(frames: list[npt.NDArray[np.uint8]], out: Path, fps: float = 8.0) -> Path:
    """A GIF (via pillow), or an MP4 where the suffix is .mp4 and ffmpeg is installed."""
    import imageio.v3 as iio  # noqa: PLC0415 - imageio only when a video is written

    out.parent.mkdir(parents=True, exist_ok=True)
    suffix = out.suffix.lower()
    if suffix == ".gif":
        iio.imwrite(out, np.stack(frames), duration=1000.0 / fps, loop=0)
    elif suffix == ".mp4":
        if shutil.which("ffmpeg") is None:
            raise SimError(
                f"cannot write {str(out)!r}: MP4 needs ffmpeg on PATH (and imageio-ffmpeg or pyav); "
                "install it or write a .gif"
            )
        iio.imwrite(out, np.stack(frames), fps=fps)
    else:
        raise SimError(f"output {str(out)!r} has suffix {suffix!r}; use .gif (or .mp4 with ffmpeg)")
    return out
