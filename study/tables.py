"""The report's tables, computed from the per-spec frames of the evaluate and refine stages."""

from __future__ import annotations

import numpy as np
import pandas as pd

from specs import paper_tables
from study.stats import best_of_seeds, ci95, findings, near_oracle

#: The ``model`` label of refinement from zero controls (no network): the baseline.
NO_NETWORK = "none (zero controls)"


def build_tables(evals: pd.DataFrame) -> dict[str, pd.DataFrame]:
    """All report tables from the per-spec evaluation frame (one row per run x spec)."""
    main = evals[evals.set == "main"].copy()
    extra = evals[evals.set == "extra"]
    main["row"] = main["type"].map(lambda k: paper_tables.paper_type(k).row)
    per_run = main.groupby(["model", "objective", "seed"], as_index=False).agg(
        success=("success", "mean"), robustness=("robustness", "mean"))
    t2 = per_run.groupby(["model", "objective"], as_index=False).agg(
        success=("success", "mean"), success_ci=("success", ci95), robustness=("robustness", "mean"),
        robustness_ci=("robustness", ci95), seeds=("seed", "nunique"))
    none = (np.nan, np.nan)  # our multi-hypothesis models have no paper row
    t2["paper_success"] = t2.model.map(lambda m: paper_tables.PAPER_TABLE_II.get(m, none)[1])
    t2["paper_robustness"] = t2.model.map(lambda m: paper_tables.PAPER_TABLE_II.get(m, none)[0])
    t7 = main[main.objective == "paper"].groupby(["row", "model"], as_index=False).success.mean()
    t7 = t7.pivot(index="row", columns="model", values="success")
    t7.insert(0, "type", [paper_tables.PAPER_TYPES[r - 1].label for r in t7.index])
    for m in [c for c in t7.columns if c in paper_tables.PAPER_TABLE_II]:
        t7[f"{m} (paper)"] = [paper_tables.PAPER_TABLE_VII[m][r - 1].success for r in t7.index]
    t6 = extra.groupby(["template", "model", "objective"], as_index=False).agg(
        success=("success", "mean"), robustness=("robustness", "mean"))
    t6["paper_success"] = [paper_tables.PAPER_TABLE_VI.get(m, {}).get(t, (np.nan, np.nan))[1]
                           for m, t in zip(t6.model, t6.template)]
    gap = main.assign(gap=main.robustness - main.oracle_robustness,
                      within=near_oracle(main))
    tg = gap.groupby(["model", "objective"], as_index=False).agg(
        neural_robustness=("robustness", "mean"), oracle_robustness=("oracle_robustness", "mean"),
        gap=("gap", "mean"), within_0_1=("within", "mean"), oracle_upper_bound=("upper_bound", "mean"))
    tg_type = gap.groupby(["row", "model", "objective"], as_index=False).agg(
        gap=("gap", "mean"), within_0_1=("within", "mean"), upper_bound=("upper_bound", "mean"))
    t7o = main[main.objective == "oracle"].groupby(["row", "model"], as_index=False).success.mean()
    t7o = t7o.pivot(index="row", columns="model", values="success") if len(t7o) else pd.DataFrame(index=t7.index)
    t7o.insert(0, "type", [paper_tables.PAPER_TYPES[r - 1].label for r in t7o.index])
    return {"table_ii": t2, "table_vii": t7.reset_index(), "table_vii_oracle": t7o.reset_index(), "table_vi": t6, "oracle_gap": tg,
            "oracle_gap_per_type": tg_type, "findings": findings(per_run), "best_of_seeds": best_of_seeds(main)}


def refined_tables(refined: pd.DataFrame) -> dict[str, pd.DataFrame]:
    """Network + refinement against the network alone and refinement without a network (T1-T4)."""
    refined = refined.assign(proposal_ok=refined.proposal_robustness > 0,
                             gap=refined.robustness - refined.oracle_robustness)
    main = refined[refined.set == "main"]
    main = main.assign(within=near_oracle(main), row=main["type"].map(lambda k: paper_tables.paper_type(k).row))
    per_run = main.groupby(["model", "objective", "seed"], as_index=False).agg(
        proposal_success=("proposal_ok", "mean"), success=("success", "mean"), robustness=("robustness", "mean"),
        oracle_robustness=("oracle_robustness", "mean"), within_0_1=("within", "mean"),
        seconds_per_spec=("seconds_per_spec", "first"))
    t = per_run.groupby(["model", "objective"], as_index=False).agg(
        proposal_success=("proposal_success", "mean"), success=("success", "mean"),
        success_ci=("success", ci95), robustness=("robustness", "mean"), robustness_ci=("robustness", ci95),
        oracle_robustness=("oracle_robustness", "mean"), within_0_1=("within_0_1", "mean"),
        seconds_per_spec=("seconds_per_spec", "mean"), seeds=("seed", "nunique"))
    t["gap"] = t.robustness - t.oracle_robustness
    per_type = main.groupby(["row", "model", "objective"], as_index=False).agg(
        proposal_success=("proposal_ok", "mean"), success=("success", "mean"), gap=("gap", "mean"))
    per_type.insert(1, "type", [paper_tables.PAPER_TYPES[r - 1].label for r in per_type.row])
    extra = refined[refined.set == "extra"]
    t_extra = extra.groupby(["template", "model", "objective"], as_index=False).agg(
        proposal_success=("proposal_ok", "mean"), success=("success", "mean"), robustness=("robustness", "mean"))
    return {"refined": t, "refined_per_type": per_type, "refined_extra": t_extra}


def adaptation_summary(ad: pd.DataFrame) -> pd.DataFrame:
    """Adapting the decoder against training from scratch: share reached, median steps and time."""
    if ad.empty:
        return pd.DataFrame({"note": ["the best model failed no evaluated specification"]})
    return pd.DataFrame([
        {"method": "adapt decoder", "specs": len(ad), "reached": ad.adapt_reached.mean(),
         "median_steps": ad.adapt_steps.median(), "median_s": ad.adapt_s.median()},
        {"method": "from scratch", "specs": len(ad), "reached": ad.scratch_reached.mean(),
         "median_steps": ad.scratch_steps.median(), "median_s": ad.scratch_s.median()},
    ])
