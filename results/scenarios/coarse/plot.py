"""Our oracle's time against T on EitherOr, NarrowPassage and MultiTarget: the exact MILP of sweep/
(an earlier encoding, with the NLP), merged/ (merged operators and box caps), targeted/ (and the
targeted search) and coarse/ (and its coarse grids first), from their scenarios.csv files; the
figure is targeted/plot.py's, with one more run.

    .venv/bin/python results/scenarios/coarse/plot.py   # writes results/scenarios/coarse/scaling.png
"""
import importlib.util
from pathlib import Path

HERE = Path(__file__).parent
_spec = importlib.util.spec_from_file_location("targeted_plot", HERE.parent / "targeted" / "plot.py")
targeted_plot = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(targeted_plot)

RUNS = targeted_plot.RUNS | {"coarse/ (and coarse grids first)": ["coarse/T25_50", "coarse/T100"]}

if __name__ == "__main__":
    targeted_plot.scaling_figure(RUNS, HERE / "scaling.png", ("o:", "s--", "D-.", "^-"), legend_below=True)
