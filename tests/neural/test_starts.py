"""Starts per specification (README, "Problems"): a set's x0
column, rollouts from it (propose, evaluate, refine), and training on pairs (x0, phi) when the
problem has a start distribution; without one, nothing changes."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from control.files import problem_from_dict
from control.problem import ControlProblem
from control.systems import rollout
from neural.checkpoint import load_checkpoint
from neural.data import check_starts, load_demonstrations, load_specs
from neural.evaluation import evaluate
from neural.losses import imitation_loss
from neural.model import ModelConfig, STLController
from neural.propose import propose
from neural.refine import RefineConfig, refine
from neural.train import train
from neural.train_config import TrainConfig
from specs.spec import spec_list

DEV = "data/dev.parquet"
MODEL = ModelConfig(encoder="seq", attention=True, encoder_hidden=32, embed_dim=16)
BOX = problem_from_dict({"system": {"kind": "unicycle"}, "x0": {"uniform": {"low": [0, 0, -0.5], "high": [1, 1, 0.5]}}})


def _with_starts(tmp_path: Path, rows: int = 6, seed: int = 0, name: str = "starts.parquet") -> tuple[Path, np.ndarray]:
    """The first dev rows with an x0 column drawn from BOX, their states re-rolled from it."""
    frame = pd.read_parquet(DEV).head(rows)
    x0 = BOX.start.sample(np.random.default_rng(seed), rows)
    controls = np.stack([np.stack(c) for c in frame["controls"]])
    states = rollout(BOX.system, controls, x0)
    frame = frame.assign(x0=[json.dumps(v.tolist()) for v in x0], states=[s.tolist() for s in states])
    path = tmp_path / name
    frame.to_parquet(path, index=False)
    return path, x0


def test_a_sets_x0_column_is_read_and_checked(tmp_path: Path) -> None:
    path, x0 = _with_starts(tmp_path)
    specs = load_specs(path, state_dim=3)
    np.testing.assert_array_equal(specs.x0, x0)
    np.testing.assert_array_equal(specs.take([2, 0]).x0, x0[[2, 0]])
    assert load_specs(DEV).x0 is None
    csv = tmp_path / "starts.csv"
    pd.read_parquet(path)[["formula", "regions", "x0"]].to_csv(csv, index=False)
    np.testing.assert_array_equal(load_specs(csv).x0, x0)
    frame = pd.read_parquet(path)
    for bad, needle in (("[0, 0]", "x0 must be 3 finite numbers"), ("[0, NaN, 0]", "x0 must be 3 finite"),
                        ("zero", "x0 must be 3 finite"), ("[[0, 0, 0]]", "x0 must be 3 finite")):
        broken = frame.assign(x0=[*frame.x0[:3], bad, *frame.x0[4:]])
        broken.to_parquet(tmp_path / "bad.parquet", index=False)
        with pytest.raises(ValueError) as err:
            load_specs(tmp_path / "bad.parquet", state_dim=3)
        assert needle in str(err.value) and "bad.parquet, row 4" in str(err.value)


def test_own_starts_are_refused_for_a_controller_trained_from_one(tmp_path: Path) -> None:
    path, _ = _with_starts(tmp_path)
    specs = load_specs(path)
    check_starts(specs, BOX)
    with pytest.raises(ValueError, match="no start distribution: it was trained from x0 = \\[0.0, 0.0, 0.0\\] only"):
        check_starts(specs, ControlProblem())
    at_origin = pd.read_parquet(path).assign(x0="[0, 0, 0]")
    at_origin.to_parquet(tmp_path / "origin.parquet", index=False)
    check_starts(load_specs(tmp_path / "origin.parquet"), ControlProblem())  # the system's own x0: fine
    with pytest.raises(ValueError, match="no start distribution"):
        evaluate(STLController(MODEL), specs)


@pytest.mark.parametrize("hypotheses", [1, 3])
def test_rollouts_start_from_each_specs_x0(tmp_path: Path, hypotheses: int) -> None:
    path, x0 = _with_starts(tmp_path)
    specs = load_specs(path, state_dim=3)
    torch.manual_seed(0)
    model = STLController(dataclasses.replace(MODEL, hypotheses=hypotheses), BOX).eval()
    prop = propose(model, spec_list(specs.formulas, specs.regions, x0))
    np.testing.assert_allclose(prop.states[:, 0], x0, atol=1e-6)
    with torch.no_grad():
        own = model(model.prepare(specs.formulas, specs.regions), x0=torch.tensor(x0, dtype=torch.float32))
    k = hypotheses
    want = own.states.double().numpy().reshape(len(x0), k, *own.states.shape[1:])[np.arange(len(x0)), prop.chosen]
    np.testing.assert_allclose(prop.states, want, atol=1e-6)
    # the system's x0 given explicitly (the torch pass) is the default (the fast path) to float32 rounding
    centre = np.tile(BOX.system.x0, (len(x0), 1))
    np.testing.assert_allclose(propose(model, spec_list(specs.formulas, specs.regions, centre)).states,
                               propose(model, spec_list(specs.formulas, specs.regions)).states, atol=1e-5)
    frame = evaluate(model, specs, with_states=True)
    first = np.array([json.loads(t)[0] for t in frame.neural_states])
    np.testing.assert_allclose(first, x0, atol=1e-4)
    refined = refine(model, spec_list(specs.formulas, specs.regions, x0), RefineConfig(steps=3, check_every=1))
    np.testing.assert_allclose(refined.states[:, 0], x0, atol=1e-6)


def test_imitation_starts_each_rollout_at_its_demonstration(tmp_path: Path) -> None:
    path, x0 = _with_starts(tmp_path, rows=8)
    demo = load_demonstrations(path, problem=BOX)
    torch.manual_seed(0)
    model = STLController(MODEL, BOX)
    cfg = TrainConfig(imitation_batch=8, imitation_mode="free")
    seen: list[torch.Tensor] = []
    forward = model.forward
    model.forward = lambda batch, **kw: (seen.append(kw.get("x0")), forward(batch, **kw))[1]  # type: ignore[method-assign]
    imitation_loss(model, demo, np.random.default_rng(0), cfg)
    idx = np.random.default_rng(0).choice(8, size=8, replace=False)
    np.testing.assert_allclose(seen[0].numpy(), x0[idx], atol=1e-6)


def _cfg(eval_set: str, **kw) -> TrainConfig:
    base = dict(iterations=4, eval_every=2, checkpoint_every=2, eval_set=eval_set, lr=3e-3, seed=1)
    base.update(kw)
    return TrainConfig(**base)


def test_training_draws_a_start_per_spec_and_resumes_exactly(tmp_path: Path) -> None:
    path, _ = _with_starts(tmp_path)
    starts: list[np.ndarray] = []
    import neural.train as train_module

    terms = train_module.robustness_terms

    def spy(model, batch, beta, cfg, smooth=None, x0=None, noise=None):  # type: ignore[no-untyped-def]
        assert noise is None  # no training disturbance asked for
        starts.append(None if x0 is None else x0.numpy().copy())
        return terms(model, batch, beta, cfg, smooth, x0=x0)

    train_module.robustness_terms = spy
    try:
        a = train(MODEL, _cfg(str(path)), tmp_path / "a", progress=False, problem=BOX)
        assert len(starts) == 4 and all(s is not None and s.shape == (54, 3) for s in starts)
        assert all(BOX.start.contains(v) for s in starts for v in s.tolist())
        assert not np.array_equal(starts[0], starts[1])
        part = train(MODEL, _cfg(str(path)), tmp_path / "b", progress=False, problem=BOX, stop_after=3)
        assert not part["finished"]
        b = train(MODEL, _cfg(str(path)), tmp_path / "b", progress=False, problem=BOX)
        np.testing.assert_array_equal(starts[-1], starts[3])  # the resumed run's last step drew the same starts
        starts.clear()
        train(MODEL, _cfg(DEV, iterations=2), tmp_path / "paper", progress=False)
        assert starts == [None, None]  # the paper's problem: the call as before
    finally:
        train_module.robustness_terms = terms
    wa, wb = (load_checkpoint(s["checkpoint"], problem=BOX)[0].state_dict() for s in (a, b))
    for k in wa:
        torch.testing.assert_close(wa[k], wb[k], rtol=0, atol=0)
    assert load_checkpoint(a["checkpoint"])[0].problem == BOX  # the checkpoint stores the start distribution
    with pytest.raises(ValueError, match="no start distribution"):
        train(MODEL, _cfg(str(path)), tmp_path / "refused", progress=False)


NOISY = problem_from_dict({"system": {"kind": "unicycle"}, "x0": [0, 0, 0],
                           "disturbance": {"kind": "gaussian", "std": [0.1, 0.2, 0.0]}})


def test_training_under_disturbance_draws_noise_per_spec_and_resumes_exactly(tmp_path: Path) -> None:
    import neural.train as train_module

    terms, seen = train_module.robustness_terms, []

    def spy(model, batch, beta, cfg, smooth=None, x0=None, noise=None):  # type: ignore[no-untyped-def]
        seen.append(None if noise is None else noise.numpy().copy())
        return terms(model, batch, beta, cfg, smooth, x0=x0, noise=noise)

    train_module.robustness_terms = spy
    try:
        a = train(MODEL, _cfg(DEV, train_disturbance=2.0), tmp_path / "a", progress=False, problem=NOISY)
        assert len(seen) == 4 and all(w is not None and w.shape == (54, 16, 3) for w in seen)
        w = np.concatenate(seen)
        assert np.all(w[..., 2] == 0) and abs(w[..., 1].std() / w[..., 0].std() - 2) < 0.1  # std [0.1, 0.2, 0] x 2
        assert abs(w[..., 0].std() - 0.2) < 0.01 and not np.array_equal(seen[0], seen[1])
        train(MODEL, _cfg(DEV, train_disturbance=2.0), tmp_path / "b", progress=False, problem=NOISY, stop_after=3)
        b = train(MODEL, _cfg(DEV, train_disturbance=2.0), tmp_path / "b", progress=False, problem=NOISY)
        np.testing.assert_array_equal(seen[-1], seen[3])  # the resumed last step drew the same disturbance
        seen.clear()
        c = train(MODEL, _cfg(DEV), tmp_path / "c", progress=False, problem=NOISY)
        assert seen == [None] * 4  # no training disturbance: none drawn
    finally:
        train_module.robustness_terms = terms
    wa, wb, wc = (load_checkpoint(s["checkpoint"], problem=NOISY)[0].state_dict() for s in (a, b, c))
    assert all(torch.equal(wa[k], wb[k]) for k in wa) and not all(torch.equal(wa[k], wc[k]) for k in wa)
    with pytest.raises(ValueError, match="needs a problem with a disturbance"):
        train(MODEL, _cfg(DEV, train_disturbance=1.0), tmp_path / "d", progress=False, problem=BOX)
    assert not (tmp_path / "d").exists()  # refused before anything is written
    with pytest.raises(ValueError, match="train_disturbance must be"):
        _cfg(DEV, train_disturbance=-1.0)
