"""The MIP start, before and after in one process: stlpy's DoorPuzzle (T = 25, 50) with the exact
MILP started from the NLP's best point (``relaxation_bound(start=...)``) and without a start,
alternately, each with the same HiGHS time limit.

    .venv/bin/python -m experiments.scenarios.mip_start.ab [--limit 120] [--horizons 25 50] > results/scenarios/mip_start/ab.jsonl

The NLP point is certify's: ``NLPOracle.solve(best=True)`` (the full beta continuation, then the
restarts), with a wall-time limit generous enough that IPOPT stops on its own criteria.
"""

from __future__ import annotations

import argparse
import json
import time

from benchmarks.bench_scenarios import _case_inputs
from oracle.nlp import NLPConfig, NLPOracle
from oracle.relaxation import RelaxationConfig, relaxation_bound
from specs.spec import Spec


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--limit", type=float, default=120.0, help="HiGHS's limit per solve (s)")
    ap.add_argument("--horizons", type=int, nargs="+", default=[25, 50])
    ap.add_argument("--scenario", default="DoorPuzzle")
    args = ap.parse_args()
    for T in args.horizons:
        phi, regions, problem = _case_inputs(args.scenario, T)
        t0 = time.perf_counter()
        nlp = NLPOracle(NLPConfig(time_limit_s=300.0, call_time_limit_s=900.0)).solve(Spec(phi, regions), problem,
                                                                                     best=True, rng=0)
        row = {"scenario": args.scenario, "T": T, "nlp_status": nlp.status.value, "nlp_robustness": nlp.robustness,
               "nlp_s": round(time.perf_counter() - t0, 2), "limit_s": args.limit}
        for name, start in (("with_start", nlp.controls), ("no_start", None)):
            t0 = time.perf_counter()
            res = relaxation_bound(Spec(phi, regions), problem, RelaxationConfig(time_limit_s=args.limit), start=start)
            row[name] = {"status": res.status.value, "robustness": res.robustness, "bound": res.proven_bound,
                         "witness": res.has_witness, "s": round(time.perf_counter() - t0, 2)}
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
