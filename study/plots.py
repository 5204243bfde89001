"""Figures: trajectories over the regions with time labels."""

from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from stl.provenance import atomic_write

COLORS = ("tab:blue", "black", "tab:green", "tab:orange", "tab:purple")


def draw_trajectory(ax, states: np.ndarray, regions: Mapping[str, Sequence[float]], title: str = "") -> None:  # noqa: ANN001
    """Regions as shaded boxes, the path with each step's index. states (T+1, n)."""
    import matplotlib.pyplot as plt

    for (name, (x0, x1, y0, y1)), color in zip(regions.items(), COLORS * 4):
        ax.add_patch(plt.Rectangle((x0, y0), x1 - x0, y1 - y0, alpha=0.3, color=color))
        ax.text(x0 + 0.05, y1 - 0.25, name)
    ax.plot(states[:, 0], states[:, 1], "o-", ms=3, color="tab:red")
    for t, (x, y) in enumerate(states[:, :2]):
        ax.annotate(str(t), (x, y), fontsize=6, xytext=(2, 2), textcoords="offset points")
    ax.set_xlim(-1, 6)
    ax.set_ylim(-1, 6)
    ax.set_aspect("equal")
    if title:
        ax.set_title(title, fontsize=7)


def plot_trajectory(states: np.ndarray, regions: Mapping[str, Sequence[float]], path: str | Path, title: str = "") -> None:
    """One trajectory as a PNG file."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 5))
    draw_trajectory(ax, np.asarray(states), regions, title)
    fig.tight_layout()
    atomic_write(Path(path), lambda p: fig.savefig(p, format="png", dpi=120))
    plt.close(fig)


def plot_learning_curves(logs: Mapping[str, "object"], path: str | Path, title: str = "") -> None:
    """Held-out success rate and mean robustness against wall-clock minutes.

    ``logs``: name -> DataFrame of a training ``log.csv`` (columns wall_s, success_rate,
    mean_robustness, phase).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for name, log in logs.items():
        minutes = log["wall_s"] / 60
        for ax, col in zip(axes, ("success_rate", "mean_robustness")):
            ax.plot(minutes, log[col], marker=".", label=name)
            if "phase" in log and (log["phase"] == "imitation").any():
                end = minutes[log["phase"] == "imitation"].max()
                ax.axvline(end, color="grey", lw=0.5, ls="--")
    axes[0].set_ylabel("success rate (exact robustness > 0)")
    axes[1].set_ylabel("mean exact robustness")
    for ax in axes:
        ax.set_xlabel("wall-clock minutes (1 thread)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    atomic_write(Path(path), lambda p: fig.savefig(p, format="png", dpi=110))
    plt.close(fig)
