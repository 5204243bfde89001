"""The one-off experiment scripts whose outputs live under results/ (the same sub-path there).

Run each from the repository root as a module, e.g. ``python -m experiments.scenarios.coarse.ab``;
the shell scripts as ``bash experiments/...``. See experiments/README.md.
"""
from pathlib import Path

#: the repository root and its results/ folder, where every script here writes
REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "results"
