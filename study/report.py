"""``report.md`` (from ``report_template.md``), the tables' CSVs beside it, and the figures."""

from __future__ import annotations

import dataclasses
import json
from importlib.resources import files
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from infra.provenance import atomic_write, git_revision, write_text
from study.plots import plot_gallery, plot_refinement_curves, plot_training_curves
from study.tables import NO_NETWORK, adaptation_summary

NOTES = {"tiny": "**This is a tiny smoke run**: its numbers mean nothing.\n\n",
         "quick": "**This is a quick run** (small budgets, evaluation on a subset); its numbers are indicative only.\n\n"}


def _fmt(mean: float, ci: float) -> str:
    return f"{mean:.3f}" if np.isnan(ci) else f"{mean:.3f} ± {ci:.3f}"


def _md(df: pd.DataFrame) -> str:
    return df.to_markdown(index=False, floatfmt=".3f")


def _with_intervals(t: pd.DataFrame) -> pd.DataFrame:
    """Success and robustness as 'mean ± ci' text."""
    t = t.copy()
    t["success"] = [_fmt(m, c) for m, c in zip(t.success, t.success_ci)]
    t["robustness"] = [_fmt(m, c) for m, c in zip(t.robustness, t.robustness_ci)]
    return t


def _refined_md(t: pd.DataFrame) -> pd.DataFrame:
    return _with_intervals(t)[["model", "objective", "seeds", "proposal_success", "success", "robustness",
                               "oracle_robustness", "gap", "within_0_1", "seconds_per_spec"]]


def _refined_rows(per_type: pd.DataFrame) -> pd.DataFrame:
    """Per type: success before / after refinement of the oracle-guided runs and the baseline."""
    keep = per_type[(per_type.objective == "oracle") | (per_type.model == NO_NETWORK)]
    if keep.empty:
        return pd.DataFrame({"note": ["no oracle-guided run"]})
    keep = keep.assign(name=keep.model + ", " + keep.objective)
    wide = keep.pivot_table(index=["row", "type"], columns="name", values=["proposal_success", "success"])
    wide.columns = [f"{n}: {'network' if v == 'proposal_success' else 'refined'}" for v, n in wide.columns]
    wide = wide[[c for c in wide.columns if not (c.startswith(NO_NETWORK) and c.endswith("network"))]]
    return wide.reset_index()


def closed_loop_summary(table: pd.DataFrame) -> pd.DataFrame:
    """Success per disturbance scale (rows) and controller (columns), then each controller's median
    compute per control step."""
    success = table.pivot_table(index=["scale", "target_drop"], columns="controller", values="success_rate",
                                sort=False).reset_index()
    steps = table.groupby("controller", sort=False).step_ms_median.median()
    row = {"scale": "ms per step", "target_drop": "", **{c: round(v, 4) for c, v in steps.items()}}
    return pd.concat([success, pd.DataFrame([row])], ignore_index=True)


def headline(tables: dict[str, pd.DataFrame]) -> pd.DataFrame:
    """The best controller (highest mean T1-T4 success, network alone) in one row: T1-T4, each of
    T'1-T'3, its worst Table VII row and its robustness gap to the oracle."""
    t2 = tables["table_ii"]
    best = t2.loc[t2.success.idxmax()]
    model, objective = best["model"], best["objective"]
    row: dict[str, Any] = {"model": model, "objective": objective, "seeds": int(best["seeds"]),
                           "T1-T4": _fmt(best["success"], best["success_ci"])}
    t6 = tables["table_vi"]
    for _, r in t6[(t6.model == model) & (t6.objective == objective)].iterrows():
        row[r["template"]] = f"{r['success']:.3f}"
    per_type = tables["table_vii_oracle" if objective == "oracle" else "table_vii"]
    if model in per_type:
        worst = per_type.loc[per_type[model].idxmin()]
        row["worst Table VII row"] = f"{worst[model]:.3f} (row {worst['row']})"
    gap = tables["oracle_gap"]
    g = gap[(gap.model == model) & (gap.objective == objective)]
    if len(g):
        row["gap to the oracle"] = f"{g.gap.iloc[0]:.3f}"
    return pd.DataFrame([row])


