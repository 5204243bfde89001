"""The figures of this folder from its runs' logs: ``.venv/bin/python results/train_speed/hoisted/plot.py``."""
from pathlib import Path

import pandas as pd

from study.plots import plot_learning_curves, plot_training_curves

here = Path(__file__).parent
runs = {"default path": "eager", "compile (hoisted) + prefetch": "fast"}
logs = {label: pd.read_csv(here / name / "log.csv") for label, name in runs.items()}
plot_learning_curves(logs, here / "wall_clock.png", "tree_attn, paper objective, seed 0: held-out against wall clock")
plot_training_curves({k: [v] for k, v in logs.items()}, here / "per_step.png",
                     "tree_attn, paper objective, seed 0: held-out against step")
