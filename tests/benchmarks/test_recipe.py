"""experiments/hypotheses/recipe.sh: its seven phases carry the committed tenth-round runs' settings."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from neural.train_config import TrainConfig

RUNS = Path("results/hypotheses/runs")
PHASES = {  # the recipe's phase -> the committed run it repeats (seed 0)
    "1_im6000": "tree_attn_h16_d300_im6000_oracle_s0",
    "2_cont8000": "tree_attn_h16_d300_im6000_cont8000_oracle_s0",
    "3_cont16000": "tree_attn_h16_d300_im6000_cont16000_oracle_s0",
    "4_cont24000": "tree_attn_h16_d300_im6000_cont24000_oracle_s0",
    "5_b40": "tree_attn_h16_d300_im6000_cont32000_b40_oracle_s0",
    "6_b80": "tree_attn_h16_d300_im6000_cont40000_b80_oracle_s0",
    "7_pool": "tree_attn_h16_d300_im6000_cont48000_pool_oracle_s0",
}
SCALED = ("iterations", "imitation_iterations", "eval_every", "checkpoint_every")
OVERRIDDEN = ("compile", "eval_set", "init_from")  # by the smoke test's extra options, and the paths


@pytest.mark.e2e
def test_the_recipe_chains_the_committed_phases(tmp_path: Path) -> None:
    scale = 4000
    out = subprocess.run(["bash", "experiments/hypotheses/recipe.sh", "0", str(tmp_path), str(scale), "--no-compile",
                          "--eval-set", "data/dev.parquet"], capture_output=True, text=True, timeout=600,
                         env={"PYTHON": sys.executable, "PATH": "/usr/bin:/bin"})
    assert out.returncode == 0, out.stderr[-2000:]
    previous = None
    for name, committed in PHASES.items():
        got = json.loads((tmp_path / name / "config.json").read_text())
        want = json.loads((RUNS / committed / "config.json").read_text())
        assert got["model"] == want["model"], name
        g, w = got["train"], want["train"]
        for field in set(w) | set(g):
            if field in SCALED:
                assert g[field] == (math.ceil(w[field] / scale) if w[field] else 0), (name, field)
            elif field not in OVERRIDDEN:  # fields added since the committed runs: their defaults
                assert g[field] == w.get(field, getattr(TrainConfig, field)), (name, field)
        assert g.get("init_from") == previous and (w.get("init_from") is None) == (previous is None), name
        assert (tmp_path / name / "checkpoint.pt").exists()
        previous = str(tmp_path / name)


def test_the_recipe_refuses_bad_arguments(tmp_path: Path) -> None:
    for args in ([], ["x", str(tmp_path)], ["0", str(tmp_path), "0"]):
        out = subprocess.run(["bash", "experiments/hypotheses/recipe.sh", *args], capture_output=True, text=True)
        assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1, out.stderr
