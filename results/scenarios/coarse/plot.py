"""Our oracle's time against T on EitherOr, NarrowPassage and MultiTarget: the exact MILP of sweep/
(an earlier encoding, with the NLP), merged/ (merged operators and box caps), targeted/ (and the
targeted search) and coarse/ (and its coarse grids first), from their scenarios.csv files.

    .venv/bin/python results/scenarios/coarse/plot.py   # writes results/scenarios/coarse/scaling.png
"""
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402

HERE = Path(__file__).parent
RUNS = {"sweep/ (the encoding before)": ["sweep"], "merged/ (merged operators, box caps)": ["merged/T25_50", "merged/T100"],
        "targeted/ (and the targeted search)": ["targeted/T25_50", "targeted/T100"],
        "coarse/ (and coarse grids first)": ["coarse/T25_50", "coarse/T100"]}
SCENARIOS = ("EitherOr", "NarrowPassage", "MultiTarget")


def main() -> None:
    fig, axes = plt.subplots(1, 3, figsize=(12, 4.2), sharey=True)
    for style, (label, folders) in zip(("o:", "s--", "D-.", "^-"), RUNS.items()):
        rows = pd.concat([pd.read_csv(HERE.parent / f / "scenarios.csv") for f in folders])
        rows = rows[(rows.solver == "ours") & rows["T"].isin([25, 50, 100])]
        for ax, name in zip(axes, SCENARIOS):
            r = rows[rows.scenario == name].sort_values("T")
            ax.plot(r["T"], r["milp_time_s"], style, label=label)
            ax.set_title(name)
            ax.set_xlabel("horizon T")
    axes[0].set_ylabel("exact MILP, wall s (limit 120 s: 60 per solve)")
    axes[0].set_yscale("log")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=8, loc="lower center", ncol=4)
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    fig.savefig(HERE / "scaling.png", dpi=120)


if __name__ == "__main__":
    main()
