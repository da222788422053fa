"""Learning curves of several seeds: their mean +- std on a common frame grid, drawn Fig. 3-style."""
from __future__ import annotations

from pathlib import Path

import numpy as np

def aggregate(curves: list[tuple[np.ndarray, np.ndarray]], points: int = 100) -> tuple[np.ndarray, ...]:
    """Mean and std over seeds on a common frame grid (up to the shortest run), by linear interpolation."""
    end = min(f[-1] for f, _ in curves)
    start = max(f[0] for f, _ in curves)
    grid = np.linspace(start, end, points) if end > start else np.array([end])
    values = np.stack([np.interp(grid, f, v) for f, v in curves])
    return grid, values.mean(0), values.std(0)


def draw(ax, groups: dict[str, list[tuple[np.ndarray, np.ndarray]]], *, per_seed: bool = False,
         reference: float | None = None, reference_label: str = "paper") -> None:
    """Onto ``ax``: per group its mean over seeds with a +-std band; with ``per_seed`` also each seed's own
    curve, thin and in the group's colour (a mean hides whether seeds differ in level or in timing); with
    ``reference`` a dashed horizontal line at that value (a paper's figure)."""
    for name, curves in sorted(groups.items()):
        grid, mean, std = aggregate(curves)
        (line,) = ax.plot(grid, mean, label=f"{name} ({len(curves)} seed{'s' * (len(curves) > 1)})")
        ax.fill_between(grid, mean - std, mean + std, alpha=0.25, color=line.get_color())
        if per_seed:
            for frames, values in curves:
                ax.plot(frames, values, color=line.get_color(), linewidth=0.6, alpha=0.5)
    if reference is not None:
        draw_reference(ax, reference, reference_label)


def draw_reference(ax, value: float, label: str = "paper") -> None:
    """A dashed black horizontal line at ``value``, labelled ``label (value)``: a paper's number on a figure."""
    ax.axhline(value, color="black", linestyle="--", linewidth=1, label=f"{label} ({value:g})")


def save_figure(fig, ax, out: Path, *, ylabel: str, title: str) -> None:
    """Label the learning-curve axes (x = environment steps), add the legend and write ``out`` as PNG."""
    import matplotlib.pyplot as plt

    ax.set_xlabel("environment steps")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    # below the axes, so that long run names neither cover the curves nor run off the figure
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.15), frameon=False)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120, bbox_inches="tight")
    plt.close(fig)
