"""Batch-1 time per spec of a controller on a certified set's pairs, each from its own start.

    .venv/bin/python -m benchmarks.bench_telograf_latency --model RUN --set SET [--specs 100]
        [--refine 20 --refine-starts 4] [--out DIR]

One process, one torch thread and one BLAS thread. For each of ``--specs`` pairs spread over the
set (after 5 warm-up calls): the network alone (``neural.propose.propose``: the encoding, every
hypothesis's rollout and the exact check) and, with ``--refine``, the proposal plus that many
gradient steps (``neural.refine.refine``). The oracle's column is the set's own ``solve_time_s``
for the same pairs (near-optimal robustness and its bound, as ``study dataset`` ran it, on
whatever else the machine ran then): for scale only, not a paired timing. Medians and p90 per
family; ``latency.csv`` has every call.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from threadpoolctl import threadpool_limits

from neural.checkpoint import load_checkpoint
from neural.data import load_specs
from neural.propose import propose
from neural.refine import RefineConfig, refine


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", required=True, help="checkpoint or run directory")
    ap.add_argument("--set", required=True, help="certified set of pairs (x0, phi)")
    ap.add_argument("--specs", type=int, default=100, help="pairs timed, spread over the set")
    ap.add_argument("--refine", type=int, default=0, metavar="STEPS", help="also time proposal + STEPS refinement steps")
    ap.add_argument("--refine-starts", type=int, default=1, metavar="N")
    ap.add_argument("--out", default=None, help="folder for latency.csv and summary.json")
    args = ap.parse_args(argv)
    if args.specs < 1 or args.refine < 0:
        ap.error("--specs must be >= 1 and --refine >= 0")
    torch.set_num_threads(1)
    path = Path(args.model)
    model, _ = load_checkpoint(path / "checkpoint.pt" if path.is_dir() else path)
    model.eval()
    data = load_specs(args.set)
    specs, frame = data.specs, data.frame
    pick = np.linspace(0, len(specs) - 1, num=min(args.specs + 5, len(specs))).round().astype(int)
    cfg = RefineConfig(steps=args.refine, starts=args.refine_starts) if args.refine else None
    rows = []
    with threadpool_limits(1), torch.no_grad():
        for n, i in enumerate(pick):
            spec = specs[i]
            t0 = time.perf_counter()
            prop = propose(model, [spec])
            t1 = time.perf_counter()
            row = {"row": int(i), "family": str(frame["type"].iloc[i]) if "type" in frame else "",
                   "network_ms": (t1 - t0) * 1e3, "network_robustness": float(prop.robustness[0]),
                   "oracle_s": float(frame["solve_time_s"].iloc[i]) if "solve_time_s" in frame else float("nan")}
            if cfg is not None:
                with torch.enable_grad():
                    t0 = time.perf_counter()
                    ref = refine(model, [spec], cfg)
                    row["refined_ms"] = (time.perf_counter() - t0) * 1e3
                    row["refined_robustness"] = float(ref.robustness[0])
            if n >= 5:  # the first 5: warm-up (weights built, code compiled)
                rows.append(row)
    df = pd.DataFrame(rows)
    cols = ["network_ms", "oracle_s"] + (["refined_ms"] if cfg is not None else [])
    summary = {"model": str(args.model), "set": str(args.set), "specs": len(df), "refine": args.refine,
               "refine_starts": args.refine_starts, "per_family": {}}
    for fam, part in [("all", df), *df.groupby("family")]:
        summary["per_family"][fam] = {f"{c}_median": float(part[c].median()) for c in cols} | {
            f"{c}_p90": float(part[c].quantile(0.9)) for c in cols} | {"specs": len(part)}
    print(f"{'family':<12} {'specs':>5} " + " ".join(f"{c + ' median':>18} {'p90':>8}" for c in cols))
    for fam, s in summary["per_family"].items():
        print(f"{fam:<12} {s['specs']:>5} " + " ".join(f"{s[c + '_median']:>18.3f} {s[c + '_p90']:>8.3f}" for c in cols))
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        df.to_csv(out / "latency.csv", index=False)
        (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")


if __name__ == "__main__":
    main()
