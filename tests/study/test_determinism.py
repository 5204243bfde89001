"""Same inputs, same outputs in every process: two fresh processes print byte-identical
``study evaluate --json`` on the same checkpoint and dataset (the compiled rollout's kernels are
chosen by host features, not by a timing probe: neural.fast.kernels.product_choice)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).parents[2]
CHECKPOINTS = ["results/paper/runs/tree_attn_paper_s2/checkpoint.pt",  # one hypothesis, compiled rollout
               "results/paper/runs/tree_attn_h4_oracle_s0/checkpoint.pt",  # four hypotheses
               "results/paper/runs/gnn_paper_s0/checkpoint.pt"]  # the numpy path


@pytest.mark.e2e
@pytest.mark.parametrize("ckpt", CHECKPOINTS)
def test_two_processes_print_the_same_evaluation(ckpt: str) -> None:
    cmd = [sys.executable, "-m", "study.cli", "evaluate", "--model", ckpt, "--dataset", "data/dev.parquet", "--json"]
    runs = [subprocess.run(cmd, cwd=REPO, capture_output=True, timeout=300) for _ in range(2)]
    for r in runs:
        assert r.returncode == 0, r.stderr.decode()
    assert runs[0].stdout == runs[1].stdout
    assert json.loads(runs[0].stdout)["n"] > 0
