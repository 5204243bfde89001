"""Circular regions: the regions format, the literal ``in_circle(cx, cy, r)``, and their value
``r - |q - c|`` in every backend, against a hand-written numpy reference, rtamt and stlcg++."""

from __future__ import annotations

import json

import casadi as ca
import numpy as np
import pytest
import torch

import stl
from stl import smooth_casadi, smooth_torch
from stl.regions import check_regions, regions_from_json, regions_to_json
from stl.rtamt_syntax import to_rtamt
from stl.shapes import Circle, region_centre
from stl.stlcgpp_syntax import to_stlcgpp
from stl.syntax import InCircle

REGIONS = {"C": {"circle": [1.0, 2.0, 0.75]}, "B": [0.0, 1.0, 0.0, 1.0], "D": Circle(3.0, 1.0, 1.5)}
FORMULAS = (
    "in(C)",
    "!in(D)",
    "in_circle(2, -1, 0.5) | in(B)",
    "F[0,3] in(C) & G[1,4] !in(D)",
    "(in(B) U[0,3] in(C)) | G[0,2] in_circle(0, 0, 2.5)",
    "F[0,2] (in(C) & !in_circle(1, 2, 0.25))",
)


def signed_distance(states: np.ndarray, cx: float, cy: float, r: float) -> np.ndarray:
    """The hand reference: r - sqrt((x - cx)^2 + (y - cy)^2) per step."""
    return r - np.sqrt((states[..., 0] - cx) ** 2 + (states[..., 1] - cy) ** 2)


def trajectories(seed: int, batch: int = 6, length: int = 7) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-1.0, 4.0, size=(batch, length, 3))


# ------------------------------------------------------------ language ----


def test_parse_print_round_trip() -> None:
    phi = stl.parse("F[0,3] in_circle(1.5, -2, 0.25) & !in_circle(0, 0, 1e-3)")
    assert isinstance(phi.left.arg, InCircle) and phi.left.arg.circle == Circle(1.5, -2.0, 0.25)
    assert stl.parse(str(phi)) == phi
    assert str(stl.parse("in_circle(1, 2, 3)")) == "in_circle(1.0, 2.0, 3.0)"


@pytest.mark.parametrize("text", ["in_circle(1, 2)", "in_circle(1, 2, 0)", "in_circle(1, 2, -1)",
                                  "in_circle(1, 2, 3, 4)", "in_circle(a, 2, 3)", "in_circle 1, 2, 3"])
def test_bad_literal_circles_are_parse_errors(text: str) -> None:
    with pytest.raises(stl.ParseError):
        stl.parse(text)


def test_regions_json_round_trip_and_centres() -> None:
    regs = regions_from_json(json.dumps({"C": {"circle": [1, 2, 0.5]}, "B": [0, 1, 0, 2]}))
    assert regs == {"C": Circle(1.0, 2.0, 0.5), "B": (0.0, 1.0, 0.0, 2.0)}
    assert regions_from_json(regions_to_json(regs)) == regs
    assert region_centre(regs["C"]) == (1.0, 2.0) and region_centre(regs["B"]) == (0.5, 1.0)
    assert regs["C"].bounding_box == (0.5, 1.5, 1.5, 2.5)


@pytest.mark.parametrize("value, message", [
    ({"circle": [1, 2, 0]}, "radius 0.0: need r > 0"),
    ({"circle": [1, 2, -3]}, "need r > 0"),
    ({"circle": [1, 2, float("inf")]}, "non-finite"),
    ({"circle": [1, 2]}, "three numbers"),
    ({"circle": "1, 2, 3"}, "three numbers"),
    ({"circle": [1, True, 3]}, "three numbers"),
    ({"disk": [1, 2, 3]}, "got keys ['disk']"),
    ({"circle": [1, 2, 3], "r": 1}, "got keys"),
])
def test_bad_circles_name_the_region(value: object, message: str) -> None:
    with pytest.raises(ValueError, match="region 'Q'") as err:
        check_regions({"Q": value})
    assert message in str(err.value)


# ------------------------------------------------------------ values ----


def test_exact_is_the_signed_distance() -> None:
    X = trajectories(0)
    regs = check_regions(REGIONS)
    np.testing.assert_allclose(stl.robustness_signal(stl.parse("in(C)"), X, regs),
                               signed_distance(X, 1.0, 2.0, 0.75), rtol=0, atol=1e-12)
    np.testing.assert_allclose(stl.robustness_signal(stl.parse("!in_circle(2, -1, 0.5)"), X, regs),
                               -signed_distance(X, 2.0, -1.0, 0.5), rtol=0, atol=1e-12)
    ref = np.maximum.reduce([signed_distance(X[:, s], 1.0, 2.0, 0.75) for s in range(4)])  # F[0,3] at t=0
    np.testing.assert_allclose(stl.robustness(stl.parse("F[0,3] in(C)"), X, regs), ref, rtol=0, atol=1e-12)


