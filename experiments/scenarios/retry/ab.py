"""The witness retry before and after 223733f, in one process, alternating per case (MILP level: relaxation_bound only).

    git show 7d7a7c1:oracle/relaxation.py > /tmp/relaxation_old.py
    .venv/bin/python -m experiments.scenarios.retry.ab oracle/relaxation.py ReachAvoid:25:60 ReachAvoid:50:60 \
        EitherOr:20:60 NarrowPassage:25:60 MultiTarget:25:60 DoorPuzzle:25:60 SteppingStones:15:60

Each argument: scenario:T:HiGHS time limit (s). One JSON line per case and code: wall s, status, witness,
robustness, bound, and every solve (HiGHS s, status, milp or lp).
"""
import importlib.util
import json
import sys
import time

from benchmarks.bench_scenarios import _case_inputs
from specs.spec import Spec


def load(name, path):
    spec = importlib.util.spec_from_file_location(name, path); m = importlib.util.module_from_spec(spec)
    sys.modules[name] = m; spec.loader.exec_module(m); return m
old = load("relax_old", "/tmp/relaxation_old.py"); new = load("relax_new", sys.argv[1])
cases = [(c.split(":")[0], int(c.split(":")[1]), float(c.split(":")[2])) for c in sys.argv[2:]]
from dataclasses import replace

import stl

for mod in (old, new):  # warm-up
    _, _, p = _case_inputs("ReachAvoid", 10); mod.relaxation_bound(Spec(stl.parse("F[0,2] x[0] > 1.5"), {}), replace(p, T=2))
for name, T, lim in cases:
    phi, regs, prob = _case_inputs(name, T)
    for label, mod in (("old", old), ("new", new)):
        calls = []
        real = mod._solve
        def counting(*a, **k):
            r = real(*a, **k); calls.append((round(r[2], 2), r[0], "lp" if k.get("fix_binaries") is not None or (len(a) > 5 and a[5] is not None) else "milp")); return r
        mod._solve = counting
        t0 = time.perf_counter(); r = mod.relaxation_bound(Spec(phi, regs), prob, time_limit_s=lim); wall = time.perf_counter() - t0
        mod._solve = real
        print(json.dumps({"case": f"{name} T={T} limit={lim}", "code": label, "wall_s": round(wall, 2), "status": r.status.value,
                          "witness": r.has_witness, "robustness": r.robustness, "upper_bound": r.upper_bound, "solves": calls}), flush=True)
