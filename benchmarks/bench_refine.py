"""Test-time refinement: success and time against steps, from the network's proposal and from zero controls.

    .venv/bin/python benchmarks/bench_refine.py [--model results/paper/runs/tree_attn_oracle_s0/checkpoint.pt]
        [--dataset data/test_main.parquet] [--steps 200] [--check-every 10]

Both starts run in this process on the same specifications (one torch thread), so their
times compare. Prints a table per start (success and mean exact robustness of the best
controls so far at each scored step) and the oracle's median time per spec from the
dataset's generation. Nothing here is a test.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy: BLAS on one thread, as torch is

import argparse  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import torch  # noqa: E402

from neural.refine import RefineConfig, refine, refine_controls  # noqa: E402
from neural.checkpoint import load_checkpoint  # noqa: E402
from neural.data import load_specs  # noqa: E402
from specs.spec import spec_list


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="results/paper/runs/tree_attn_oracle_s0/checkpoint.pt")
    ap.add_argument("--dataset", default="data/test_main.parquet")
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--check-every", type=int, default=10)
    ap.add_argument("--lr", type=float, default=0.05)
    args = ap.parse_args()
    torch.set_num_threads(1)
    model, _ = load_checkpoint(args.model)
    specs = load_specs(args.dataset)
    oracle = specs.frame["robustness"].to_numpy() if "robustness" in specs.frame else None
    cfg = RefineConfig(steps=args.steps, lr=args.lr, check_every=args.check_every)
    print(f"{len(specs)} specs from {args.dataset}; model {args.model}; {platform.machine()}, 1 torch thread")

    t0 = time.perf_counter()
    with torch.no_grad():
        model(model.prepare(list(specs.formulas), list(specs.regions)))
    proposal_s = time.perf_counter() - t0
    runs = {"network proposal": refine(model, spec_list(specs.formulas, specs.regions), cfg)}
    zeros = np.zeros((len(specs), model.problem.T, model.problem.system.control_dim))
    runs["zero controls"] = refine_controls(model.problem, spec_list(specs.formulas, specs.regions), zeros, cfg)
    for name, res in runs.items():
        per_step = res.seconds / max(args.steps, 1)
        rows = [{"step": k, "success": float((r > 0).mean()), "mean_robustness": float(r.mean()),
                 **({"within_0.1_of_oracle": float(((oracle - r) <= 0.1).mean())} if oracle is not None else {}),
                 "seconds_per_spec": (k * per_step + (proposal_s if name == "network proposal" else 0)) / len(specs)}
                for k, r in zip(res.trace_steps, res.trace)]
        print(f"\n## from the {name} (refinement {res.seconds:.1f} s in all)\n")
        print(pd.DataFrame(rows).to_markdown(index=False, floatfmt=".4g"))
    if "solve_time_s" in specs.frame:
        print(f"\noracle: median {specs.frame.solve_time_s.median():.4g} s per spec (dataset generation)")
    if oracle is not None:
        print(f"oracle: mean exact robustness {oracle.mean():.3f}")


if __name__ == "__main__":
    main()
