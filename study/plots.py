"""Figures: trajectories over the regions with time labels."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from infra.provenance import atomic_write
from stl.shapes import Circle, check_region

COLORS = ("tab:blue", "black", "tab:green", "tab:orange", "tab:purple")


def draw_trajectory(ax, states: np.ndarray, regions: Mapping[str, Any], title: str = "") -> None:  # noqa: ANN001
    """Regions as shaded boxes and disks (checked, JSON's ``{"circle": [cx, cy, r]}`` or a Circle),
    the path with each step's index. states (T+1, n)."""
    import matplotlib.pyplot as plt

    for (name, value), color in zip(regions.items(), COLORS * 4):
        region = check_region(value, f"region {name!r}")
        if isinstance(region, Circle):
            ax.add_patch(plt.Circle((region.cx, region.cy), region.r, alpha=0.3, color=color))
            ax.text(region.cx - 0.1, region.cy + region.r - 0.25, name)
            continue
        x0, x1, y0, y1 = region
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


#: figure files by suffix: the format matplotlib writes
FORMATS = {".png": "png", ".pdf": "pdf", ".svg": "svg"}


def figure_format(path: str | Path) -> str:
    """The format a figure file's suffix names (png, pdf, svg); ValueError for any other."""
    suffix = Path(path).suffix.lower()
    if suffix not in FORMATS:
        raise ValueError(f"figure file {path}: the suffix must be one of {', '.join(FORMATS)} (it picks the "
                         f"format), got {suffix or 'none'}")
    return FORMATS[suffix]


def save_figure(fig, path: str | Path, title: str = "", dpi: int = 110) -> None:  # noqa: ANN001
    """Title, lay out, write the figure atomically in the format its suffix names, and close it."""
    import matplotlib.pyplot as plt

    fmt = figure_format(path)
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    atomic_write(Path(path), lambda p: fig.savefig(p, format=fmt, dpi=dpi))
    plt.close(fig)


def plot_trajectory(states: np.ndarray, regions: Mapping[str, Any], path: str | Path, title: str = "") -> None:
    """One trajectory as a figure file (PNG, PDF or SVG by its suffix)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 5))
    draw_trajectory(ax, np.asarray(states), regions, title)
    save_figure(fig, path, dpi=120)  # the title is the axes' own


def plot_gallery(rows: Sequence["object"], path: str | Path, title: str = "") -> None:
    """Up to six trajectories over their regions, two rows of three, one per evaluation row.

    ``rows``: records with row_label, neural_states and regions (JSON), robustness,
    oracle_robustness and formula (the study's ``evaluations.parquet``).
    """
    import json

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(12, 8))
    for ax, row in zip(axes.ravel(), rows):
        draw_trajectory(ax, np.array(json.loads(row.neural_states)), json.loads(row.regions),
                        f"{row.row_label}: rho = {row.robustness:.2f} (oracle {row.oracle_robustness:.2f})")
        ax.set_xlabel(row.formula, fontsize=5)
    if title:
        fig.suptitle(title)  # the default size, not save_figure's small one
    save_figure(fig, path)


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
        if ax.get_legend_handles_labels()[1]:  # empty labels ('') draw no legend (and no matplotlib warning)
            ax.legend(fontsize=8)
    save_figure(fig, path, title)


def plot_training_curves(groups: Mapping[str, Sequence["object"]], path: str | Path, title: str = "") -> None:
    """Held-out success and robustness against training step, one line per model: the mean
    over its seeds' logs, with their range shaded (the paper's Figures 2-3).

    ``groups``: label -> the seeds' ``log.csv`` DataFrames (phase, iteration, success_rate,
    mean_robustness). Imitation steps come first on the step axis.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pandas as pd

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    imitated = False  # any run with imitation steps: the axis label says they come first
    for label, logs in groups.items():
        frames = []
        for log in logs:
            imitated = imitated or bool((log.phase == "imitation").any())
            imitation = log[log.phase == "imitation"].iteration.max() if (log.phase == "imitation").any() else 0
            step = log.iteration + (log.phase == "robustness") * imitation
            frames.append(log.assign(step=step))
        both = pd.concat(frames)
        for ax, col in zip(axes, ("success_rate", "mean_robustness")):
            g = both.groupby("step")[col]
            mean, lo, hi = g.mean(), g.min(), g.max()
            (line,) = ax.plot(mean.index, mean.values, label=f"{label} ({len(logs)} seeds)")
            ax.fill_between(mean.index, lo.values, hi.values, color=line.get_color(), alpha=0.15, lw=0)
    axes[0].set_ylabel("held-out success rate (exact robustness > 0)")
    axes[1].set_ylabel("held-out mean exact robustness")
    for ax in axes:
        ax.set_xlabel("training step (oracle-guided: imitation steps first)" if imitated else "training step")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="lower right")
    save_figure(fig, path, title)


