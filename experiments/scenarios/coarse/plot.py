"""Our oracle's time against T on EitherOr, NarrowPassage and MultiTarget: the exact MILP of sweep/
(an earlier encoding, with the NLP), merged/ (merged operators and box caps), targeted/ (and the
targeted search) and coarse/ (and its coarse grids first), from their scenarios.csv files; the
figure is targeted/plot.py's, with one more run.

    .venv/bin/python -m experiments.scenarios.coarse.plot   # writes results/scenarios/coarse/scaling.png
"""
from experiments import RESULTS
from experiments.scenarios.targeted import plot as targeted_plot

HERE = RESULTS / "scenarios" / "coarse"

RUNS = targeted_plot.RUNS | {"coarse/ (and coarse grids first)": ["coarse/T25_50", "coarse/T100"]}

if __name__ == "__main__":
    targeted_plot.scaling_figure(RUNS, HERE / "scaling.png", ("o:", "s--", "D-.", "^-"), legend_below=True)
