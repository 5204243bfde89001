"""Exact and smooth robustness, values and gradients, against stlcg++ (``stlcgpp`` 0.0.2).

What stlcg++ does is read from ``stlcgpp/formula.py`` (summarised in :mod:`stl.stlcgpp_syntax`,
which translates our formulas) and pinned by :func:`test_stlcgpp_end_of_trace_behaviour`. Where
its semantics and ours differ, the comparisons below keep to the cases where they agree:

* **G past the end of the signal.** stlcg++ pads every operand past T with ``-1e9``
  (``padding=None``), G included, so a G window that runs past T gives ``-1e9``: the window
  must lie inside the signal. Ours cuts the window at T (README, Formulas). Formulas with
  ``horizon <= T`` are compared at t = 0 and their traces at ``t <= T - horizon``, where no
  window is cut; formulas without G are compared at every t, windows past T included.
* **Empty windows.** stlcg++ gives ``-1e9`` for an empty F or U window, we give ``-inf``
  (and ``+inf`` for G). Exact values are compared after clamping ours to ``[-1e9, 1e9]``:
  min, max and negation commute with that clamp, so on G-free formulas the two agree exactly.
* **``padding="last"``** (not its default) pads with the operand's last value; for one
  operator over a predicate that equals our cut window wherever the window is not empty
  (pinned below). It is not used elsewhere: nested, it differs wherever an inner window is empty.
* **No Boolean constants** in stlcg++: the formulas are drawn without ``true``/``false``.
* **Smooth operators are the same**: ``approx_method="logsumexp"`` with ``temperature=beta``
  is our ``(1/beta) logsumexp(beta a)``; its n-ary And/Or chains equal our nested binary
  ones (log-sum-exp is associative); its masked entries (``+-1e9``) and ours (``+-1e6``)
  contribute ``exp(-beta * 1e6) = 0``. So smooth values and d(robustness)/d(states) are
  compared directly, at the same temperature, on formulas with ``horizon <= T`` (where the
  stand-ins for an empty window, ``-1e9 + ln(n)/beta`` against our exact ``-1e6``, never reach t = 0).
* **Exact gradients.** stlcg++'s ``approx_method="true"`` differentiates ``torch.max``: a
  subgradient. Ours has no exact torch backend; at beta = 1e6 (float64) our soft max's weights
  are 0 or 1 to rounding wherever the max's gap exceeds ~1e-4, so our smooth gradient is that
  subgradient, and it is compared with stlcg++'s exact one.

stlcg++ evaluates one ``(L, n)`` signal (no batch dimension): batches go through ``torch.vmap``.
It builds its masks in torch's default dtype, so the tests set float64 (conftest restores it).
"""

from __future__ import annotations

import math
import zlib

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from stlcgpp import formula as stlcgpp_formula  # a test dependency: missing, these tests fail loudly

import stl
from stl import smooth_torch
from stl.stlcgpp_syntax import to_stlcgpp
from stl.syntax import Always, Formula
from strategies import STATE_DIM, T, random_formula, random_regions, random_trajectories, trajectories

#: stlcg++'s ``large_number``: its padding and mask value
LARGE = 1e9
EXACT = {"approx_method": "true"}


@pytest.fixture(autouse=True)
def _float64() -> None:
    torch.set_default_dtype(torch.float64)  # stlcg++'s masks take the default dtype


def smooth(beta: float) -> dict:
    return {"approx_method": "logsumexp", "temperature": beta}


def stlcgpp_trace(f: stlcgpp_formula.STLFormula, states: torch.Tensor, **kw) -> torch.Tensor:
    """stlcg++'s robustness trace of each trajectory: (B, L, n) -> (B, L), by ``torch.vmap``."""
    return torch.vmap(lambda s: f(s, **kw))(states)


def stlcgpp_robustness(f: stlcgpp_formula.STLFormula, states: torch.Tensor, **kw) -> torch.Tensor:
    """stlcg++'s robustness at t = 0: (B, L, n) -> (B,)."""
    return torch.vmap(lambda s: f.robustness(s, **kw))(states)


def clamped(values: np.ndarray) -> np.ndarray:
    """Ours with stlcg++'s stand-in for infinity."""
    return np.clip(values, -LARGE, LARGE)


def has_always(phi: Formula) -> bool:
    return any(isinstance(node, Always) for node in phi.walk())


