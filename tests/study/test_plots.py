"""study.plots: what the training-curve figure says about its step axis."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest

from study import plots


def _log(phases: list[str]) -> pd.DataFrame:
    return pd.DataFrame({"phase": phases, "iteration": list(range(1, len(phases) + 1)),
                         "success_rate": [0.1 * i for i in range(len(phases))],
                         "mean_robustness": [0.01 * i for i in range(len(phases))]})


@pytest.mark.parametrize("phases, label", [
    (["robustness"] * 3, "training step"),
    (["imitation", "imitation", "robustness"], "training step (oracle-guided: imitation steps first)"),
])
def test_the_step_axis_mentions_imitation_only_when_a_run_has_it(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                                phases: list[str], label: str) -> None:
    figures = []
    saved = plots.save_figure
    monkeypatch.setattr(plots, "save_figure", lambda fig, path, title="": (figures.append(fig), saved(fig, path, title)))
    plots.plot_training_curves({"tree_attn": [_log(phases)]}, tmp_path / "curves.png")
    assert (tmp_path / "curves.png").stat().st_size > 0
    assert [ax.get_xlabel() for ax in figures[0].axes] == [label, label]


def test_circles_are_drawn_as_disks() -> None:
    import matplotlib
    import numpy as np

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from stl.shapes import Circle
    from study.plots import draw_trajectory

    fig, ax = plt.subplots()
    draw_trajectory(ax, np.zeros((3, 3)), {"A": [0, 1, 0, 1], "C": {"circle": [2, 2, 0.5]}, "D": Circle(3.0, 1.0, 0.4)})
    kinds = [type(p).__name__ for p in ax.patches]
    plt.close(fig)
    assert kinds == ["Rectangle", "Circle", "Circle"]
