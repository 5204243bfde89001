"""Parity between the backends: exact numpy, smooth torch (tree and batched) and smooth CasADi.

References: the exact semantics (itself checked against rtamt and a naive loop in
``test_exact_vs_rtamt.py``), a closed-form log-sum-exp for single windows, and each
backend against the others (values and gradients with respect to the states).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import stl
from stl import smooth_torch
from stl.syntax import Always, And, Eventually, Formula, Not, Or, Until, Visitor
from strategies import (
    STATE_DIM, T, formulas, random_formula, random_regions, random_trajectories, regions_strategy,
    trajectories,
)

ca = pytest.importorskip("casadi")
from stl import smooth_casadi  # noqa: E402  (needs casadi)

BIG = smooth_torch.BIG
L = T + 1


class _SmoothErrorBound(Visitor):
    def __init__(self, beta: float, length: int) -> None:
        self.lb, self.length = 1.0 / beta, length

    def visit_TrueF(self, node: Formula) -> float:
        return 0.0

    visit_FalseF = visit_Compare = visit_TrueF

    def visit_InBox(self, node: Formula) -> float:
        return math.log(4) * self.lb

    visit_InRegion = visit_InBox

    def visit_Not(self, node: Not) -> float:
        return self.visit(node.arg)

    def visit_And(self, node: And | Or) -> float:
        return math.log(2) * self.lb + max(self.visit(node.left), self.visit(node.right))

    visit_Or = visit_And

    def visit_Eventually(self, node: Eventually | Always) -> float:
        return math.log(self.length) * self.lb + self.visit(node.arg)

    visit_Always = visit_Eventually

    def visit_Until(self, node: Until) -> float:
        # max over k of min(q(t+k) [a window], min over [t, t+k] of p [a window])
        term = (math.log(2) + math.log(self.length)) * self.lb + max(self.visit(node.left), self.visit(node.right))
        return math.log(self.length + 1) * self.lb + term


def smooth_error_bound(phi: Formula, beta: float, length: int) -> float:
    """A safe bound on |smooth - exact| for a formula whose exact robustness is finite.

    max, min and log-sum-exp are 1-Lipschitz in the sup norm, and replacing +-inf by
    +-BIG commutes with them, so errors add up the tree: a log-sum-exp over k values
    adds at most ln(k)/beta (chains of logaddexp are one log-sum-exp). A window holds at
    most ``length`` steps, so it adds at most ln(length)/beta.
    """
    return _SmoothErrorBound(beta, length).visit(phi)


def torch_value(phi, x: np.ndarray, regions, beta: float) -> float:
    return float(smooth_torch.robustness(phi, torch.as_tensor(x, dtype=torch.float64), regions, beta))


# --------------------------------------------------- exact vs smooth ----


def test_smooth_is_log_sum_exp_of_the_cut_window():
    """F/G over one predicate equal a hand-written log-sum-exp over t+a..min(t+b, T)."""
    rng = np.random.default_rng(0)
    x = random_trajectories(rng, 1)[0]
    r = x[:, 0] - 2.0  # x[0] > 2
    beta = 3.0
    for a, b in [(0, 0), (0, 4), (2, 7), (10, 30), (16, 16), (17, 20)]:
        for op, sign in (("F", 1.0), ("G", -1.0)):
            phi = stl.parse(f"{op}[{a},{b}] x[0] > 2")
            xt = torch.as_tensor(x)
            for t in range(L):
                got = float(smooth_torch.robustness(phi, xt, None, beta, t=t))
                window = r[t + a : min(t + b, T) + 1]
                want = -sign * BIG if window.size == 0 else sign * np.log(np.exp(sign * beta * window).sum()) / beta
                assert got == pytest.approx(want, rel=1e-12, abs=1e-9), (op, a, b, t)
    # the bound is attained: F over a constant signal is the value + ln(L)/beta
    const = np.full((L, STATE_DIM), 3.0)
    got = torch_value(stl.parse(f"F[0,{T}] x[0] > 1"), const, None, beta)
    assert got == pytest.approx(2.0 + math.log(L) / beta, rel=1e-12)


def test_exact_vs_smooth_torch_within_bound_and_converging():
    rng = np.random.default_rng(1)
    regions = random_regions(rng)
    X = random_trajectories(rng, 200)
    betas = (1.0, 10.0, 100.0, 1000.0, 10000.0)
    errors = {b: [] for b in betas}
    for j in range(200):
        phi = random_formula(rng, depth=4)
        exact = stl.robustness(phi, X[j], regions)
        if not math.isfinite(exact):
            continue
        for beta in betas:
            err = abs(torch_value(phi, X[j], regions, beta) - exact)
            assert err <= smooth_error_bound(phi, beta, L) + 1e-9, (str(phi), beta, err)
            errors[beta].append(err)
    assert len(errors[1.0]) > 100
    worst = [max(errors[b]) for b in betas]
    assert worst[3] < 1e-2 and worst[4] < 1e-3, worst  # beta = 1000, 10000
    mean = [float(np.mean(errors[b])) for b in betas]
    assert all(m1 > m2 for m1, m2 in zip(mean, mean[1:])), mean


def test_smooth_max_over_estimates_and_min_under_estimates():
    rng = np.random.default_rng(2)
    X = random_trajectories(rng, 20)
    for x in X:
        for text, sign in (("F[0,6] x[1] > 2", 1), ("G[0,6] x[1] > 2", -1), ("x[0] > 1 | x[1] > 2", 1), ("x[0] > 1 & x[1] > 2", -1)):
            phi = stl.parse(text)
            assert sign * (torch_value(phi, x, None, 5.0) - stl.robustness(phi, x)) > 0, text


# --------------------------------------------------- torch vs CasADi ----


def casadi_value_and_grad(phi, x: np.ndarray, regions, beta: float) -> tuple[float, np.ndarray]:
    X = ca.SX.sym("X", x.shape[0], x.shape[1])
    expr = smooth_casadi.robustness(phi, X, regions, beta)
    f = ca.Function("rob", [X], [expr, ca.gradient(expr, X)])
    v, g = f(x)
    return float(v), np.array(g)


def grad_or_zero(out: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """d out / d x; a formula that reads no state (``true``, ``G[0,5] true``) comes back
    detached from the graph, which means a zero gradient."""
    if not out.requires_grad:
        return torch.zeros_like(x)
    (g,) = torch.autograd.grad(out, x, allow_unused=True)
    return torch.zeros_like(x) if g is None else g


def torch_value_and_grad(phi, x: np.ndarray, regions, beta: float, t: int = 0) -> tuple[float, np.ndarray]:
    xt = torch.tensor(x, dtype=torch.float64, requires_grad=True)
    out = smooth_torch.robustness(phi, xt, regions, beta, t=t)
    return float(out.detach()), grad_or_zero(out, xt).numpy()


def assert_close_smooth(a: float, b: float, context: str) -> None:
    """Equal to rounding; near +-BIG (an empty window's stand-in) relatively."""
    if max(abs(a), abs(b)) > BIG / 2:
        # torch's windows also log-sum-exp the masked steps (-+BIG), CasADi's only the
        # cut window: for values at about -+BIG the two differ by up to ln(L)/beta
        assert a == pytest.approx(b, rel=1e-5), context
    else:
        assert a == pytest.approx(b, rel=1e-9, abs=1e-9), context


def test_torch_vs_casadi_random_formulas():
    rng = np.random.default_rng(3)
    regions = random_regions(rng)
    X = random_trajectories(rng, 40)
    n_until = 0
    for j in range(40):
        phi = random_formula(rng, depth=3, max_bound=14)
        n_until += any(isinstance(n, Until) for n in phi.walk())
        beta = (2.0, 10.0)[j % 2]
        vt, gt = torch_value_and_grad(phi, X[j], regions, beta)
        vc, gc = casadi_value_and_grad(phi, X[j], regions, beta)
        assert_close_smooth(vt, vc, str(phi))
        assert np.isfinite(gc).all() and np.isfinite(gt).all(), str(phi)
        np.testing.assert_allclose(gt, gc, rtol=1e-7, atol=1e-9, err_msg=str(phi))
    assert n_until > 10


@pytest.mark.parametrize(
    "text",
    [
        "x[0] > 1 U[0,5] in(A)", "!in(C) U[0,12] in(A)", "(in(A) U[2,20] in(B)) & F[10,30] x[2] < 1",
        "G[12,20] F[0,9] in(A)", "F[17,20] in(A) | x[1] > 2", "G[3,8] in(B) & (true U[0,3] x[0] > 1)",
        "x[0] > 1 U[0,4] (false | x[1] > 1)", "x[0] > 1 U[15,40] (x[1] > 1 U[0,3] x[2] > 1)", "F[0,16] G[0,16] x[0] > 2",
    ],
)
def test_torch_vs_casadi_until_and_windows_past_T(text):
    rng = np.random.default_rng(len(text))
    regions = random_regions(rng)
    phi = stl.parse(text)
    for x in random_trajectories(rng, 2):
        vt, gt = torch_value_and_grad(phi, x, regions, 4.0)
        vc, gc = casadi_value_and_grad(phi, x, regions, 4.0)
        assert_close_smooth(vt, vc, text)
        np.testing.assert_allclose(gt, gc, rtol=1e-7, atol=1e-9, err_msg=text)
        assert np.abs(gt).sum() > 0, text  # the formula really depends on the states


def test_casadi_numeric_states_match_symbolic():
    rng = np.random.default_rng(4)
    regions = random_regions(rng)
    x = random_trajectories(rng, 1)[0]
    phi = stl.parse("(F[0,5] in(A)) & (G[3,8] in(B)) | F[7,8] in(C)")
    numeric = float(smooth_casadi.robustness(phi, x, regions, 10.0))
    assert numeric == pytest.approx(casadi_value_and_grad(phi, x, regions, 10.0)[0], rel=1e-12)


# ------------------------------------------- batched vs one at a time ----


def test_torch_batch_of_different_formulas_matches_one_at_a_time():
    rng = np.random.default_rng(5)
    m = 40
    regions = random_regions(rng)
    phis = [random_formula(rng, depth=4) for _ in range(m)]
    X = random_trajectories(rng, m)
    beta = 7.0
    xb = torch.tensor(X, requires_grad=True)
    batch = smooth_torch.robustness_batch(phis, xb, regions, beta=beta)
    assert batch.shape == (m,)
    weights = torch.as_tensor(rng.normal(size=m))
    (gb,) = torch.autograd.grad((batch * weights).sum(), xb)
    for j, phi in enumerate(phis):
        v, g = torch_value_and_grad(phi, X[j], regions, beta)
        assert_close_smooth(float(batch[j].detach()), v, str(phi))
        np.testing.assert_allclose(gb[j].numpy(), float(weights[j]) * g, rtol=1e-9, atol=1e-12, err_msg=str(phi))


def test_torch_batch_per_formula_regions_plan_and_t():
    rng = np.random.default_rng(6)
    m = 12
    region_maps = [random_regions(rng) for _ in range(m)]
    phis = [random_formula(rng, depth=3) for _ in range(m)]
    X = torch.as_tensor(random_trajectories(rng, m))
    plan = smooth_torch.plan_to_torch(stl.semantics.compile_plan(phis, region_maps), dtype=torch.float64)
    for t in (0, 3, T):
        direct = smooth_torch.robustness_batch(phis, X, region_maps, beta=5.0, t=t)
        planned = smooth_torch.robustness_batch(plan, X, beta=5.0, t=t)
        single = torch.stack([smooth_torch.robustness(p, X[j], region_maps[j], 5.0, t=t) for j, p in enumerate(phis)])
        for j in range(m):
            assert_close_smooth(float(direct[j]), float(single[j]), str(phis[j]))
            assert float(planned[j]) == float(direct[j])


def test_exact_batch_matches_one_at_a_time():
    rng = np.random.default_rng(7)
    m = 150
    regions = random_regions(rng)
    phis = [random_formula(rng, depth=4) for _ in range(m)]
    X = random_trajectories(rng, m)
    for t in (0, 5):
        batch = stl.robustness_batch(phis, X, regions, t=t)
        single = np.array([stl.robustness(p, X[j], regions, t=t) for j, p in enumerate(phis)])
        np.testing.assert_array_equal(batch, single)
    maps = [random_regions(rng) for _ in range(m)]
    batch = stl.robustness_batch(phis, X, maps)
    np.testing.assert_array_equal(batch, [stl.robustness(p, X[j], maps[j]) for j, p in enumerate(phis)])


@settings(max_examples=40, deadline=None)
@given(
    phis=st.lists(formulas(max_leaves=6), min_size=1, max_size=6),
    regions=regions_strategy(),
    data=st.data(),
)
def test_exact_and_torch_batch_match_single_hypothesis(phis, regions, data):
    length = data.draw(st.integers(1, T + 1))
    X = np.stack([data.draw(trajectories(st.just(length))) for _ in phis])
    np.testing.assert_array_equal(
        stl.robustness_batch(phis, X, regions), [stl.robustness(p, X[j], regions) for j, p in enumerate(phis)]
    )
    xt = torch.as_tensor(X)
    batch = smooth_torch.robustness_batch(phis, xt, regions, beta=3.0)
    for j, p in enumerate(phis):
        assert_close_smooth(float(batch[j]), float(smooth_torch.robustness(p, xt[j], regions, 3.0)), str(p))


# ----------------------------------------------------- finite gradients ----

EDGE_FORMULAS = [
    "F[20,30] x[0] > 1", "G[17,20] in(A)", "true", "false", "!true", "true & x[0] > 1", "false | x[1] < 2",
    "G[0,5] true", "F[0,5] false", "true U[0,3] in(A)", "false U[0,3] in(A)", "x[0] > 1 U[0,3] false",
    "x[0] > 1 U[20,25] x[1] > 1", "F[0,3] (x[0] > 1 U[10,30] false)", "!(G[16,30] F[2,9] in(A))",
    "(F[30,40] x[0] > 0) | (G[0,16] x[1] < 6)",
]


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("beta", [0.5, 10.0, 1000.0])
def test_gradients_finite_with_empty_windows_and_constants(dtype, beta):
    rng = np.random.default_rng(8)
    regions = random_regions(rng)
    phis = [stl.parse(s) for s in EDGE_FORMULAS]
    X = torch.tensor(random_trajectories(rng, len(phis)), dtype=dtype, requires_grad=True)
    for j, phi in enumerate(phis):
        out = smooth_torch.robustness(phi, X[j], regions, beta)
        g = grad_or_zero(out, X)
        assert torch.isfinite(out) and torch.isfinite(g).all(), EDGE_FORMULAS[j]
        assert abs(float(out.detach())) <= BIG * (1 + 1e-6)
    batch = smooth_torch.robustness_batch(phis, X, regions, beta=beta)
    (g,) = torch.autograd.grad(batch.sum(), X)
    assert torch.isfinite(batch).all() and torch.isfinite(g).all()


def test_casadi_gradients_finite_with_empty_windows_and_constants():
    rng = np.random.default_rng(9)
    regions = random_regions(rng)
    x = random_trajectories(rng, 1)[0]
    for text in EDGE_FORMULAS:
        v, g = casadi_value_and_grad(stl.parse(text), x, regions, 10.0)
        assert math.isfinite(v) and np.isfinite(g).all(), text


def test_batched_empty_until_window_gives_exactly_big():
    x = torch.zeros(1, L, STATE_DIM, dtype=torch.float64)
    phi = stl.parse("x[0] > 1 U[17,20] x[0] > 1")
    assert float(smooth_torch.robustness_batch([phi], x, beta=10.0)[0]) == -BIG


def test_batched_empty_f_and_g_windows_give_exactly_big():
    x = torch.zeros(2, L, STATE_DIM, dtype=torch.float64)
    out = smooth_torch.robustness_batch([stl.parse("F[17,20] x[0] > 1"), stl.parse("G[17,20] x[0] > 1")], x, beta=10.0)
    assert out.tolist() == [-BIG, BIG]


@pytest.mark.parametrize("text,fill", [("F[0,5] false", -BIG), ("G[0,5] true", BIG), ("x[0] > 1 U[0,3] false", -BIG)])
def test_constant_operands_agree_across_smooth_backends(text, fill):
    phi = stl.parse(text)
    x = np.zeros((L, STATE_DIM))
    tree = float(smooth_torch.robustness(phi, torch.as_tensor(x), None, 10.0))
    batch = float(smooth_torch.robustness_batch([phi], torch.as_tensor(x[None]), None, beta=10.0)[0])
    cas = float(smooth_casadi.robustness(phi, x, None, 10.0))
    assert tree == batch == cas == fill


def test_smooth_backends_reject_bad_t():
    phi = stl.parse("x[0] > 1")
    x = np.zeros((L, STATE_DIM))
    for t in (-1, L, 1.5):
        with pytest.raises(ValueError, match="t must be"):
            smooth_torch.robustness(phi, torch.as_tensor(x), None, 10.0, t=t)
        with pytest.raises(ValueError, match="t must be"):
            smooth_torch.robustness_batch([phi], torch.as_tensor(x[None]), None, beta=10.0, t=t)
        with pytest.raises(ValueError, match="t must be"):
            smooth_casadi.robustness(phi, x, None, 10.0, t=t)


def test_empty_windows_give_exactly_big():
    x = torch.zeros(L, STATE_DIM, dtype=torch.float64)
    assert float(smooth_torch.robustness(stl.parse("F[17,20] x[0] > 1"), x, None, 10.0)) == -BIG
    assert float(smooth_torch.robustness(stl.parse("G[17,20] x[0] > 1"), x, None, 10.0)) == BIG
    assert float(smooth_torch.robustness(stl.parse("x[0] > 1 U[17,20] x[0] > 1"), x, None, 10.0)) == -BIG
    xc = np.zeros((L, STATE_DIM))
    assert float(smooth_casadi.robustness(stl.parse("F[17,20] x[0] > 1"), xc, None, 10.0)) == -BIG
    assert float(smooth_casadi.robustness(stl.parse("G[17,20] x[0] > 1"), xc, None, 10.0)) == BIG


# ------------------------------------------------------------------ CUDA ----


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_smooth_torch_on_cuda_matches_cpu():
    rng = np.random.default_rng(10)
    m = 16
    regions = random_regions(rng)
    phis = [random_formula(rng, depth=4) for _ in range(m)]
    X = torch.as_tensor(random_trajectories(rng, m))
    cpu = smooth_torch.robustness_batch(phis, X, regions, beta=5.0)
    xg = X.cuda().requires_grad_(True)
    plan = smooth_torch.plan_to_torch(stl.semantics.compile_plan(phis, regions), device="cuda", dtype=torch.float64)
    gpu = smooth_torch.robustness_batch(plan, xg, beta=5.0)
    (g,) = torch.autograd.grad(gpu.sum(), xg)
    assert gpu.device.type == "cuda" and torch.isfinite(g).all()
    torch.testing.assert_close(gpu.cpu(), cpu, rtol=1e-9, atol=1e-9)
    single = smooth_torch.robustness(phis[0], xg[0], regions, 5.0)
    torch.testing.assert_close(single.cpu(), cpu[0], rtol=1e-9, atol=1e-9)


@settings(max_examples=200, deadline=None)
@given(length=st.integers(1, 40), a=st.integers(0, 45), width=st.integers(1, 50), seed=st.integers(0, 2**31 - 1))
def test_exact_windows_are_the_max_and_min_over_the_cut_window(length: int, a: int, width: int, seed: int) -> None:
    """The exact backend's shared-bound window (a sparse table of reductions) against its
    definition, step by step: s in [t + a, t + b] cut at the last step, empty -> -inf / +inf."""
    from stl.exact import EXACT

    rng = np.random.default_rng(seed)
    x = rng.normal(size=(3, length))
    x[rng.random(x.shape) < 0.1] = np.inf
    x[rng.random(x.shape) < 0.1] = -np.inf
    b = a + width - 1
    for mode, reduce, fill in (("max", np.max, -np.inf), ("min", np.min, np.inf)):
        got = EXACT.window(x, a, b, mode)
        for t in range(length):
            part = x[:, t + a:min(t + b, length - 1) + 1]
            want = reduce(part, axis=1) if part.shape[1] else np.full(3, fill)
            np.testing.assert_array_equal(got[:, t], want)
