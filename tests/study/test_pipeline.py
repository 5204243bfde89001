"""`study run`: the stages that exist write their artifacts, deterministically."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pandas as pd

import stl
from stl import templates
from study.pipeline import PRESETS, random_search, sample_specs
from stl.systems import ControlProblem, rollout


def test_quick_run_writes_report_tables_and_figure(tmp_path: Path) -> None:
    out = tmp_path / "quick"
    proc = subprocess.run([sys.executable, "-m", "study.cli", "run", "--out", str(out), "--json"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["specs"] == 4 * (54 + 2 + 8 + 12)
    for name in ("report.md", "config.json", "specs.parquet", "random_search.parquet",
                 "random_search_per_type.csv", "random_search_per_template.csv", "random_search_gallery.png"):
        assert (out / name).stat().st_size > 0, name
    report = (out / "report.md").read_text()
    assert "quick run" in report and "not implemented yet" in report
    per_type = pd.read_csv(out / "random_search_per_type.csv")
    assert list(per_type["row"]) == list(range(1, 20))


def test_specs_deterministic_and_valid() -> None:
    cfg = PRESETS["quick"]
    a, b = sample_specs(cfg), sample_specs(cfg)
    pd.testing.assert_frame_equal(a, b)
    assert set(a.variant) == {v.id for v in templates.variants(templates.TRAIN_TEMPLATES + templates.EXTRA_TEMPLATES)}
    for text in a.formula:
        assert stl.parse(text).horizon <= 16


def test_random_search_reports_exact_robustness_of_its_controls() -> None:
    cfg = PRESETS["quick"]
    specs = sample_specs(cfg).head(5)
    res = random_search(specs, cfg, ControlProblem())
    problem = ControlProblem()
    for row in res.itertuples(index=False):
        controls = json.loads(row.controls)
        states = rollout(problem.system, controls)
        rho = stl.robustness(stl.parse(row.formula), states, json.loads(row.regions))
        assert abs(rho - row.robustness) < 1e-4  # controls are stored rounded to 1e-6
        assert row.satisfied == (row.robustness > 0)
