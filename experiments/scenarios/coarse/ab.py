"""A/B of the targeted search's coarse grids (results/scenarios/README.md, "Coarse grids first"): the
search with ``oracle.relaxation.RelaxationConfig().coarse_grids`` as committed against the same search with no coarse
grid (``()``: the search before, HiGHS with an objective bound on the whole program). Both through
``oracle.relaxation.relaxation_bound`` (the witness polish included), alternated per case in one
process, ``REPS`` times each; every time printed.

    .venv/bin/python -m experiments.scenarios.coarse.ab [REPS] > results/scenarios/coarse/ab.txt
"""
import sys
import time

import benchmarks.bench_scenarios as bs
import oracle.relaxation as R
from specs.spec import Spec

CASES = [("ReachAvoid", 10), ("ReachAvoid", 25), ("ReachAvoid", 50), ("EitherOr", 20), ("EitherOr", 25),
         ("EitherOr", 50), ("EitherOr", 100), ("NarrowPassage", 25), ("NarrowPassage", 50), ("NarrowPassage", 100),
         ("MultiTarget", 25), ("MultiTarget", 50), ("MultiTarget", 100), ("RandomMultitarget", 25),
         ("RandomMultitarget", 50), ("DoorPuzzle", 25), ("DoorPuzzle", 50), ("SteppingStones", 15)]
REPS = int(sys.argv[1]) if len(sys.argv) > 1 else 2
GRIDS = {"before": (), "coarse": R.RelaxationConfig().coarse_grids}

phi, regions, problem = bs._case_inputs("ReachAvoid", 10)
R.relaxation_bound(Spec(phi, regions), problem)  # imports and first calls out of the way
DEFAULT = R.RelaxationConfig()
print(f"coarse grids {DEFAULT.coarse_grids}, time share {DEFAULT.coarse_time_share}, cut pool {DEFAULT.coarse_cut_pool}; "
      f"HiGHS limit 60 s per solve\n")
print("| case | before (s) | coarse grids (s) | before / coarse | robustness before / coarse | bound |")
print("|---|---:|---:|---:|---|---|")
for name, T in CASES:
    phi, regions, problem = bs._case_inputs(name, T)
    out = {k: [] for k in GRIDS}
    for _ in range(REPS):
        for k, grids in GRIDS.items():
            t0 = time.perf_counter()
            r = R.relaxation_bound(Spec(phi, regions), problem, R.RelaxationConfig(time_limit_s=60.0, coarse_grids=grids))
            out[k].append((time.perf_counter() - t0, r))
    times = {k: "/".join(f"{t:.2f}" for t, _ in v) for k, v in out.items()}
    best = {k: min(t for t, _ in v) for k, v in out.items()}
    rb, rc = out["before"][-1][1], out["coarse"][-1][1]
    rob = lambda r: f"{r.status.name.lower()} {r.robustness:.6f}" if r.robustness is not None else r.status.name.lower()
    print(f"| {name} T = {T} | {times['before']} | {times['coarse']} | {best['before'] / best['coarse']:.2f}x | "
          f"{rob(rb)} / {rob(rc)} | {rb.upper_bound:.5f} / {rc.upper_bound:.5f} |", flush=True)
