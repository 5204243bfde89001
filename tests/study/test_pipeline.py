"""`study run --preset tiny`: every stage runs, every table and figure appears, reruns skip."""

from __future__ import annotations

import io
import json
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from specs import paper_tables, templates, type_keys
from study.tables import build_tables


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("tiny")
    proc = subprocess.run([sys.executable, "-m", "study.cli", "run", "--preset", "tiny", "--out", str(out), "--json"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    return out, json.loads(proc.stdout)


@pytest.mark.e2e
def test_tiny_run_writes_every_table_and_figure(tiny: tuple[Path, dict]) -> None:
    out, summary = tiny
    assert summary["ran"] == ["train", "evaluate", "refine", "extras", "closed_loop"] and summary["runs"] == 4
    for name in ("report.md", "config.json", "table_ii.csv", "table_vii.csv", "table_vi.csv", "oracle_gap.csv",
                 "oracle_gap_per_type.csv", "runtime.csv", "training_curves.png", "gallery.png",
                 "evaluations.parquet", "warm_start_runs.csv", "adaptation.csv", "attention_seq_attn.png",
                 "refined.parquet", "refined.csv", "refined_per_type.csv", "refined_extra.csv",
                 "refine_curves.csv", "refinement_curves.png", "table_vii_oracle.csv", "closed_loop.csv",
                 "closed_loop.png"):
        assert (out / name).stat().st_size > 0, name
    for table in out.glob("*.csv"):  # each one parses, an empty table included (it keeps its header)
        assert not pd.read_csv(table).columns.empty, table.name
    report = (out / "report.md").read_text()
    assert "tiny smoke run" in report and "Table II analog" in report and "Oracle gap" in report
    assert "test-time refinement" in report and "refinement steps: one spec" in report
    assert "Closed loop under disturbance" in report and "ms per step" in report
    refined = pd.read_parquet(out / "refined.parquet")
    evals = pd.read_parquet(out / "evaluations.parquet")
    # every run and the no-network baseline, on both sets; refinement never ends below its start
    assert len(refined) == len(evals) + len(evals[evals.run == "seq_attn_paper_s0"])
    assert (refined.robustness >= refined.proposal_robustness).all()
    mine = refined[refined.run == "tree_paper_s0"].reset_index(drop=True)
    theirs = evals[evals.run == "tree_paper_s0"].reset_index(drop=True)
    assert mine.proposal_robustness.to_numpy() == pytest.approx(theirs.robustness.to_numpy(), abs=1e-3)
    t7 = pd.read_csv(out / "table_vii.csv")
    assert list(t7["row"]) == list(range(1, 20))
    for run in ("seq_attn_paper_s0", "tree_paper_s0", "tree_attn_oracle_s0", "tree_small_oracle_s0"):
        assert (out / "runs" / run / "checkpoint.pt").exists()
    # the multi-hypothesis run: its own Table II row (no paper value), per-type column, chosen hypotheses
    t2 = pd.read_csv(out / "table_ii.csv").set_index(["model", "objective"])
    assert ("tree_small", "oracle") in t2.index and pd.isna(t2.loc[("tree_small", "oracle"), "paper_success"])
    assert "tree_small" in pd.read_csv(out / "table_vii_oracle.csv").columns
    assert set(evals[evals.run == "tree_small_oracle_s0"].hypothesis) <= {0, 1, 2, 3}
    assert "tree_small" in report and "4 hypotheses" in pd.read_csv(out / "runtime.csv").what.str.cat()
    assert "## The best controller" in report.split("## Table II")[0]  # the report leads with it
    phases = sorted(p.name for p in (out / "runs" / "tree_small_oracle_s0" / "phases").iterdir() if p.is_dir())
    assert phases == ["1_im", "2_b40", "3_pool"]  # trained by its schedule, phase after phase


@pytest.mark.e2e
def test_second_run_skips_finished_stages(tiny: tuple[Path, dict]) -> None:
    out, _ = tiny
    proc = subprocess.run([sys.executable, "-m", "study.cli", "run", "--preset", "tiny", "--out", str(out), "--json"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    again = json.loads(proc.stdout)
    assert again["skipped"] == ["train", "evaluate", "refine", "extras", "closed_loop"] and again["ran"] == []


def test_tables_compute_gap_and_paper_columns() -> None:
    key = type_keys.variant_key(templates.variants()[0])
    rows = []
    for seed, rho in ((0, 0.5), (1, -0.1)):
        rows.append({"set": "main", "type": key, "template": "T1", "model": "tree_attn", "objective": "paper",
                     "seed": seed, "robustness": rho, "success": rho > 0, "oracle_robustness": 0.6,
                     "upper_bound": 0.75})
    t = build_tables(pd.DataFrame(rows + [{**rows[0], "set": "extra", "template": "T'1"}]))
    t2 = t["table_ii"].iloc[0]
    assert t2.success == 0.5 and t2.seeds == 2 and t2.paper_success == paper_tables.PAPER_TABLE_II["tree_attn"][1]
    gap = t["oracle_gap"].iloc[0]
    assert gap.gap == pytest.approx((0.5 - 0.6 + -0.1 - 0.6) / 2) and gap.within_0_1 == 0.5


def test_findings_verdicts_follow_the_intervals() -> None:
    import pandas as pd

    from study.stats import findings

    def runs(**success: list[float]) -> pd.DataFrame:
        return pd.DataFrame([{"model": m, "objective": "paper", "seed": i, "success": v}
                             for m, vs in success.items() for i, v in enumerate(vs)])

    got = findings(runs(tree=[0.80, 0.82, 0.81], seq=[0.60, 0.62, 0.61], tree_attn=[0.5, 0.7, 0.6],
                        seq_attn=[0.6, 0.5, 0.7], gnn=[0.5, 0.51, 0.52], gnn_attn=[0.9, 0.91, 0.92]))
    verdict = dict(zip(got.comparison, got.verdict))
    assert verdict["tree - seq"] == "supported"
    assert verdict["tree_attn - seq_attn"] == "not resolved"
    assert verdict["tree - gnn"] == "supported" and verdict["tree_attn - gnn_attn"] == "contradicted"
    assert verdict["gnn_attn - gnn"] == "contradicted (attention helps)"
    row = got.set_index("comparison").loc["tree - seq"]
    assert row.success_difference == pytest.approx(0.2) and 0 < row.ci95 < 0.1
    one = findings(runs(tree=[0.8], seq=[0.6]))
    assert list(one.verdict) == ["one seed: no interval"]
    none = findings(runs(tree=[0.8]))  # nothing to compare: an empty table that still has its header
    assert none.empty and "verdict" in none.columns
    assert not pd.read_csv(io.StringIO(none.to_csv(index=False))).columns.empty


def test_best_of_seeds_keeps_each_specs_best_rollout() -> None:
    import pandas as pd

    from study.stats import best_of_seeds

    rows = [{"run": f"tree_paper_s{s}", "model": "tree", "objective": "paper", "seed": s, "robustness": r,
             "success": r > 0} for s, rs in ((0, [-1.0, 0.5, -0.2]), (1, [0.3, -0.4, -0.1])) for r in rs]
    got = best_of_seeds(pd.DataFrame(rows)).iloc[0]
    assert got.seeds == 2 and got.one_seed_success == pytest.approx(2 / 6)
    assert got.best_of_seeds_success == pytest.approx(2 / 3)
    assert got.best_of_seeds_robustness == pytest.approx((0.3 + 0.5 - 0.1) / 3)


def test_refined_tables_compare_network_refined_and_oracle() -> None:
    from study.tables import NO_NETWORK, refined_tables

    key = type_keys.variant_key(templates.variants()[0])
    rows = []
    # two seeds x two specs; oracle 0.7 on both; proposals fail one spec, refinement fixes it on seed 0
    for model, objective, seed, props, refs in (("tree_attn", "oracle", 0, (0.2, -0.3), (0.65, 0.5)),
                                                ("tree_attn", "oracle", 1, (0.2, -0.3), (0.65, -0.1)),
                                                (NO_NETWORK, "none", 0, (-2.0, -2.0), (0.1, -0.5))):
        for prop, ref in zip(props, refs):
            rows.append({"set": "main", "run": f"{model}_{seed}", "type": key, "template": "T1", "model": model,
                         "objective": objective, "seed": seed, "proposal_robustness": prop, "robustness": ref,
                         "success": ref > 0, "oracle_robustness": 0.7, "seconds_per_spec": 0.01})
    t = refined_tables(pd.DataFrame(rows))["refined"].set_index("model")
    mine = t.loc["tree_attn"]
    assert mine.proposal_success == pytest.approx(0.5) and mine.success == pytest.approx(0.75)
    assert mine.robustness == pytest.approx((0.65 + 0.5 + 0.65 - 0.1) / 4)
    assert mine.gap == pytest.approx(mine.robustness - 0.7)
    assert mine.within_0_1 == pytest.approx(0.5)  # 0.65 on both seeds; 0.5 and -0.1 are further
    assert mine.seeds == 2 and t.loc[NO_NETWORK].success == pytest.approx(0.5)
