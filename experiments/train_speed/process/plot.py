"""The figures of this folder from its runs' logs: ``.venv/bin/python -m experiments.train_speed.process.plot``."""
from pathlib import Path

import pandas as pd

from experiments import RESULTS
from study.plots import plot_learning_curves, plot_training_curves

here = RESULTS / "train_speed" / "process"
runs = {"default path, 54 specs": "eager", "compile + prefetch, 54 specs": "fast",
        "compile + prefetch, 108 specs": "fast108"}
logs = {label: pd.read_csv(here / name / "log.csv") for label, name in runs.items()}
plot_learning_curves(logs, here / "wall_clock.png", "tree_attn, paper objective, seed 0: held-out against wall clock")
plot_training_curves({k: [v] for k, v in logs.items()}, here / "per_step.png",
                     "tree_attn, paper objective, seed 0: held-out against step")