def draw_within_horizon(rng: np.random.Generator, count: int, length: int, **kw) -> list[Formula]:
    """``count`` random formulas without constants and with ``horizon <= length - 1``."""
    out: list[Formula] = []
    while len(out) < count:
        phi = random_formula(rng, p_const=0.0, **kw)
        if phi.horizon <= length - 1:
            out.append(phi)
    return out


def assert_exact_within_horizon(phi: Formula, X: np.ndarray, regions: dict) -> None:
    """Exact traces equal at every t where no window of ``phi`` is cut (t <= T - horizon)."""
    ref = stlcgpp_trace(to_stlcgpp(phi, regions), torch.tensor(X), **EXACT).numpy()
    ours = stl.robustness_signal(phi, X, regions)
    fit = X.shape[1] - phi.horizon  # t = 0 .. T - horizon
    np.testing.assert_allclose(ours[:, :fit], ref[:, :fit], rtol=0, atol=1e-12, err_msg=str(phi))


def assert_smooth_and_gradient(phi: Formula, X: np.ndarray, regions: dict, beta: float) -> None:
    """Smooth robustness at t = 0 and its gradient with respect to the states, ours vs stlcg++."""
    xa = torch.tensor(X, requires_grad=True)
    ours = smooth_torch.robustness(phi, xa, regions, beta)
    (g_ours,) = torch.autograd.grad(ours.sum(), xa)
    xb = torch.tensor(X, requires_grad=True)
    ref = stlcgpp_robustness(to_stlcgpp(phi, regions), xb, **smooth(beta))
    (g_ref,) = torch.autograd.grad(ref.sum(), xb)
    context = f"{phi} beta={beta}"
    torch.testing.assert_close(ours, ref, rtol=1e-12, atol=1e-10, msg=context)
    torch.testing.assert_close(g_ours, g_ref, rtol=1e-9, atol=1e-10, msg=context)


# ---------------------------------------------------- pinning stlcg++'s rules ----


def test_stlcgpp_end_of_trace_behaviour():
    """The facts about stlcg++ 0.0.2 the module docstring relies on (the trace of test_exact_vs_rtamt)."""
    x = torch.tensor([[0.1], [0.5], [-0.3], [0.9], [0.2]])  # L = 5, T = 4
    x0 = stlcgpp_formula.Predicate("x0", lambda s: s[..., 0])
    gt = lambda c: stlcgpp_formula.GreaterThan(x0, c)  # noqa: E731

    def trace(f, padding=None):
        return f(x, padding=padding, **EXACT).tolist()

    # forward in time (no reversal): F[1,1] at t is the operand at t + 1; robustness is the trace at t = 0
    assert trace(stlcgpp_formula.Eventually(gt(0.0), [1, 1]))[:4] == pytest.approx([0.5, -0.3, 0.9, 0.2])
    assert stlcgpp_formula.Eventually(gt(0.0), [1, 1]).robustness(x, **EXACT) == pytest.approx(0.5)
    # F: window cut at T, empty -> -1e9
    assert trace(stlcgpp_formula.Eventually(gt(0.2), [1, 3])) == pytest.approx([0.7, 0.7, 0.7, 0.0, -LARGE])
    assert trace(stlcgpp_formula.Eventually(gt(0.2), [7, 9])) == [-LARGE] * 5
    # G: past T the operand is -1e9 too, so any window that runs past T gives -1e9
    assert trace(stlcgpp_formula.Always(gt(0.2), [1, 2])) == pytest.approx([-0.5, -0.5, 0.0, -LARGE, -LARGE])
    assert trace(stlcgpp_formula.Always(gt(0.0), [2, 9])) == [-LARGE] * 5
    # ... where ours cuts it: min over x[2..4], x[3..4], x[4], then empty windows
    ours = stl.robustness_signal(stl.parse("G[2,9] x[0] > 0"), x.numpy())
    np.testing.assert_allclose(ours, [-0.3, 0.2, 0.2, math.inf, math.inf])
    # padding="last" matches our cut G on the non-empty windows (t = 0..2), not on empty ones
    assert trace(stlcgpp_formula.Always(gt(0.0), [2, 9]), "last") == pytest.approx([-0.3, 0.2, 0.2, 0.2, 0.2])
    # U: p at t1 included (t = 3: min(q(4) = 0.2, p(3) = 0.6, p(4) = -0.1) = -0.1), past T -1e9
    until = stlcgpp_formula.Until(gt(0.3), gt(0.0), [1, 1])
    assert trace(until) == pytest.approx([-0.2, -0.6, -0.6, -0.1, -LARGE])
    np.testing.assert_allclose(stl.robustness_signal(stl.parse("x[0] > 0.3 U[1,1] x[0] > 0"), x.numpy())[:4],
                               [-0.2, -0.6, -0.6, -0.1])
    # smooth max: (1/beta) logsumexp(beta a), the masked entries contributing nothing
    beta = 3.0
    got = stlcgpp_formula.Eventually(gt(0.0), [0, 2]).robustness(x, **smooth(beta))
    assert float(got) == pytest.approx(float(torch.logsumexp(beta * x[:3, 0], 0)) / beta, abs=1e-12)


