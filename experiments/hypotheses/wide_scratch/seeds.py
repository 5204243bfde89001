"""The three seeds of the 64-unit recipe against issue #11's targets: per seed and their mean.

    .venv/bin/python -m experiments.hypotheses.wide_scratch.seeds results/hypotheses/wide_scratch/eval_seeds

Reads ``bench_hypotheses.py``'s ``sweep.csv``, ``per_type.csv`` and ``refined.csv`` in that folder
(its models: the K = 1 baseline and the seeds' ``7_pool`` runs) and writes ``seeds.md`` beside them.
"vs K = 1" is against the single-hypothesis controller timed in the same run (the benchmark's
``latency_vs_k1``); "vs its own k = 1" against the same model with its hypothesis 0 alone.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pandas as pd

COLUMNS = {"success": "T1-T4", "mean_robustness": "mean robustness", "success_T'1": "T'1",
           "success_T'2": "T'2", "success_T'3": "T'3", "latency_vs_k1": "vs K = 1, interleaved",
           "latency_vs_k1_alone": "vs K = 1, alone", "vs_own_k1_alone": "vs its own k = 1, alone"}


def _table(frame: pd.DataFrame, first: str) -> str:
    lines = ["| " + " | ".join(frame.columns) + " |", "|" + "---|" * len(frame.columns)]
    for _, row in frame.iterrows():
        cells = [str(v) if k == first else (f"{v:.3f}" if isinstance(v, float) else str(v)) for k, v in row.items()]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _label(samples: int, k: int, early: int) -> str:
    return (f"k = {k}" + (f" ({k - samples} learned + {samples} sampled)" if samples else "")
            + (f", early = {early}" if early < k else ""))


def main(folder: str) -> None:
    out = Path(folder)
    sweep = pd.read_csv(out / "sweep.csv")
    if "early" not in sweep:  # written before --early: every row rolls out all k
        sweep["early"] = sweep["k"]
    seeds = sorted(sweep[sweep.trained_k > 1].model.unique())
    parts = [f"# The 64-unit recipe over {len(seeds)} seeds\n",
             f"From `{out}/sweep.csv`, `per_type.csv` and `refined.csv` by `seeds.py`.\n"]
    if "samples" not in sweep:  # written before --samples
        sweep["samples"] = 0
    own = sweep[(sweep.k == 1) & (sweep.samples == 0)].set_index("model").latency_b1_alone_ms
    sweep["vs_own_k1_alone"] = sweep.latency_b1_alone_ms / sweep.model.map(own)  # hypothesis 0 of the same model
    multi = sweep[sweep.trained_k > 1]
    cases = {(int(r.samples), int(r.k), int(r.early)) for r in multi.itertuples() if r.k == r.trained_k + r.samples}
    for samples, k, early in sorted(cases, key=lambda c: (c[0], c[1], c[2] < c[1], -c[2])):  # all k first, then E down
        sel = multi[(multi.samples == samples) & (multi.k == k) & (multi.early == early)]
        rows = sel.set_index("model").loc[seeds, list(COLUMNS)].rename(columns=COLUMNS)
        summary = pd.concat([rows, rows.mean().to_frame("mean").T, rows.std(ddof=1).to_frame("sd").T])
        summary.index.name = "seed"
        parts += [f"## {_label(samples, k, early)}\n", _table(summary.reset_index(), "seed"), ""]
    per_type = pd.read_csv(out / "per_type.csv")
    if "samples" not in per_type:
        per_type["samples"] = 0
    per_type = per_type[per_type.model.isin(seeds)]
    for samples, grp in per_type.groupby("samples", sort=True):  # each at its widest k
        k = int(grp.k.max())
        wide = grp[grp.k == k].pivot_table(index="group", columns="model", values="success")[seeds]
        wide["mean"] = wide.mean(axis=1)
        parts += [f"## Table VII rows at {_label(int(samples), k, k)} (success; any early E gives the same)\n",
                  _table(wide.reset_index(), "group"),
                  f"\nLowest row mean: {wide['mean'].min():.3f} ({wide['mean'].idxmin()}).", ""]
    refined_path = out / "refined.csv"
    if refined_path.exists():
        refined = pd.read_csv(refined_path)
        refined = refined[refined.model.isin(seeds)]
        wide = refined.pivot_table(index="set", columns="model", values="refined_success")[seeds]
        wide["mean"] = wide.mean(axis=1)
        steps, starts = int(refined.steps.iloc[0]), int(refined.starts.iloc[0])
        parts += [f"## Refined from the proposals ({steps} steps, {starts} starts; success)\n",
                  _table(wide.reset_index(), "set"), ""]
    (out / "seeds.md").write_text("\n".join(parts))
    print((out / "seeds.md").read_text())


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "results/hypotheses/wide_scratch/eval_seeds")