def plot_refinement_curves(curves: "object", path: str | Path, title: str = "") -> None:
    """Success and mean robustness against refinement steps, one line per model (mean over seeds).

    ``curves``: DataFrame with model, objective, seed, step, success, mean_robustness (one
    set's rows; the study's ``refine_curves.csv``).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    for (model, objective), g in curves.groupby(["model", "objective"], sort=True):
        label = model if objective in ("paper", "none") else f"{model}, oracle-guided"
        mean = g.groupby("step")[["success", "mean_robustness"]].mean()
        style = {"color": "black", "ls": "--"} if objective == "none" else {}
        for ax, col in zip(axes, ("success", "mean_robustness")):
            ax.plot(mean.index, mean[col], marker=".", label=label, **style)
    axes[0].set_ylabel("success rate (exact robustness > 0)")
    axes[1].set_ylabel("mean exact robustness")
    for ax in axes:
        ax.set_xlabel("refinement steps (0: the proposal)")
        ax.grid(alpha=0.3)
    low, high = axes[1].get_ylim()
    axes[1].set_ylim(max(low, -1.0), high)  # zero controls start near -2: keep the models' range readable
    axes[0].legend(fontsize=8, loc="lower right")
    save_figure(fig, path, title)


def plot_closed_loop(table: "object", path: str | Path, title: str = "") -> None:
    """Success against disturbance scale per controller, and each controller's median compute per
    control step. ``table``: :func:`study.closed_loop.closed_loop_table`'s rows."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), gridspec_kw={"width_ratios": [3, 2]})
    for name, g in table.groupby("controller", sort=False):
        g = g.sort_values("scale")
        axes[0].plot(g.scale, g.success_rate, marker="o", label=name)
    axes[0].set_xlabel("disturbance scale")
    axes[0].set_ylabel("success (exact robustness > 0 of the realised trajectory)")
    axes[0].set_ylim(-0.02, 1.02)
    axes[0].grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    steps = table[table.step_ms_median > 0].groupby("controller", sort=False).step_ms_median.median()
    axes[1].bar(steps.index, steps.values)
    axes[1].set_yscale("log")
    axes[1].set_ylabel("compute per control step, ms (median, batch 1)")
    axes[1].grid(alpha=0.3, axis="y")
    save_figure(fig, path, title)


def plot_hypotheses_sweep(sweep: "object", path: str | Path, title: str = "") -> None:
    """Success (T1-T4) and batch-1 latency against the hypotheses used, one line per trained K (k
    beyond K: hypotheses sampled around the learned ones).

    ``sweep``: benchmarks/bench_hypotheses.py's frame (model, trained_k, k, success, latency_b1_ms,
    per_spec_batched_ms). Models trained with the same K share a colour (mean over them, range
    shaded when there are several seeds).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 4))
    cols = (("success", "success (T1-T4, network alone)"), ("latency_b1_ms", "ms, one spec (batch 1)"),
            ("per_spec_batched_ms", "ms per spec, batched"))
    for i, (trained, g) in enumerate(sweep.groupby("trained_k", sort=True)):  # type: ignore[attr-defined]
        stats = g.groupby("k")[[c for c, _ in cols]].agg(["mean", "min", "max"])
        seeds = g.model.nunique()
        for ax, (col, label) in zip(axes, cols):
            ax.plot(stats.index, stats[col]["mean"], marker="o", color=COLORS[i % len(COLORS)],
                    label=f"trained with K = {trained}" + (f" ({seeds} seeds)" if seeds > 1 else ""))
            if seeds > 1:
                ax.fill_between(stats.index, stats[col]["min"], stats[col]["max"], alpha=0.2,
                                color=COLORS[i % len(COLORS)])
            ax.set_xscale("log", base=2)
            ax.set_xlabel("hypotheses used, k (past the trained K: sampled)")
            ax.set_ylabel(label)
    axes[0].legend(fontsize=7)
    save_figure(fig, path, title or "multi-hypothesis controllers: exact selection among the first k hypotheses")


def read_training_logs(pairs: "list[tuple[str, str]]") -> "dict[str, object]":
    """(log.csv path, legend label) pairs -> {label: frame}; ValueError names an unreadable log."""
    import pandas as pd

    logs = {}
    for path, label in pairs:
        try:
            logs[label] = pd.read_csv(path)
        except (OSError, ValueError) as e:  # pandas' parser errors are ValueErrors
            raise ValueError(f"cannot read training log {path}: {e}") from None
        if missing := {"wall_s", "success_rate", "mean_robustness"} - set(logs[label].columns):
            raise ValueError(f"training log {path} has no column {', '.join(sorted(missing))}")
    return logs