def test_translator_refuses_constants():
    for text in ("true", "F[0,2] false"):
        with pytest.raises(ValueError, match="no Boolean constants"):
            to_stlcgpp(stl.parse(text))


def test_always_past_end_is_the_difference():
    """The one disagreement on exact values: G whose window runs past T. Inside, they agree."""
    x = np.array([[0.5], [1.0], [2.0], [1.5]])  # T = 3
    f = to_stlcgpp(stl.parse("G[0,5] x[0] > 0"))
    assert stl.robustness(stl.parse("G[0,5] x[0] > 0"), x) == 0.5  # cut at T
    assert float(f.robustness(torch.tensor(x), **EXACT)) == -LARGE  # not seen is violated
    assert float(to_stlcgpp(stl.parse("G[0,3] x[0] > 0")).robustness(torch.tensor(x), **EXACT)) == 0.5


@settings(max_examples=30, deadline=None)
@given(
    a=st.integers(0, 20), width=st.integers(0, 20), L=st.integers(2, 18),
    op=st.sampled_from(["F", "G", "U"]), data=st.data(),
)
def test_one_operator_every_window_placement(a, width, L, op, data):
    """F/G/U over predicates, every placement of the window against the end of the trace.

    Default padding: F and U equal ours (clamped) at every t; G where its window fits.
    ``padding="last"``: all three equal ours wherever the window is not empty.
    """
    x = data.draw(trajectories(length=st.just(L)))
    body = f"[{a},{a + width}]"
    phi = stl.parse({"F": f"F{body} x[0] > 2", "G": f"G{body} x[0] > 2", "U": f"x[1] > 1 U{body} x[0] > 2"}[op])
    ours = clamped(stl.robustness_signal(phi, x))
    f = to_stlcgpp(phi)
    ref = f(torch.tensor(x), **EXACT).numpy()
    last = f(torch.tensor(x), padding="last", **EXACT).numpy()
    fits = np.arange(L) + a + width <= L - 1
    nonempty = np.arange(L) + a <= L - 1
    if op == "G":
        np.testing.assert_allclose(ours[fits], ref[fits], rtol=0, atol=1e-12)
        assert (ref[~fits] <= -LARGE).all()
    else:
        np.testing.assert_allclose(ours, ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ours[nonempty], last[nonempty], rtol=0, atol=1e-12)


# ------------------------------------------------------------ exact values ----


def test_random_formulas_within_horizon_match_stlcgpp():
    """60 random formulas with horizon <= T, 6 trajectories each: exact traces where no window is cut."""
    rng = np.random.default_rng(20250611)
    regions = random_regions(rng)
    for phi in draw_within_horizon(rng, 60, T + 1, depth=4, max_bound=5):
        assert_exact_within_horizon(phi, random_trajectories(rng, 6, T, STATE_DIM), regions)


def test_formulas_without_always_match_stlcgpp_at_every_step():
    """G-free formulas, windows often past T: every t, ours clamped to stlcg++'s +-1e9."""
    rng = np.random.default_rng(41)
    regions = random_regions(rng)
    X = random_trajectories(rng, 6, T, STATE_DIM)
    checked = n_past = 0
    while checked < 80:
        phi = random_formula(rng, depth=4, max_bound=10, p_const=0.0)
        if has_always(phi):
            continue
        checked += 1
        n_past += phi.horizon > T
        ref = stlcgpp_trace(to_stlcgpp(phi, regions), torch.tensor(X), **EXACT).numpy()
        ours = clamped(stl.robustness_signal(phi, X, regions))
        np.testing.assert_array_equal(np.abs(ours) >= LARGE, np.abs(ref) >= LARGE, err_msg=str(phi))
        np.testing.assert_allclose(ours, ref, rtol=0, atol=1e-12, err_msg=str(phi))
    assert n_past > 15  # the sample really exercises windows past T


