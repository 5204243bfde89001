"""Statistics over seeds: Student-t intervals, the paper's three findings, verified best of seeds."""

from __future__ import annotations

import numpy as np
import pandas as pd


def t95(dof: float) -> float:
    """The two-sided 95% quantile of Student's t with ``dof`` degrees of freedom."""
    from scipy.stats import t

    return float(t.ppf(0.975, dof))


def ci95(x: pd.Series) -> float:
    """Half-width of the 95% interval of the mean (Student t: there are only a few seeds)."""
    return float(t95(len(x) - 1) * x.std(ddof=1) / np.sqrt(len(x))) if len(x) > 1 else float("nan")


def near_oracle(frame: pd.DataFrame) -> pd.Series:
    """Per spec: exact robustness within 0.1 of the oracle's (the oracle gap tables' share)."""
    return (frame.oracle_robustness - frame.robustness) <= 0.1


#: The paper's three findings, as differences of success rate (a minus b) that should be > 0,
#: except where ``expect`` says the paper found no gain.
FINDINGS = [
    ("1. Tree-LSTM beats the sequential encoder", [("tree", "seq", "gain"), ("tree_attn", "seq_attn", "gain")]),
    ("2. attention helps seq and Tree-LSTM, not the GNN",
     [("seq_attn", "seq", "gain"), ("tree_attn", "tree", "gain"), ("gnn_attn", "gnn", "no gain")]),
    ("3. Tree-LSTM beats the GNN", [("tree", "gnn", "gain"), ("tree_attn", "gnn_attn", "gain")]),
]


FINDING_COLUMNS = ["finding", "comparison", "paper_expects", "success_difference", "ci95", "seeds", "verdict"]


def _welch_ci(xa: pd.Series, xb: pd.Series) -> float:
    """Half-width of the Welch 95% interval of mean(xa) - mean(xb); NaN with one seed on a side."""
    va, vb = (xa.var(ddof=1) / len(xa), xb.var(ddof=1) / len(xb)) if min(len(xa), len(xb)) > 1 else (np.nan, np.nan)
    se = float(np.sqrt(va + vb))
    if se > 0:
        dof = (va + vb) ** 2 / (va ** 2 / (len(xa) - 1) + vb ** 2 / (len(xb) - 1))
        return t95(dof) * se
    return float("nan") if np.isnan(se) else 0.0


def findings(per_run: pd.DataFrame) -> pd.DataFrame:
    """Each finding's comparisons of paper-objective success over seeds (Welch 95% interval).

    ``per_run``: one row per (model, objective, seed) with its ``success``. A comparison
    supports a gain when the interval of the difference lies above 0, contradicts it when
    below, and is unresolved otherwise; a "no gain" comparison is supported unless the
    interval lies above 0.
    """
    runs = per_run[per_run.objective == "paper"]
    rows = []
    for finding, comparisons in FINDINGS:
        for a, b, expect in comparisons:
            xa, xb = runs[runs.model == a].success, runs[runs.model == b].success
            if xa.empty or xb.empty:
                continue
            diff = float(xa.mean() - xb.mean())
            ci = _welch_ci(xa, xb)
            lo, hi = diff - ci, diff + ci
            if np.isnan(ci):
                verdict = "one seed: no interval"
            elif expect == "gain":
                verdict = "supported" if lo > 0 else "contradicted" if hi < 0 else "not resolved"
            else:
                verdict = "contradicted (attention helps)" if lo > 0 else "supported"
            rows.append({"finding": finding, "comparison": f"{a} - {b}", "paper_expects": expect,
                         "success_difference": diff, "ci95": ci, "seeds": f"{len(xa)}/{len(xb)}", "verdict": verdict})
    return pd.DataFrame(rows, columns=FINDING_COLUMNS)


def best_of_seeds(main: pd.DataFrame) -> pd.DataFrame:
    """Per model: run every seed's controller on a spec and keep the rollout with the highest
    exact robustness (a check the dynamics make exact and cheap), against one seed's mean."""
    main = main.assign(spec=main.groupby(["model", "objective", "seed"]).cumcount())
    best = main.groupby(["model", "objective", "spec"], as_index=False).robustness.max()
    out = best.groupby(["model", "objective"], as_index=False).agg(
        best_of_seeds_success=("robustness", lambda r: float((r > 0).mean())),
        best_of_seeds_robustness=("robustness", "mean"))
    one = main.groupby(["model", "objective"], as_index=False).agg(
        one_seed_success=("success", "mean"), seeds=("seed", "nunique"))
    return one.merge(out, on=["model", "objective"])[
        ["model", "objective", "seeds", "one_seed_success", "best_of_seeds_success", "best_of_seeds_robustness"]]
