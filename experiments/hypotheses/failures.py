"""Why the network alone fails the four G-over-disjunction rows: which part of the formula fails.

    .venv/bin/python -m experiments.hypotheses.failures RUN [RUN ...] > results/hypotheses/failures.csv

Rows 6, 9, 11 and 14 of Table VII are ``L & (D1 | D2)`` (L, D1, D2 an F or G leaf). For every
spec of those rows in the certified T1-T4 set that RUN's network alone (all its hypotheses, exact
selection) fails, this records whether its chosen rollout satisfies the conjunct L, whether it
satisfies either disjunct, and whether its better disjunct is the one the oracle's witness
satisfies better. One CSV row per (run, row, outcome) with the count.
"""
import os
import sys

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import torch  # noqa: E402

import stl  # noqa: E402
from experiments import REPO  # noqa: E402
from neural.checkpoint import load_checkpoint  # noqa: E402
from neural.data import load_specs  # noqa: E402
from neural.propose import propose  # noqa: E402
from specs.spec import spec_list
from stl.syntax import And, Or  # noqa: E402

torch.set_num_threads(1)
specs = load_specs(REPO / "data/test_main.parquet")
rows = []
for run in sys.argv[1:]:
    model, _ = load_checkpoint(Path(run) / "checkpoint.pt")
    model.eval()
    for group in ("row06", "row09", "row11", "row14"):
        s = specs.take(np.flatnonzero(specs.frame.group.values == group))
        p = propose(model, spec_list(s.formulas, s.regions))
        counts: dict[tuple, int] = {}
        for i in np.flatnonzero(p.robustness <= 0):
            phi, regions = s.formulas[i], s.regions[i]
            assert isinstance(phi, And)
            leaf = next(c for c in phi.children if not isinstance(c, Or))
            disj = next(c for c in phi.children if isinstance(c, Or)).children
            net = [stl.robustness(c, p.states[i], regions) for c in disj]
            oracle_states = np.asarray([list(x) for x in s.frame.states.values[i]], dtype=np.float64)
            oracle = [stl.robustness(c, oracle_states, regions) for c in disj]
            key = (bool(stl.robustness(leaf, p.states[i], regions) > 0), bool(max(net) > 0),
                   bool(np.argmax(net) == np.argmax(oracle)))
            counts[key] = counts.get(key, 0) + 1
        for (leaf_ok, disjunct_ok, oracles_disjunct), n in sorted(counts.items()):
            rows.append({"run": Path(run).name, "group": group, "specs": len(s), "failed": int((p.robustness <= 0).sum()),
                         "conjunct_satisfied": leaf_ok, "a_disjunct_satisfied": disjunct_ok,
                         "better_disjunct_is_the_oracles": oracles_disjunct, "count": n})
pd.DataFrame(rows).to_csv(sys.stdout, index=False)
