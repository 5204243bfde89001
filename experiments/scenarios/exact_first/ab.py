"""certify(best=True, bound=True) on linear systems before and after the exact MILP ran first, in one
process, alternating per case.

    git show 730aa17:oracle/certify.py > /tmp/certify_old.py
    .venv/bin/python -m experiments.scenarios.exact_first.ab ReachAvoid:10 ReachAvoid:25 ReachAvoid:50 \
        EitherOr:20 NarrowPassage:25 RandomMultitarget:25 DoorPuzzle:25 > results/scenarios/exact_first/ab.jsonl

Each argument: scenario:T (stlpy's scenarios, benchmarks/scenarios/; HiGHS limit 60 s, certify's default).
One JSON line per case and code: wall s, status, robustness, upper bound, where the witness came from,
whether the NLP ran.
"""
import importlib.util
import json
import sys
import time
from dataclasses import replace

import stl
from benchmarks.bench_scenarios import _case_inputs
from experiments import REPO
from oracle.nlp import NLPOracle
from specs.spec import Spec


def load(name: str, path: str):
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


codes = {"old": load("certify_old", "/tmp/certify_old.py"), "new": load("certify_new", str(REPO / "oracle/certify.py"))}
cases = [(c.split(":")[0], int(c.split(":")[1])) for c in sys.argv[1:]]
_, _, p = _case_inputs("ReachAvoid", 10)
for mod in codes.values():  # warm-up: IPOPT, HiGHS and CasADi loaded outside the timed calls
    mod.certify(Spec(stl.parse("F[0,2] x[0] > 1.5"), {}), replace(p, T=2, x_min=None, x_max=None), best=True)
for name, T in cases:
    phi, regs, prob = _case_inputs(name, T)
    for label, mod in codes.items():
        t0 = time.perf_counter()
        r = mod.certify(Spec(phi, regs), prob, nlp=NLPOracle(), best=True, bound=True)
        wall = time.perf_counter() - t0
        print(json.dumps({"case": f"{name} T={T}", "code": label, "wall_s": round(wall, 2), "status": r.status.value,
                          "robustness": r.robustness, "upper_bound": r.upper_bound,
                          "witness_from": r.extras.get("witness_from", "nlp" if r.certified else ""),
                          "nlp_run": not r.extras.get("nlp_skipped", False),
                          "milp_s": r.extras.get("relaxation_time_s")}), flush=True)
