"""MILP relaxation: time per spec, and its bound against the best of many random rollouts.

    .venv/bin/python benchmarks/bench_relaxation.py [--specs 200]

A benchmark, not a test: prints statuses, soundness violations (should be 0) and timings.
"""

from __future__ import annotations

import argparse
import time
from collections import Counter

import numpy as np

import stl
from control.systems import HORIZON, Unicycle, rollout
from oracle.relaxation import relaxation_bound
from specs.sampler import sample_spec
from specs.templates import EXTRA_TEMPLATES, TRAIN_TEMPLATES, variants


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--specs", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    system = Unicycle()
    # random rollouts, half of them driving fast and turning gently, as cheap witnesses
    u = rng.uniform(-1, 1, size=(1024, HORIZON, 2)) * np.array(system.u_max)
    u[:512, :, 0] = system.v_max * rng.uniform(0.5, 1, size=(512, HORIZON))
    u[:512, :, 1] *= 0.3
    states = rollout(system, u)
    vs = variants(TRAIN_TEMPLATES + EXTRA_TEMPLATES)
    solver, wall, statuses, violations, binaries = [], [], Counter(), 0, []
    for _ in range(args.specs):
        spec = sample_spec(vs[int(rng.integers(len(vs)))], rng)
        best = float(np.max(stl.robustness(spec.formula, states, spec.regions_dict)))
        t0 = time.perf_counter()
        r = relaxation_bound(spec)
        wall.append(time.perf_counter() - t0)
        solver.append(r.solve_time_s)
        statuses[r.status.value] += 1
        binaries.append(r.n_binaries)
        if r.upper_bound is not None and (r.upper_bound < best or (best > 0 and r.proved_infeasible)):
            violations += 1
            print("VIOLATION", spec.text, spec.regions, r, best)
    print(f"{args.specs} sampled specs over T1-T4 and T'1-T'3 (seed {args.seed})")
    print("statuses:", dict(statuses), "| soundness violations vs best of 1024 rollouts:", violations)
    print("solver time  median %.4f s  p90 %.4f s  max %.4f s" % (np.median(solver), np.percentile(solver, 90), max(solver)))
    print("build+solve  median %.4f s  p90 %.4f s  max %.4f s" % (np.median(wall), np.percentile(wall, 90), max(wall)))
    print("binaries     median %d  max %d" % (np.median(binaries), max(binaries)))


if __name__ == "__main__":
    main()