def write_report(out: Path, cfg: Any, tables: dict[str, pd.DataFrame], runtime: pd.DataFrame, machine: str,
                 figures: list[str], seconds: float, extras: dict[str, pd.DataFrame]) -> None:
    """Every table as CSV, and ``report.md``: the template filled with the tables in markdown."""
    for name, df in tables.items():
        atomic_write(out / f"{name}.csv", lambda p, df=df: df.to_csv(p, index=False))
    t2 = _with_intervals(tables["table_ii"]).drop(columns=["success_ci", "robustness_ci"])
    template = files("study").joinpath("report_template.md").read_text(encoding="utf-8")
    text = template.format(
        preset=cfg.preset, note=NOTES.get(cfg.preset, ""), revision=git_revision(), minutes=f"{seconds / 60:.1f}",
        machine=machine, config=json.dumps(dataclasses.asdict(cfg)), headline=_md(headline(tables)), table_ii=_md(t2),
        findings=_md(tables["findings"]), best_of_seeds=_md(tables["best_of_seeds"]),
        table_vii=_md(tables["table_vii"]), table_vii_oracle=_md(tables["table_vii_oracle"]), table_vi=_md(tables["table_vi"]), oracle_gap=_md(tables["oracle_gap"]),
        refined=_md(_refined_md(tables["refined"])), refine_steps=cfg.refine_steps, refine_lr=cfg.refine_lr,
        no_network=NO_NETWORK, refined_per_type=_md(_refined_rows(tables["refined_per_type"])),
        runtime=runtime.to_markdown(index=False, floatfmt=".4g"), warm_start=_md(extras["warm_start"]),
        adaptation=_md(adaptation_summary(extras["adaptation"])), adaptation_steps=cfg.adaptation_steps,
        closed_loop=_md(closed_loop_summary(extras["closed_loop"])),
        figures="\n".join(f"![{f}]({f})" for f in figures))
    write_text(out / "report.md", text)


def figures(out: Path, runs: list[dict[str, Any]], evals: pd.DataFrame, best: str) -> list[str]:
    """Training curves, refinement curves and a gallery of the best run's trajectories; their file names."""
    figs = []
    groups: dict[str, list[pd.DataFrame]] = {}
    for r in runs:
        log = Path(r["run_dir"]) / "log.csv"
        if log.exists():
            label = r["model"] + (", oracle-guided" if r["objective"] == "oracle" else "")
            groups.setdefault(label, []).append(pd.read_csv(log))
    if groups:
        plot_training_curves(groups, out / "training_curves.png",
                             "held-out success and robustness during training (mean over seeds, range shaded)")
        figs.append("training_curves.png")
    curves_path = out / "refine_curves.csv"
    if curves_path.exists():
        curves = pd.read_csv(curves_path)
        plot_refinement_curves(curves[curves.set == "main"], out / "refinement_curves.png",
                               "T1-T4: test-time refinement of each model's controls (mean over seeds); "
                               "dashed: from zero controls")
        figs.append("refinement_curves.png")
    rows = evals[(evals.run == best) & (evals.set == "main")].groupby("row_label", sort=False).head(1).head(6)
    if len(rows):
        plot_gallery(list(rows.itertuples(index=False)), out / "gallery.png", f"Trajectories of {best} on test specifications")
        figs.append("gallery.png")
    return figs


def attention_figure(out: Path, runs: list[dict[str, Any]], main_set: str) -> list[str]:
    """The attention heat map of the first seq_attn run on the set's first spec, if there is one."""
    from neural.checkpoint import load_checkpoint
    from neural.data import load_specs
    from study.extras import attention_heatmap

    attn_runs = [r for r in runs if r["model"] == "seq_attn"]
    if not attn_runs:
        return []
    specs = load_specs(main_set)
    model, _ = load_checkpoint(Path(attn_runs[0]["run_dir"]) / "checkpoint.pt")
    return ["attention_seq_attn.png"] if attention_heatmap(model, specs.formulas[0], specs.regions[0],
                                                           out / "attention_seq_attn.png") else []