#: until and long windows on T = 64 trajectories; every horizon <= 64
LONG = [
    "x[0] > 1 U[0,20] x[1] > 2", "x[0] > 0.5 U[10,40] in(A)", "!(in(B) U[5,45] !in(A))",
    "F[0,40] G[0,20] in(A)", "G[0,30] (x[0] > 0.5 -> F[0,25] x[1] < 2.0)", "G[0,63] x[2] > -9",
    "(in(A) U[0,30] in(B)) U[0,30] G[0,4] in(C)", "F[20,60] (x[0] < 2 U[0,4] x[1] > 3)",
    "F[64,64] x[0] > 0", "x[0] > 0 U[60,64] x[1] > 2",
]


@pytest.mark.parametrize("text", LONG)
def test_until_and_long_windows_match_stlcgpp(text):
    """Exact traces, smooth values and gradients (beta = 10) on T = 64."""
    rng = np.random.default_rng(zlib.crc32(text.encode()))
    regions = random_regions(rng)
    phi = stl.parse(text)
    assert phi.horizon <= 64
    X = random_trajectories(rng, 2, 64, STATE_DIM)
    assert_exact_within_horizon(phi, X, regions)
    assert_smooth_and_gradient(phi, X, regions, 10.0)


def test_random_long_window_formulas_match_stlcgpp():
    """Random formulas with windows up to 30 wide on T = 48 (horizon <= 48)."""
    rng = np.random.default_rng(48)
    regions = random_regions(rng)
    for phi in draw_within_horizon(rng, 12, 49, depth=3, max_bound=30):
        X = random_trajectories(rng, 3, 48, STATE_DIM)
        assert_exact_within_horizon(phi, X, regions)
        assert_smooth_and_gradient(phi, X, regions, 10.0)


# ----------------------------------------------------- smooth values, gradients ----


@pytest.mark.parametrize("beta", [1.0, 10.0, 50.0])
def test_smooth_robustness_and_gradients_match_stlcgpp(beta):
    """Same temperature, same log-sum-exp: values and d(robustness)/d(states) at t = 0, horizon <= T."""
    rng = np.random.default_rng(int(beta))
    regions = random_regions(rng)
    for phi in draw_within_horizon(rng, 25, T + 1, depth=4, max_bound=5):
        assert_smooth_and_gradient(phi, random_trajectories(rng, 4, T, STATE_DIM), regions, beta)


def test_exact_subgradient_matches_stlcgpp():
    """stlcg++'s exact (``torch.max``) gradient against ours at beta = 1e6, where our soft max is a hard
    one to rounding (module docstring); values differ by at most ln(n)/beta."""
    rng = np.random.default_rng(6)
    regions = random_regions(rng)
    for phi in draw_within_horizon(rng, 40, T + 1, depth=4, max_bound=5):
        X = random_trajectories(rng, 4, T, STATE_DIM)
        xa = torch.tensor(X, requires_grad=True)
        ours = smooth_torch.robustness(phi, xa, regions, 1e6)
        (g_ours,) = torch.autograd.grad(ours.sum(), xa)
        xb = torch.tensor(X, requires_grad=True)
        ref = stlcgpp_robustness(to_stlcgpp(phi, regions), xb, **EXACT)
        (g_ref,) = torch.autograd.grad(ref.sum(), xb)
        np.testing.assert_allclose(ref.detach().numpy(), stl.robustness(phi, X, regions), rtol=0, atol=1e-12)
        torch.testing.assert_close(ours, ref, rtol=0, atol=1e-4, msg=str(phi))
        torch.testing.assert_close(g_ours, g_ref, rtol=0, atol=1e-6, msg=str(phi))


# ------------------------------------------------------------------ slow tier ----


@pytest.mark.slow
def test_many_formulas_match_stlcgpp_slow():
    """The default tier's comparisons at scale: 600 formulas on T = 16, 40 with long windows on T = 128."""
    rng = np.random.default_rng(7)
    regions = random_regions(rng)
    for phi in draw_within_horizon(rng, 600, T + 1, depth=5, max_bound=6):
        X = random_trajectories(rng, 4, T, STATE_DIM)
        assert_exact_within_horizon(phi, X, regions)
        assert_smooth_and_gradient(phi, X, regions, float(rng.choice([1.0, 10.0, 50.0])))
    for phi in draw_within_horizon(rng, 40, 129, depth=4, max_bound=60):
        X = random_trajectories(rng, 2, 128, STATE_DIM)
        assert_exact_within_horizon(phi, X, regions)
        assert_smooth_and_gradient(phi, X, regions, 10.0)
