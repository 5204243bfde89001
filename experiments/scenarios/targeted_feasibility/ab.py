"""A/B of the targeted search (measured, not adopted; results/scenarios/README.md): HiGHS maximising with an objective bound (now) against a feasibility
program (root >= target as a row, no objective, HiGHS's cut pool limited to POOL), then an LP with its
binaries fixed that maximises the root again. Both through oracle.relaxation.relaxation_bound (the
witness polish included), twice each, the best time printed.

    .venv/bin/python -m experiments.scenarios.targeted_feasibility.ab 10,100 > results/scenarios/targeted_feasibility/ab.txt
"""
import sys
import time

import highspy

import benchmarks.bench_scenarios as bs
import oracle.milp as M
import oracle.relaxation as R
import oracle.search as search
from oracle.milp import solve
from specs.spec import Spec


def targeted_feas(model, root, config, solution, pool):
    time_limit_s = config.time_limit_s
    status, lp_bound, seconds = solve(model, root, time_limit_s, relax=True)
    if status != "optimal" or lp_bound is None or lp_bound <= config.target_gap:
        return "", None, seconds
    target = lp_bound - config.target_gap
    model.rows.append(({k: -c for k, c in root.coeffs.items()}, -(target + 1e-6 - root.const), False))
    zero = M.Expr({}, root.const, root.lo, root.hi)
    try:
        st, _, more = solve_opts(model, zero, time_limit_s, solution, pool)
    finally:
        model.rows.pop()
    seconds += more
    if solution and root.at(solution[0]) >= target:
        fixed = []
        st2, _, more2 = solve(model, root, time_limit_s, fixed, fix_binaries=solution[0])
        seconds += more2
        if fixed and st2 == "optimal" and root.at(fixed[0]) >= root.at(solution[0]):
            solution[0] = fixed[0]
        return "optimal", lp_bound, seconds
    solution.clear()
    return "", None, seconds

_orig_highs = highspy.Highs
def solve_opts(model, root, tl, solution, pool):
    class H(_orig_highs):
        def run(self):
            self.setOptionValue("mip_pool_soft_limit", pool)
            return super().run()
    highspy.Highs = H
    try:
        return solve(model, root, tl, solution)
    finally:
        highspy.Highs = _orig_highs

orig = search.targeted
cases = [("MultiTarget", 25), ("NarrowPassage", 50), ("NarrowPassage", 25), ("EitherOr", 50), ("MultiTarget", 50),
         ("RandomMultitarget", 25), ("DoorPuzzle", 25), ("ReachAvoid", 25), ("ReachAvoid", 50), ("EitherOr", 20), ("EitherOr", 25),
         ("ReachAvoid", 10), ("MultiTarget", 100), ("NarrowPassage", 100), ("EitherOr", 100), ("DoorPuzzle", 50), ("RandomMultitarget", 50)]
pools = [int(p) for p in sys.argv[1].split(",")] if len(sys.argv) > 1 else [10]
for name, T in cases:
    phi, regions, problem = bs._case_inputs(name, T)
    res = {}
    for rep in range(2):
        for lab in ["now"] + [f"feas{p}" for p in pools]:
            search.targeted = orig if lab == "now" else (lambda m, r, c, s, p=int(lab[4:]): targeted_feas(m, r, c, s, p))
            t0 = time.perf_counter(); r = R.relaxation_bound(Spec(phi, regions), problem, R.RelaxationConfig(time_limit_s=60)); dt = time.perf_counter() - t0
            res.setdefault(lab, []).append((dt, r.robustness, r.upper_bound, r.status.value))
    search.targeted = orig
    line = "  ".join(f"{k}: {min(d for d,_,_,_ in v):.2f}s rob {v[0][1]:.5f}" for k, v in res.items())
    print(f"{name:18s} T={T:3d} {line}", flush=True)
