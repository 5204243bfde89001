"""benchmarks/bench_refine_starts.py: one row per (model, starts, set, scored step); more starts never lose."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pandas as pd
import torch

from neural.checkpoint import save_checkpoint
from neural.model import ModelConfig, STLController

_spec = importlib.util.spec_from_file_location(
    "bench_refine_starts", Path(__file__).parents[2] / "benchmarks" / "bench_refine_starts.py")
bench = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench)  # type: ignore[union-attr]


def test_more_starts_reach_at_least_the_robustness_of_one(tmp_path: Path) -> None:
    torch.manual_seed(0)
    model = STLController(ModelConfig(encoder="tree", encoder_hidden=16, embed_dim=8, hypotheses=4))
    save_checkpoint(tmp_path / "k4.pt", model, None, {})
    frame = pd.read_parquet("data/dev.parquet").head(10)
    frame[["formula", "regions"]].to_csv(tmp_path / "main.csv", index=False)
    frame.assign(group=["T'1"] * 5 + ["T'2"] * 5)[["formula", "regions", "group"]].to_csv(tmp_path / "extra.csv",
                                                                                          index=False)
    bench.main(["--model", str(tmp_path / "k4.pt"), "--set", str(tmp_path / "main.csv"), "--extra",
                str(tmp_path / "extra.csv"), "--starts", "1", "3", "--steps", "6", "--check-every", "3",
                "--samples", "2", "--out", str(tmp_path / "out")])
    got = pd.read_csv(tmp_path / "out" / "refine_starts.csv")
    assert len(got) == 2 * 3 * 3  # starts x sets (T1-T4, T'1, T'2) x scored steps (0, 3, 6)
    assert set(got.k) == {6} and set(got.n) == {10, 5}
    last = got[got.step == 6].set_index(["set", "starts"]).mean_robustness
    for name in ("T1-T4", "T'1", "T'2"):
        assert last[(name, 3)] >= last[(name, 1)] - 1e-6
    first = got[got.step == 0].set_index(["set", "starts"]).mean_robustness
    for name in ("T1-T4", "T'1", "T'2"):  # the proposals, before any step, are the same best ones
        assert abs(first[(name, 3)] - first[(name, 1)]) < 1e-4  # float32 proposals, float64 scores
