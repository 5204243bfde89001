"""Test-time refinement of controls: bounds, keep-best, agreement with re-simulation, gains."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import stl
from control.problem import ControlProblem
from control.systems import Unicycle, rollout
from neural.data import load_specs
from neural.evaluation import evaluate
from neural.model import ModelConfig, STLController
from neural.propose import propose
from neural.refine import RefineConfig, refine, refine_controls, refine_proposal
from specs import sampler, templates
from specs.spec import Spec, spec_list

PROBLEM = ControlProblem()


def _specs(n: int, seed: int = 0) -> tuple[list, list]:
    rng = np.random.default_rng(seed)
    variants = templates.variants(templates.TRAIN_TEMPLATES)
    specs = [sampler.sample_spec(variants[i % len(variants)], rng) for i in range(n)]
    return [s.formula for s in specs], [s.regions_dict for s in specs]


def test_refined_controls_are_bounded_resimulate_and_never_worse() -> None:
    fs, rs = _specs(40)
    rng = np.random.default_rng(1)
    u = np.stack([rng.uniform(Unicycle().u_min, Unicycle().u_max, size=(PROBLEM.T, 2)) for _ in fs])
    res = refine_controls(PROBLEM, spec_list(fs, rs), u, RefineConfig(steps=20, check_every=7))
    assert res.controls.shape == (40, 16, 2) and res.states.shape == (40, 17, 3)
    assert (res.controls >= np.array(Unicycle().u_min) - 1e-9).all()
    assert (res.controls <= np.array(Unicycle().u_max) + 1e-9).all()
    # independent references: the numpy simulator and the one-formula exact monitor
    np.testing.assert_allclose(res.states, rollout(Unicycle(), res.controls), atol=1e-9)
    want = [stl.robustness(f, x, r) for f, x, r in zip(fs, res.states, rs)]
    np.testing.assert_allclose(res.robustness, want, atol=1e-9)
    start = [stl.robustness(f, x, r) for f, x, r in zip(fs, rollout(Unicycle(), u), rs)]
    np.testing.assert_allclose(res.initial_robustness, start, atol=1e-4)  # float32 round trip of u
    assert (res.robustness >= res.initial_robustness).all()
    assert res.robustness.mean() > res.initial_robustness.mean() + 0.1
    assert res.trace_steps == (0, 7, 14, 20) and res.trace.shape == (4, 40)
    assert (np.diff(res.trace, axis=0) >= 0).all()  # best so far, per spec
    np.testing.assert_array_equal(res.trace[0], res.initial_robustness)
    np.testing.assert_array_equal(res.trace[-1], res.robustness)


def test_refinement_satisfies_a_spec_that_zero_controls_violate() -> None:
    phi = stl.parse("F[0,16] in(A) & G[0,16] !in(B)")
    regions = {"A": [3.0, 4.5, 3.0, 4.5], "B": [1.0, 2.5, 1.0, 2.5]}
    zeros = np.zeros((1, PROBLEM.T, 2))
    res = refine_controls(PROBLEM, [Spec(phi, regions)], zeros, RefineConfig(steps=100))
    assert res.initial_robustness[0] < 0 < res.robustness[0]


def test_until_stops_once_every_spec_reaches_it() -> None:
    phi = stl.parse("F[0,16] in(A) & G[0,16] !in(B)")
    regions = {"A": [3.0, 4.5, 3.0, 4.5], "B": [1.0, 2.5, 1.0, 2.5]}
    zeros = np.zeros((1, PROBLEM.T, 2))
    full = refine_controls(PROBLEM, [Spec(phi, regions)], zeros, RefineConfig(steps=100, check_every=5))
    fast = refine_controls(PROBLEM, [Spec(phi, regions)], zeros, RefineConfig(steps=100, check_every=5, until=0.05))
    assert full.steps == 100 and 0 < fast.steps < 100 and fast.steps % 5 == 0
    assert fast.robustness[0] >= 0.05 and fast.trace[-2, 0] < 0.05  # it stopped at the first scoring past 0.05
    assert full.robustness[0] >= fast.robustness[0]
    # a proposal that already satisfies takes no step and comes back as it was
    again = refine_controls(PROBLEM, [Spec(phi, regions)], fast.controls, RefineConfig(steps=100, until=0.0))
    assert again.steps == 0 and again.robustness[0] == pytest.approx(fast.robustness[0], abs=1e-4)


def test_zero_steps_return_the_proposal() -> None:
    fs, rs = _specs(6)
    torch.manual_seed(0)
    model = STLController(ModelConfig(encoder="tree", attention=True, encoder_hidden=16, embed_dim=8))
    res = refine(model, spec_list(fs, rs), RefineConfig(steps=0))
    with torch.no_grad():
        u = model(model.prepare(fs, rs)).controls.double().numpy()
    np.testing.assert_allclose(res.controls, u, atol=1e-5)
    np.testing.assert_array_equal(res.robustness, res.initial_robustness)


def test_evaluate_with_refinement_reports_both() -> None:
    specs = load_specs("data/dev.parquet", limit=12)
    torch.manual_seed(0)
    model = STLController(ModelConfig(encoder="seq", attention=False, encoder_hidden=16, embed_dim=8))
    plain = evaluate(model, specs)
    refined = evaluate(model, specs, refine=RefineConfig(steps=10), batch_size=5, with_states=True)
    np.testing.assert_allclose(refined.network_robustness, plain.robustness, atol=1e-3)
    assert (refined.robustness >= refined.network_robustness).all()
    assert refined.robustness.mean() > plain.robustness.mean()
    assert len(refined.neural_states) == 12


def test_several_starts_keep_the_best_of_each_start_refined_alone() -> None:
    fs, rs = _specs(12, seed=3)
    torch.manual_seed(0)
    model = STLController(ModelConfig(encoder="tree", attention=True, encoder_hidden=16, embed_dim=8, hypotheses=4))
    cfg = RefineConfig(steps=15, check_every=5, starts=3)
    prop = propose(model, spec_list(fs, rs), top=3)
    assert prop.ranked.shape == (12, 3) and prop.ranked_controls.shape == (12, 3, 16, 2)
    np.testing.assert_array_equal(prop.ranked[:, 0], prop.chosen)
    ranked_rho = np.take_along_axis(prop.all_robustness, prop.ranked, axis=1)
    assert (np.diff(ranked_rho, axis=1) <= 0).all()  # best first
    res = refine_proposal(PROBLEM, spec_list(fs, rs), prop, cfg)
    # the reference: every start refined on its own, one spec at a time
    alone = np.array([[refine_controls(PROBLEM, [Spec(f, r)], prop.ranked_controls[b, j][None], cfg).robustness[0]
                       for j in range(3)] for b, (f, r) in enumerate(zip(fs, rs))])
    np.testing.assert_allclose(res.robustness, alone.max(axis=1), atol=1e-6)
    picked = [list(prop.ranked[b]).index(h) for b, h in enumerate(res.hypothesis)]
    np.testing.assert_allclose(alone[np.arange(12), picked], res.robustness, atol=1e-6)
    assert (alone.max(axis=1) > alone[:, 0] + 1e-3).any()  # some spec is better off from a lower-ranked start
    np.testing.assert_allclose(res.initial_robustness, prop.robustness, atol=1e-4)
    np.testing.assert_allclose(res.trace[-1], res.robustness, atol=1e-9)
    want = [stl.robustness(f, x, r) for f, x, r in zip(fs, res.states, rs)]
    np.testing.assert_allclose(res.robustness, want, atol=1e-9)
    # through refine(): the same, in batches of 5 (float32 products of 5 rows round unlike those of 12,
    # and the Adam steps carry that: 9e-6 apart on an AMD EPYC host), one start the chosen proposal refined
    np.testing.assert_allclose(refine(model, spec_list(fs, rs), cfg, batch_size=5).robustness, res.robustness, atol=1e-4)
    one = refine(model, spec_list(fs, rs), RefineConfig(steps=15, check_every=5))
    np.testing.assert_allclose(one.robustness, alone[:, 0], atol=1e-6)
    np.testing.assert_array_equal(one.hypothesis, prop.chosen)


@pytest.mark.parametrize("bad", [dict(steps=-1), dict(steps=2.5), dict(lr=0.0), dict(lr=float("nan")),
                                 dict(beta=float("inf")), dict(check_every=0), dict(until=float("nan")),
                                 dict(starts=0), dict(starts=65), dict(starts=True), dict(starts=2.0)])
def test_bad_settings_are_refused(bad: dict) -> None:
    with pytest.raises(ValueError):
        RefineConfig(**bad)


def test_bad_proposals_are_refused() -> None:
    fs, rs = _specs(2)
    with pytest.raises(ValueError, match="shape"):
        refine_controls(PROBLEM, spec_list(fs, rs), np.zeros((2, 15, 2)))
    with pytest.raises(ValueError, match="finite"):
        refine_controls(PROBLEM, spec_list(fs, rs), np.full((2, 16, 2), np.nan))
    with pytest.raises(ValueError, match="regions"):
        refine_controls(PROBLEM, spec_list(fs, rs[:1]), np.zeros((2, 16, 2)))
    long = stl.parse("F[0,20] in(A)")
    with pytest.raises(ValueError, match="horizon"):
        refine_controls(PROBLEM, [Spec(long, rs[0])], np.zeros((1, 16, 2)))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_refine_and_propose_from_a_model_on_cuda() -> None:
    """The proposal runs on the model's device; refinement (numpy bounds, exact scoring) on the CPU."""
    fs, rs = _specs(6)
    torch.manual_seed(0)
    cpu = STLController(ModelConfig(encoder="tree", attention=True, encoder_hidden=32, hypotheses=2))
    gpu = STLController(cpu.cfg).to("cuda")
    gpu.load_state_dict(cpu.state_dict())
    a = refine(cpu, spec_list(fs, rs), RefineConfig(steps=10))
    b = refine(gpu, spec_list(fs, rs), RefineConfig(steps=10))
    np.testing.assert_allclose(b.initial_robustness, a.initial_robustness, atol=1e-3)
    assert (b.robustness >= b.initial_robustness - 1e-9).all()
