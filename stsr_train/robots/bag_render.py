"""``bag-report --render``: one recorded episode drawn from the bag's world markers alone (no simulator, no run).

Six frames of the episode, evenly spaced from its first to its last step, in two rows of three: every unit as a disc
in its team's colour (faded when dead) with its name and health percent, and an arrow from each unit to the unit it
was commanded to attack (yellow) or heal (green).
"""

from __future__ import annotations

from pathlib import Path

from stsr_ros.bags.errors import BagContentError
from stsr_ros.bags.markers import MarkerFrame, marker_frames

__all__ = ["render_episode"]

N_PANELS = 6


def render_episode(bag: Path, out: Path, episode: int | None = None) -> tuple[int, int]:
    """Draw ``episode`` of ``bag`` (default: the first one recorded) into ``out``; returns (episode, frames drawn)."""
    import matplotlib  # noqa: PLC0415 - matplotlib (slow to import) only when a picture is drawn

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415 - after matplotlib.use, as matplotlib requires
    from matplotlib.patches import Circle  # noqa: PLC0415 - as above

    frames: list[MarkerFrame] = []
    for frame in marker_frames(bag):
        if episode is None:
            episode = frame.episode
        if frame.episode == episode:
            frames.append(frame)
    if not frames:
        raise BagContentError(f"bag {str(bag)!r} holds no markers of episode {episode!r}; pick a recorded episode")
    frames.sort(key=lambda f: f.step)
    count = min(N_PANELS, len(frames))
    chosen = [frames[round(k * (len(frames) - 1) / max(count - 1, 1))] for k in range(count)]
    xs = [u.x for f in frames for u in f.units.values()]
    ys = [u.y for f in frames for u in f.units.values()]
    pad = 2.0
    columns = min(count, 3)
    rows = (count + columns - 1) // columns
    figure, axes = plt.subplots(rows, columns, figsize=(4.4 * columns, 4.4 * rows + 0.6), squeeze=False)
    for ax in axes.flat[count:]:
        ax.set_visible(False)
    for ax, frame in zip(axes.flat, chosen, strict=False):
        ax.set_facecolor("#20242b")
        for unit in frame.units.values():
            ax.add_patch(Circle((unit.x, unit.y), unit.radius, color=unit.color[:3], alpha=max(unit.color[3], 0.15)))
            if unit.target is not None:
                ax.annotate(
                    "",
                    xy=unit.target,
                    xytext=(unit.x, unit.y),
                    arrowprops={"arrowstyle": "->", "color": unit.target_color[:3], "lw": 1.2},
                )
            if unit.color[3] > 0.5:
                ax.text(unit.x, unit.y + unit.radius + 0.3, unit.label, color="white", fontsize=6, ha="center")
        ax.set_xlim(min(xs) - pad, max(xs) + pad)
        ax.set_ylim(min(ys) - pad, max(ys) + pad)
        ax.set_aspect("equal")
        ax.set_title(f"step {frame.step}", fontsize=10)
        ax.tick_params(labelsize=7)
    figure.suptitle(f"{frames[0].scenario}: episode {episode} from {Path(bag).name} (markers only)", fontsize=12)
    figure.tight_layout()
    figure.savefig(out, dpi=110)
    plt.close(figure)
    return frames[0].episode, count
