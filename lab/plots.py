"""Figures of the results page: learning curves per scenario (paper Fig. 6) and ablation curves (paper Fig. 7)."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from lab.aggregate import GridResults, curve_band, time_band
from lab.grid import SectionSpec

__all__ = ["plot_section"]

_LABELS = {"win_rate": "test win rate", "return": "test return"}


def plot_section(
    results: GridResults,
    section: SectionSpec,
    path: Path,
    metric: str | None = None,
    against: Literal["steps", "minutes"] = "steps",
) -> Path:
    """One panel per scenario, one line (median over seeds) and band (IQR) per variant; writes a PNG.

    ``metric`` (``win_rate`` or ``return``) overrides each scenario's headline metric; ``against`` puts env steps or
    each run's wall-clock minutes on the x axis.
    """
    n = len(section.scenarios)
    cols = min(3, n)
    rows = (n + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(4.6 * cols, 3.4 * rows), squeeze=False)
    for ax, scenario in zip(axes.flat, section.scenarios, strict=False):
        spec = results.grid.scenarios[scenario]
        shown = metric if metric is not None else spec.metric
        for variant in section.variants:
            curves = results.seed_curves(scenario, variant)
            if not curves:
                continue
            if against == "steps":
                band = curve_band(curves, shown, section.budget(spec))
            else:
                band = time_band(curves, shown, section.budget(spec))
            x = band[against]
            scale = 100.0 if shown == "win_rate" else 1.0
            (line,) = ax.plot(x, scale * band["median"], label=f"{variant.name} (n={len(curves)})")
            ax.fill_between(x, scale * band["q25"], scale * band["q75"], color=line.get_color(), alpha=0.18, lw=0)
        ax.set_title(f"{scenario} ({spec.composition})", fontsize=10)
        ax.set_xlabel("env steps" if against == "steps" else "wall-clock minutes")
        ax.set_ylabel(_LABELS[shown] + (" (%)" if shown == "win_rate" else ""))
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, loc="best")
    for ax in list(axes.flat)[n:]:
        ax.set_visible(False)
    clock = "" if against == "steps" else ", against each run's wall-clock time"
    fig.suptitle(f"{section.title}: median and IQR over seeds{clock}", fontsize=11)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
