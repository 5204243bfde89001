"""The network in closed loop, against an independent re-simulation and the model's own pass."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

import stl
from control.systems import rollout
from neural.closed_loop import feedback, reselect
from neural.model import ModelConfig, STLController
from neural.propose import propose
from specs import sampler
from specs.spec import spec_list

SPECS = sampler.sample_batch(None, np.random.default_rng(7))[:6]
FS, RS = [s.formula for s in SPECS], [s.regions_dict for s in SPECS]


def _model(k: int) -> STLController:
    torch.manual_seed(3)
    return STLController(ModelConfig(encoder="tree", encoder_hidden=16, embed_dim=8, hypotheses=k))


def _draws(scale: float) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    x0 = np.c_[rng.uniform(0, 1, (6, 2)), rng.uniform(-0.7, 0.7, 6)]
    noise = np.zeros((6, 16, 3))
    noise[..., :2] = scale * rng.standard_normal((6, 16, 2))
    return x0, noise


@pytest.mark.parametrize("fast", [True, False])
@pytest.mark.parametrize("run", [feedback, reselect])
def test_the_realised_trajectory_is_the_plant_under_the_applied_controls(run, fast: bool) -> None:
    model = _model(3)
    x0, noise = _draws(0.2)
    res = run(model, FS, RS, x0, noise, fast=fast)
    again = rollout(model.problem.system, res.controls, x0, noise)  # numpy, float64
    np.testing.assert_allclose(res.states, again, atol=2e-5 if not fast else 1e-12)
    naive = [stl.robustness(f, s, r) for f, s, r in zip(FS, res.states, RS)]
    np.testing.assert_allclose(res.robustness, naive, atol=1e-12)
    assert res.step_s.shape == (16,) and (res.step_s > 0).all() and res.chosen.shape == (6, 16)


@pytest.mark.parametrize("fast", [True, False])
def test_feedback_is_the_models_pass_with_the_chosen_hypothesis_reading_the_noisy_state(fast: bool) -> None:
    model = _model(3)
    x0, noise = _draws(0.2)
    res = feedback(model, FS, RS, x0, noise, fast=fast)
    assert (res.chosen == res.chosen[:, :1]).all()  # chosen once
    with torch.no_grad():
        own = model(model.prepare(FS, RS), pick=torch.as_tensor(res.chosen[:, 0]), x0=torch.as_tensor(x0).float(),
                    noise=torch.as_tensor(noise).float())
    if fast:  # the numpy decoder, its plant in float64: the model's pass to float32 rounding
        np.testing.assert_allclose(res.states, own.states.double().numpy(), atol=2e-5)
    else:
        np.testing.assert_array_equal(res.states, own.states.double().numpy())
    # the choice at step 0 is propose's from x0 on the nominal model (here x0 = the system's)
    zero = np.zeros((6, 3))
    first = feedback(model, FS, RS, zero, noise, fast=fast)
    np.testing.assert_array_equal(first.chosen[:, 0], propose(model, spec_list(FS, RS), fast=False).chosen)


@pytest.mark.parametrize("fast", [True, False])
def test_reselect_switches_hypotheses_and_one_hypothesis_is_feedback(fast: bool) -> None:
    x0, noise = _draws(0.3)
    model = _model(4)
    res = reselect(model, FS, RS, x0, noise, fast=fast)
    assert (res.chosen != res.chosen[:, :1]).any()  # it does re-choose under noise
    # without noise the prediction at step t is what happens: never worse than the step-0 choice
    quiet = np.zeros_like(noise)
    fb, rs = feedback(model, FS, RS, x0, quiet, fast=fast), reselect(model, FS, RS, x0, quiet, fast=fast)
    assert (rs.robustness >= fb.robustness - 1e-5).all()
    one = _model(1)
    np.testing.assert_array_equal(reselect(one, FS, RS, x0, noise, fast=fast).states,
                                  feedback(one, FS, RS, x0, noise, fast=fast).states)


def test_reselect_keeps_the_best_candidates_of_step_zero() -> None:
    x0, noise = _draws(0.3)
    model = _model(4)
    every = reselect(model, FS, RS, x0, noise)
    np.testing.assert_array_equal(reselect(model, FS, RS, x0, noise, keep=4).states, every.states)
    np.testing.assert_array_equal(reselect(model, FS, RS, x0, noise, keep=1).states,
                                  feedback(model, FS, RS, x0, noise).states)  # one candidate: feedback
    two = reselect(model, FS, RS, x0, noise, keep=2)
    starts = [dataclasses.replace(sp, x0=tuple(x)) for sp, x in zip(spec_list(FS, RS), x0)]
    first = propose(model, starts, fast=False, top=2)  # the step-0 ranking: nominal rollouts from each x0
    np.testing.assert_array_equal(two.chosen[:, 0], first.chosen)
    assert all(set(c) <= set(r) for c, r in zip(two.chosen, first.ranked))
    assert (two.chosen != two.chosen[:, :1]).any()  # it still switches, between those two
    with pytest.raises(ValueError, match="keep"):
        reselect(model, FS, RS, x0, noise, keep=0)
    with pytest.raises(ValueError, match="fast engine"):
        reselect(model, FS, RS, x0, noise, keep=2, fast=False)


def test_the_fallback_takes_the_steps_whose_prediction_falls_short() -> None:
    x0, noise = _draws(0.3)
    model = _model(4)
    plain = reselect(model, FS, RS, x0, noise)
    never = reselect(model, FS, RS, x0, noise, fallback=lambda *a: pytest.fail("called"), margin=-np.inf)
    assert not never.fell_back.any()
    np.testing.assert_array_equal(never.states, plain.states)
    always = reselect(model, FS, RS, x0, noise, fallback=lambda *a: np.zeros(2), margin=np.inf)
    assert always.fell_back.all() and (always.controls == 0).all()
    # step 0's prediction is the best nominal rollout from x0: a margin inside their range splits the specs
    starts = [dataclasses.replace(sp, x0=tuple(x)) for sp, x in zip(spec_list(FS, RS), x0)]
    predicted = propose(model, starts, fast=False).robustness
    margin = float(np.median(predicted))
    calls = []

    def zeros(b, t, states, applied, plan):
        calls.append((b, t, states.copy(), applied.copy(), plan.copy()))
        return np.zeros(2)

    some = reselect(model, FS, RS, x0, noise, fallback=zeros, margin=margin)
    np.testing.assert_array_equal(some.fell_back[:, 0], predicted < margin)
    np.testing.assert_array_equal(some.controls[some.fell_back], 0.0)
    np.testing.assert_allclose(some.states, rollout(model.problem.system, some.controls, x0, noise), atol=1e-12)
    assert sorted((b, t) for b, t, *_ in calls) == sorted(map(tuple, np.argwhere(some.fell_back)))
    for b, t, states, applied, plan in calls:  # the measured prefix, the applied controls, then the plan
        np.testing.assert_array_equal(states, some.states[b, :t + 1])
        np.testing.assert_array_equal(applied, some.controls[b, :t])
        assert plan.shape == (16, 2)
        np.testing.assert_array_equal(plan[:t], applied)


@pytest.mark.parametrize("k, attention", [(4, False), (4, True), (1, True)])
def test_the_numpy_engine_makes_the_torch_engines_choices(k: int, attention: bool) -> None:
    """The fast path's closed loop against the model's own torch steps: the same hypothesis at every
    step and the same trajectory to float32 rounding, on more specs and both kinds of attention."""
    specs = sampler.sample_batch(None, np.random.default_rng(11))[:12]
    fs, rs = [s.formula for s in specs], [s.regions_dict for s in specs]
    torch.manual_seed(5)
    model = STLController(ModelConfig(encoder="tree", attention=attention, encoder_hidden=16, embed_dim=8,
                                      hypotheses=k))
    rng = np.random.default_rng(2)
    x0 = np.c_[rng.uniform(0, 1, (12, 2)), rng.uniform(-0.7, 0.7, 12)]
    noise = np.zeros((12, 16, 3))
    noise[..., :2] = 0.2 * rng.standard_normal((12, 16, 2))
    for run in (feedback, reselect):
        a, b = run(model, fs, rs, x0, noise, fast=True), run(model, fs, rs, x0, noise, fast=False)
        np.testing.assert_array_equal(a.chosen, b.chosen)
        np.testing.assert_allclose(a.states, b.states, atol=5e-5)
        np.testing.assert_allclose(a.robustness, b.robustness, atol=5e-5)


def test_bad_shapes_are_refused() -> None:
    x0, noise = _draws(0.1)
    with pytest.raises(ValueError, match="noise"):
        feedback(_model(2), FS, RS, x0, noise[:, :5])
    with pytest.raises(ValueError, match="formulas"):
        feedback(_model(2), FS[:3], RS[:3], x0, noise)
