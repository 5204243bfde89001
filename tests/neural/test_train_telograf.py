"""Training on the TeLoGraF form (at its horizon, T = 64)'s families (``TrainConfig.specs = "telograf"``): each step's specs
are drawn per family at the problem's horizon and workspace, and each rolls out from its own start."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from control.files import problem_from_dict
from neural import train as train_module
from neural.data import pool_by_variant
from neural.model import ModelConfig
from neural.train import Trainer, train
from neural.train_config import TrainConfig
from specs import telograf
from stl.regions import regions_to_json

PROBLEM = problem_from_dict({
    "system": {"kind": "linear", "A": [[1, 0], [0, 1]], "B": [[0.5, 0], [0, 0.5]], "u_min": [-1, -1], "u_max": [1, 1]},
    "T": 64, "x0": {"uniform": {"low": [-4.5, -4.5], "high": [4.5, 4.5]}}, "workspace": [-5, 5, -5, 5]})
MODEL = ModelConfig(encoder="seq", attention=False, encoder_hidden=16, embed_dim=8, decoder_hidden=16,
                    hypotheses=2, time_scale=64.0, space_scale=10.0)


def _pairs(path: Path, n: int = 2, seed: int = 3) -> Path:
    """A small set of pairs (formula, regions, variant, x0) in the form `study dataset --set telograf` writes."""
    form = telograf.FormConfig(T=PROBLEM.T, workspace=PROBLEM.workspace)
    rows = []
    for family in telograf.FAMILIES:
        for i in range(n):
            s = telograf.draw(family, i, seed, form, 2)
            rows.append({"formula": s.text, "regions": regions_to_json(s.regions), "variant": family,
                         "status": "feasible", "x0": json.dumps(list(s.x0))})
    pd.DataFrame(rows).to_csv(path, index=False)
    return path


def _cfg(tmp_path: Path, **kw) -> TrainConfig:
    base = dict(iterations=4, eval_every=2, checkpoint_every=2, eval_set=str(_pairs(tmp_path / "dev.csv")),
                lr=3e-3, seed=1, specs="telograf", specs_per_variant=2)
    base.update(kw)
    return TrainConfig(**base)


def test_each_step_draws_every_family_from_its_own_starts(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    seen = []
    real = train_module.robustness_terms

    def spy(model, batch, beta, cfg, smooth=None, x0=None, noise=None):
        seen.append((batch, x0))
        return real(model, batch, beta, cfg, smooth, x0=x0, noise=noise)

    monkeypatch.setattr(train_module, "robustness_terms", spy)
    train(MODEL, _cfg(tmp_path, iterations=2), tmp_path / "run", progress=False, problem=PROBLEM)
    assert len(seen) == 2
    for batch, x0 in seen:
        assert [s.variant for s in batch] == [f for f in telograf.FAMILIES for _ in range(2)]
        assert all(name.startswith(("G", "O", "K", "D")) for s in batch for name, _ in s.regions)
        want = torch.tensor([s.x0 for s in batch], dtype=x0.dtype)
        assert torch.equal(x0, want)  # the spec's start, drawn clear of its circles, not the box's
        for s in batch:  # every start is outside every circle
            assert all(np.hypot(s.x0[0] - c["circle"][0], s.x0[1] - c["circle"][1]) > c["circle"][2]
                       for _, c in ((n, {"circle": list(r.params)}) for n, r in s.regions))
    assert [s.text for s in seen[0][0]] != [s.text for s in seen[1][0]]  # fresh draws each step


def test_prefetched_batches_carry_the_same_starts(tmp_path: Path) -> None:
    a = train(MODEL, _cfg(tmp_path), tmp_path / "a", progress=False, problem=PROBLEM)
    b = train(MODEL, _cfg(tmp_path, prefetch=True), tmp_path / "b", progress=False, problem=PROBLEM)
    la, lb = (pd.read_csv(Path(s["log"]))["loss"].tolist() for s in (a, b))
    assert la == lb and len(la) == 2


def test_a_pool_gives_its_rows_with_their_starts(tmp_path: Path) -> None:
    pool_path = _pairs(tmp_path / "pool.csv", n=3, seed=11)
    pool = pool_by_variant(pool_path, [telograf.Family(f) for f in telograf.FAMILIES])
    frame = pd.read_csv(pool_path)
    assert sorted(pool) == sorted(telograf.FAMILIES) and all(len(v) == 3 for v in pool.values())
    assert [list(s.x0) for s in pool["until"]] == [json.loads(x) for x in frame[frame.variant == "until"].x0]
    trainer = Trainer(MODEL, _cfg(tmp_path, train_pool=str(pool_path)), tmp_path / "run", False, PROBLEM)
    batch = trainer._next_batch()
    assert torch.equal(trainer._starts(batch), torch.tensor([s.x0 for s in batch], dtype=torch.float32))
    assert {s.text for s in batch} <= {s.text for v in pool.values() for s in v}


def test_bad_settings_are_refused() -> None:
    with pytest.raises(ValueError, match="specs must be one of templates, telograf"):
        TrainConfig(specs="stlpy")
    with pytest.raises(ValueError, match="unknown family"):
        telograf.Family("reach_avoid")