@pytest.mark.parametrize("text", FORMULAS)
def test_backends_agree(text: str) -> None:
    """Exact tree = exact plan; smooth torch (tree, plan) and CasADi agree, and approach the exact value."""
    phi, X, regs = stl.parse(text), trajectories(1), check_regions(REGIONS)
    exact = stl.robustness(phi, X, regs)
    np.testing.assert_allclose(stl.robustness_batch([phi] * len(X), X, regs), exact, rtol=0, atol=1e-12)
    beta = 200.0
    tree = smooth_torch.robustness(phi, torch.tensor(X), regs, beta).numpy()
    plan = smooth_torch.robustness_batch([phi] * len(X), torch.tensor(X), regs, beta).numpy()
    np.testing.assert_allclose(tree, plan, rtol=0, atol=1e-12)
    cas = np.array([float(smooth_casadi.robustness(phi, x, regs, beta)) for x in X])
    np.testing.assert_allclose(cas, tree, rtol=0, atol=1e-9)
    assert np.all(np.abs(tree - exact) <= 3 * np.log(8) / beta + 1e-9)


def test_smooth_predicate_is_exact_and_gradients_finite_at_the_centre() -> None:
    """A lone predicate has no max/min: its smooth value equals the exact one; at q = c the norm's
    gradient is the subgradient 0, never NaN (torch and CasADi)."""
    X = trajectories(2)
    X[:, 3, :2] = (1.0, 2.0)  # the centre of C
    regs = check_regions(REGIONS)
    phi = stl.parse("in(C)")
    xt = torch.tensor(X, requires_grad=True)
    sig = smooth_torch.robustness(phi, xt, regs, 10.0, t=3)
    np.testing.assert_allclose(sig.detach().numpy(), 0.75, rtol=0, atol=0)
    sig.sum().backward()
    assert torch.isfinite(xt.grad).all() and float(xt.grad[:, 3].abs().max()) == 0.0
    xt.grad = None
    total = smooth_torch.robustness(stl.parse("G[0,6] in(C) | F[0,6] !in(D)"), xt, regs, 10.0).sum()
    total.backward()
    assert torch.isfinite(xt.grad).all()
    S = ca.SX.sym("S", 7, 3)
    rho = smooth_casadi.robustness(stl.parse("F[0,6] in(C) & G[0,6] !in(D)"), S, regs, 10.0)
    grad = ca.Function("g", [S], [ca.gradient(rho, S), ca.hessian(rho, S)[0]])
    g, h = (np.asarray(v) for v in grad(X[0]))
    assert np.isfinite(g).all() and np.isfinite(h).all()


# ------------------------------------------------------------ references ----


@pytest.mark.parametrize("text", FORMULAS)
def test_exact_matches_rtamt(text: str) -> None:
    rtamt = pytest.importorskip("rtamt")
    phi, regs = stl.parse(text), check_regions(REGIONS)
    for x in trajectories(3, batch=3):
        spec = rtamt.StlDiscreteTimeOfflineSpecification()
        for i in range(3):
            spec.declare_var(f"x{i}", "float")
        spec.spec = to_rtamt(phi, regs, len(x))
        spec.parse()
        data = {"time": list(range(len(x))), **{f"x{i}": [float(v) for v in x[:, i]] for i in range(3)}}
        ref = np.array([row[1] for row in spec.evaluate(data)])
        ours = stl.robustness_signal(phi, x, regs)
        fin = np.isfinite(ref)
        np.testing.assert_array_equal(fin, np.isfinite(ours))
        np.testing.assert_allclose(ours[fin], ref[fin], rtol=0, atol=1e-12, err_msg=text)


@pytest.mark.parametrize("text", [t for t in FORMULAS if "G" not in t])  # stlcg++ pads G past T
def test_exact_and_smooth_match_stlcgpp(text: str) -> None:
    pytest.importorskip("stlcgpp")
    torch.set_default_dtype(torch.float64)  # stlcg++'s masks take the default dtype (conftest restores it)
    phi, regs = stl.parse(text), check_regions(REGIONS)
    X = trajectories(4, batch=3, length=8)
    module = to_stlcgpp(phi, regs)
    ref = torch.vmap(lambda s: module.robustness(s, approx_method="true"))(torch.tensor(X)).numpy()
    np.testing.assert_allclose(stl.robustness(phi, X, regs), ref, rtol=0, atol=1e-12)
    ref_s = torch.vmap(lambda s: module.robustness(s, approx_method="logsumexp", temperature=5.0))(torch.tensor(X))
    ours_s = smooth_torch.robustness(phi, torch.tensor(X), regs, 5.0)
    torch.testing.assert_close(ours_s, ref_s, rtol=1e-12, atol=1e-10)
