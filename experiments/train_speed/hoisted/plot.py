"""The figures of this folder from its runs' logs: ``.venv/bin/python -m experiments.train_speed.hoisted.plot``."""
from pathlib import Path

import pandas as pd

from experiments import RESULTS
from study.plots import plot_learning_curves, plot_training_curves

here = RESULTS / "train_speed" / "hoisted"
runs = {"default path": "eager", "compile (hoisted) + prefetch": "fast"}
logs = {f"{label}, seed {s}": pd.read_csv(here / f"{name}{'' if s == 0 else f'_s{s}'}" / "log.csv")
        for s in (0, 1) for label, name in runs.items()}
plot_learning_curves(logs, here / "wall_clock.png", "tree_attn, paper objective: held-out against wall clock")
plot_training_curves({label: [logs[f"{label}, seed {s}"] for s in (0, 1)] for label in runs}, here / "per_step.png",
                     "tree_attn, paper objective, seeds 0 and 1: held-out against step")
