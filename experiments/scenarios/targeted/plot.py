"""Our oracle's time against T on EitherOr, NarrowPassage and MultiTarget: the exact MILP of sweep/
(an earlier encoding, with the NLP) against merged/ (merged operators and box caps) and targeted/
(and the targeted search), from their scenarios.csv files.

    .venv/bin/python -m experiments.scenarios.targeted.plot   # writes results/scenarios/targeted/scaling.png
"""
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402

from experiments import RESULTS  # noqa: E402

HERE = RESULTS / "scenarios" / "targeted"
RUNS = {"sweep/ (the encoding before)": ["sweep"], "merged/ (merged operators, box caps)": ["merged/T25_50", "merged/T100"],
        "targeted/ (and the targeted search)": ["targeted/T25_50", "targeted/T100"]}
SCENARIOS = ("EitherOr", "NarrowPassage", "MultiTarget")


def scaling_figure(runs: dict[str, list[str]], out: Path, styles: tuple[str, ...] = ("o:", "s--", "D-"),
                   legend_below: bool = False) -> None:
    """The exact MILP's time against T per scenario, one line per run (label -> folders under
    results/scenarios/) in the given line styles, written to ``out``; the legend in the last panel
    or below all three."""
    fig, axes = plt.subplots(1, 3, figsize=(12, 4.2 if legend_below else 3.8), sharey=True)
    for style, (label, folders) in zip(styles, runs.items()):
        rows = pd.concat([pd.read_csv(HERE.parent / f / "scenarios.csv") for f in folders])
        rows = rows[(rows.solver == "ours") & rows["T"].isin([25, 50, 100])]
        for ax, name in zip(axes, SCENARIOS):
            r = rows[rows.scenario == name].sort_values("T")
            ax.plot(r["T"], r["milp_time_s"], style, label=label)
            ax.set_title(name)
            ax.set_xlabel("horizon T")
    axes[0].set_ylabel("exact MILP, wall s (limit 120 s: 60 per solve)")
    axes[0].set_yscale("log")
    if legend_below:
        handles, labels = axes[0].get_legend_handles_labels()
        fig.legend(handles, labels, fontsize=8, loc="lower center", ncol=len(runs))
        fig.tight_layout(rect=(0, 0.07, 1, 1))
    else:
        axes[2].legend(fontsize=7, loc="center right")
        fig.tight_layout()
    fig.savefig(out, dpi=120)


def main() -> None:
    scaling_figure(RUNS, HERE / "scaling.png")


if __name__ == "__main__":
    main()
