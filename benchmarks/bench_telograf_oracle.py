"""The oracle on the TeLoGraF form: seconds to a first witness per family, on one environment.

    .venv/bin/python -m benchmarks.bench_telograf_oracle --problem benchmarks/problems/telograf_dubins.json \\
        [--per-family 8] [--seed 7] [--out DIR]

One process. For each family of ``specs.telograf``, ``--per-family`` specs drawn with ``--seed``
(index 100 on, apart from ``study dataset --set telograf``'s draws), each from its own start, go to
``oracle.certify`` to a first witness (``bound=False, best=False``: restarts, then the MILP where
the NLP finds none). Prints per family how many were certified, proved infeasible or left open,
how many witnesses were the steered guess itself (no NLP built), and the median and largest
seconds; with ``--out``, ``DIR/telograf_oracle.csv`` (one row per spec) and ``DIR/config.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import pandas as pd  # noqa: E402

from infra.provenance import git_revision, write_json  # noqa: E402
from oracle.certify import certify  # noqa: E402
from oracle.nlp import NLPOracle  # noqa: E402
from specs import telograf  # noqa: E402
from study.io import read_problem  # noqa: E402


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problem", required=True, help="a TeLoGraF environment's problem file")
    ap.add_argument("--per-family", type=int, default=8)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    revision = git_revision()
    problem = read_problem(args.problem)
    n = problem.system.state_dim
    nlp, rows = NLPOracle(), []
    for family in telograf.FAMILIES:
        for i in range(args.per_family):
            spec = telograf.draw(family, 100 + i, seed=args.seed, state_dim=n)
            t0 = time.perf_counter()
            res = certify(spec, problem.starting_at(spec.x0), nlp=nlp, bound=False, best=False, rng=i)
            rows.append({"family": family, "index": 100 + i, "status": res.status.value,
                         "witness_from": res.witness_from or "", "robustness": res.robustness,
                         "seconds": time.perf_counter() - t0})
            print(f"{family:10s} {i:2d} {res.status.value:10s} {res.witness_from or '-':8s} "
                  f"{rows[-1]['seconds']:7.2f} s", flush=True)
    frame = pd.DataFrame(rows)
    table = frame.groupby("family", sort=False).agg(
        specs=("status", "size"), certified=("status", lambda s: int((s == "feasible").sum())),
        infeasible=("status", lambda s: int((s == "infeasible").sum())),
        from_guess=("witness_from", lambda s: int((s == "guess").sum())),
        median_s=("seconds", "median"), max_s=("seconds", "max")).reset_index()
    print(table.to_string(index=False, float_format=lambda v: f"{v:.2f}"))
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        frame.to_csv(out / "telograf_oracle.csv", index=False)
        write_json(out / "config.json", {"args": vars(args), "revision": revision,
                                         "machine": f"{platform.processor() or platform.machine()}, {platform.system()}",
                                         "summary": json.loads(table.to_json(orient="records"))})


if __name__ == "__main__":
    main()
