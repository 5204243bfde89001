"""A controller against the oracle, per type of a certified set (any problem: the checkpoint's own).

    .venv/bin/python benchmarks/eval_per_type.py --model CKPT --dataset SET.parquet [--refine 20]
        [--out per_type.csv]

For every group of the certified set (the Table VII rows, or T'1-T'3): the network alone's
success and mean exact robustness (``neural.evaluation.evaluate``: one forward pass, the best
hypothesis by exact robustness), the oracle's mean robustness on the same specs (the set's
``robustness`` column: every spec is certified, so the oracle's success is 1), and, with
``--refine N``, the success after N refinement steps from the network's proposal. The last
row is the whole set. The evaluation refuses a set made for another problem than the
checkpoint's.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pandas as pd
import torch

from neural.checkpoint import load_checkpoint
from neural.data import load_specs
from neural.evaluation import evaluate
from neural.refine import RefineConfig
from study.io import check_dataset_problem


def per_type(checkpoint: str, dataset: str, refine: int = 0) -> pd.DataFrame:
    """One row per group (and one for the whole set): network and oracle side by side."""
    model, _ = load_checkpoint(checkpoint)
    check_dataset_problem(dataset, model.problem)  # a set made for another problem is refused
    specs = load_specs(dataset)
    net = evaluate(model, specs)
    frame = specs.frame[["group", "type", "robustness"]].rename(columns={"robustness": "oracle_robustness"})
    frame = frame.assign(network_success=net.success.to_numpy(), network_robustness=net.robustness.to_numpy())
    if refine:
        ref = evaluate(model, specs, refine=RefineConfig(steps=refine))
        frame = frame.assign(refined_success=ref.success.to_numpy())
    cols = [c for c in frame.columns if c not in ("group", "type")]
    g = frame.groupby("group", sort=False)
    table = g[cols].mean().assign(type=g["type"].agg(lambda t: t.iloc[0] if t.nunique() == 1 else "(several)"),
                                  specs=g.size()).reset_index()
    whole = frame[cols].mean().to_frame().T.assign(group="all", type="", specs=len(frame))
    return pd.concat([table, whole], ignore_index=True)[["group", "type", "specs", *cols]]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", required=True)
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--refine", type=int, default=0, help="also refine this many steps from the proposals")
    ap.add_argument("--out", default=None, help="write the table as CSV here")
    args = ap.parse_args()
    torch.set_num_threads(1)
    table = per_type(args.model, args.dataset, args.refine)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        table.to_csv(args.out, index=False, float_format="%.3f")
    print(table.to_string(index=False, float_format=lambda v: f"{v:.3f}"))
    print(json.dumps({"model": args.model, "dataset": args.dataset, "refine": args.refine}))


if __name__ == "__main__":
    main()
