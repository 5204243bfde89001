"""benchmarks/bench_hypotheses.py: a row per (model, samples, k, early), early exit keeping all k's
success, and experiments/hypotheses/wide_scratch/seeds.py's tables of those rows."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pandas as pd
import torch

from experiments.hypotheses.wide_scratch import seeds
from neural.checkpoint import save_checkpoint
from neural.model import ModelConfig, STLController

ROOT = Path(__file__).parents[2]


def _load(name: str, path: Path):  # noqa: ANN202
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)  # type: ignore[union-attr]
    return mod


bench = _load("bench_hypotheses", ROOT / "benchmarks" / "bench_hypotheses.py")


def test_sampled_hypotheses_with_early_exit_keep_the_success_of_all_of_them(tmp_path: Path) -> None:
    torch.manual_seed(0)
    save_checkpoint(tmp_path / "k1.pt", STLController(ModelConfig(encoder="tree", encoder_hidden=16, embed_dim=8)),
                    None, {})
    save_checkpoint(tmp_path / "k4.pt", STLController(ModelConfig(encoder="tree", encoder_hidden=16, embed_dim=8,
                                                                  hypotheses=4)), None, {})
    # literal boxes near x0, some of which an untrained controller's rollouts satisfy and some not
    formulas = [f"F[0,{t}] in({d}, {d + 1}, -1, 1)" for t in (8, 16) for d in (0.5, 1, 2, 3, 4, 6)]
    frame = pd.DataFrame({"formula": formulas, "regions": "{}", "type": ["G(in)"] * 12,
                          "group": ["row01"] * 6 + ["row02"] * 6, "robustness": 0.5})
    frame.to_csv(tmp_path / "main.csv", index=False)
    frame.assign(group=["T'1"] * 4 + ["T'2"] * 4 + ["T'3"] * 4)[["formula", "regions", "group"]].to_csv(
        tmp_path / "extra.csv", index=False)
    out = tmp_path / "out"
    bench.main(["--model", str(tmp_path / "k1.pt"), str(tmp_path / "k4.pt"), "--set", str(tmp_path / "main.csv"),
                "--extra", str(tmp_path / "extra.csv"), "--early", "2", "4", "--samples", "2",
                "--latency-specs", "3", "--batch", "4", "--small-products", "no", "--out", str(out)])
    sweep = pd.read_csv(out / "sweep.csv")
    multi = sweep[sweep.trained_k == 4]
    cases = {(int(r.samples), int(r.k), int(r.early)) for r in multi.itertuples()}
    # k = 1, 2, 4; early 2 at K = 4 (early 4 is all of them); all 6 with 2 sampled, and early 2 and 4 below them
    assert cases == {(0, 1, 1), (0, 2, 2), (0, 4, 4), (0, 4, 2), (2, 6, 6), (2, 6, 2), (2, 6, 4)}
    assert not sweep.small_products.any()  # forced to BLAS
    full = multi.set_index(["samples", "k", "early"])
    for samples, k, early in cases:
        if early < k:  # every spec succeeds where all k do; a satisfied spec may keep less robustness
            assert full.loc[(samples, k, early), "success"] == full.loc[(samples, k, k), "success"]
            for g in ("success_T'1", "success_T'2", "success_T'3"):
                assert full.loc[(samples, k, early), g] == full.loc[(samples, k, k), g]
            kept, every = full.loc[(samples, k, early), "mean_robustness"], full.loc[(samples, k, k), "mean_robustness"]
            assert kept <= every + 1e-9
    assert 0 < multi.success.max() and multi.success.min() < 1  # the set tells the rollouts apart
    assert (sweep.latency_vs_k1_alone > 0).all()
    per_type = pd.read_csv(out / "per_type.csv")
    assert set(zip(per_type.samples, per_type.k)) >= {(0, 4), (2, 6)}

    seeds.main(str(out))
    text = (out / "seeds.md").read_text()
    for heading in ("## k = 4\n", "## k = 4, early = 2\n", "## k = 6 (4 learned + 2 sampled)\n",
                    "## k = 6 (4 learned + 2 sampled), early = 2\n", "## k = 6 (4 learned + 2 sampled), early = 4\n",
                    "## Table VII rows at k = 6 (4 learned + 2 sampled)"):
        assert heading in text
