"""Exact robustness against two independent references: rtamt and a naive loop.

What rtamt 0.4.10 does (read from ``rtamt/semantics/stl/discrete_time/offline/
ast_visitor.py``, and pinned by :func:`test_rtamt_end_of_trace_behaviour` below):

* ``StlDiscreteTimeOfflineSpecification`` returns a value at *every* sample
  ``t = 0..T`` (``[[t, rob], ...]``), not only where the formula is decided.
* ``eventually[a,b]`` / ``always[a,b]`` (``visitTimedEventually`` / ``visitTimedAlways``)
  take the max / min over ``t+a .. min(t+b, T)``: the window is cut at the end of the
  trace, and an empty window (``t + a > T``) gives ``-inf`` / ``+inf``. Internally they
  pad the operand with ``-inf`` / ``+inf`` past ``T``, which is the same thing.
* ``p until[a,b] q`` (``visitTimedUntil``) pads ``p`` with ``+inf`` and ``q`` with
  ``-inf`` past ``T`` and computes ``max over t1 in t+[a,b] of min(q(t1), min over
  [t, t1) of p)`` — the left operand is *not* required at ``t1``. So our inclusive
  ``p U[a,b] q`` is rtamt's ``p until[a,b] (p and q)``, and windows past ``T`` behave
  like ours (``-inf`` when empty).
* Predicates: ``x >= c`` and ``x > c`` give ``x - c``; ``x <= c`` and ``x < c`` give
  ``c - x`` (the same floating-point operations as ours, so values agree exactly).
* rtamt's expression grammar has no ``true``/``false`` (``BooleanLiteral`` is not an
  expression: "mismatched input 'true'"). We encode them with rtamt's own end-of-trace
  rule: ``always[L,L](x0 >= 0)`` is ``+inf`` and ``eventually[L,L](x0 >= 0)`` is
  ``-inf`` at every ``t`` of an ``L``-sample trace (pinned below).

* rtamt cannot evaluate a one-sample trace (``evaluate`` reads ``duration``, set only
  between consecutive samples: UnboundLocalError), so rtamt comparisons use L >= 2;
  the naive-loop comparisons cover L = 1.

Since rtamt's end-of-trace handling matches ours (README, Formulas), the rtamt comparison
covers formulas with horizon > T as well as <= T (tested separately). The end-of-trace
rule is also checked against :func:`strategies.naive_signal`, a plain-loop reading of
README, Formulas that shares nothing with either implementation.
"""

from __future__ import annotations

import math
import zlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import stl
from stl.rtamt_syntax import to_rtamt
from stl.syntax import Formula
from strategies import (
    STATE_DIM, T, formulas, naive_signal, random_formula, random_regions, random_trajectories,
    regions_strategy, trajectories,
)

rtamt = pytest.importorskip("rtamt")


# ---------------------------------------------------------- translation ----
# ``stl.rtamt_syntax.to_rtamt`` writes formulas in rtamt's syntax (the benchmark uses it too).


def rtamt_signal_text(text: str, states: np.ndarray) -> np.ndarray:
    """rtamt's offline discrete-time robustness at every sample of one (L, n) trace, L >= 2.

    rtamt 0.4.10 cannot evaluate a one-sample trace: ``evaluate`` reads a variable
    ``duration`` only set between consecutive samples (UnboundLocalError).
    """
    assert states.shape[0] >= 2, "rtamt needs at least two samples"
    spec = rtamt.StlDiscreteTimeOfflineSpecification()
    for i in range(states.shape[1]):
        spec.declare_var(f"x{i}", "float")
    spec.spec = text
    spec.parse()
    data = {"time": list(range(states.shape[0]))}
    data.update({f"x{i}": [float(v) for v in states[:, i]] for i in range(states.shape[1])})
    out = spec.evaluate(data)
    assert [row[0] for row in out] == data["time"]
    return np.array([row[1] for row in out], dtype=np.float64)


def rtamt_signal(phi: Formula, states: np.ndarray, regions: dict) -> np.ndarray:
    return rtamt_signal_text(to_rtamt(phi, regions, states.shape[0]), states)


def assert_same_signal(ours: np.ndarray, ref: np.ndarray, context: str) -> None:
    ours, ref = np.asarray(ours, dtype=np.float64), np.asarray(ref, dtype=np.float64)
    assert ours.shape == ref.shape, context
    assert not np.isnan(ours).any(), context
    # infinities must match exactly (same sign, same places); finite values to rounding
    np.testing.assert_array_equal(np.isposinf(ours), np.isposinf(ref), err_msg=context)
    np.testing.assert_array_equal(np.isneginf(ours), np.isneginf(ref), err_msg=context)
    fin = np.isfinite(ref)
    np.testing.assert_allclose(ours[fin], ref[fin], rtol=0, atol=1e-12, err_msg=context)


# -------------------------------------------------- pinning rtamt's rules ----


def test_rtamt_end_of_trace_behaviour():
    """The facts about rtamt 0.4.10 the module docstring relies on."""
    x = np.array([[0.1], [0.5], [-0.3], [0.9], [0.2]])  # L = 5, T = 4
    inf = math.inf
    # eventually: window cut at T, empty window -> -inf
    np.testing.assert_array_equal(rtamt_signal_text("eventually[1,3](x0 >= 0.2)", x), [0.7, 0.7, 0.7, 0.0, -inf])
    np.testing.assert_array_equal(rtamt_signal_text("eventually[7,9](x0 >= 0.2)", x), [-inf] * 5)
    # always: cut at T, empty -> +inf
    np.testing.assert_allclose(rtamt_signal_text("always[2,9](x0 >= 0.0)", x), [-0.3, 0.2, 0.2, inf, inf])
    # until: left operand only on [t, t1) (t=3: p(4) = 0.2 is not needed, q(4) = -0.2 wins);
    # t1 past T contributes -inf, so t = 4 (window [5, 6]) is -inf
    sig = rtamt_signal_text("(x0 >= 0.0) until[1,2] (x0 >= 0.4)", x)
    np.testing.assert_allclose(sig, [0.1, -0.3, -0.3, -0.2, -inf])
    sig = rtamt_signal_text("(x0 >= 0.3) until[1,1] (x0 >= 0.0)", x)
    np.testing.assert_allclose(sig, [-0.2, -0.3, -0.6, 0.2, -inf])  # t=0: p(0) = -0.2, p(1) unused
    # the true/false encodings
    np.testing.assert_array_equal(rtamt_signal_text("always[5,5](x0 >= 0.0)", x), [inf] * 5)
    np.testing.assert_array_equal(rtamt_signal_text("eventually[5,5](x0 >= 0.0)", x), [-inf] * 5)


def test_until_translation_matters():
    """Where p fails only at t1, ours and rtamt's plain until differ; the translation fixes it."""
    x = np.array([[1.0], [1.0], [-1.0]])
    phi = stl.parse("(x[0] > 0) U[2,2] (x[0] < 0)")
    assert stl.robustness(phi, x) == -1.0  # p fails at t1 = 2
    plain = rtamt_signal_text("(x0 > 0) until[2,2] (x0 < 0)", x)
    assert plain[0] == 1.0  # rtamt's own until ignores p at t1
    assert_same_signal(stl.robustness_signal(phi, x), rtamt_signal(phi, x, {}), str(phi))


# ------------------------------------------------------ rtamt comparison ----


def _pairs(seed: int, count: int, **kw):
    rng = np.random.default_rng(seed)
    regions = random_regions(rng)
    states = random_trajectories(rng, count, T, STATE_DIM)
    for j in range(count):
        yield random_formula(rng, **kw), states[j], regions


def test_random_formulas_match_rtamt():
    """300 random formula/trajectory pairs, compared at every t = 0..T."""
    n_past = 0
    for phi, x, regions in _pairs(seed=20240607, count=300, depth=4):
        n_past += phi.horizon > T
        assert_same_signal(stl.robustness_signal(phi, x, regions), rtamt_signal(phi, x, regions), str(phi))
    assert n_past > 30  # the sample really exercises windows past T


def test_formulas_within_horizon_match_rtamt():
    """Formulas with horizon <= T, where no window is cut: robustness at t = 0."""
    rng = np.random.default_rng(7)
    regions = random_regions(rng)
    states = random_trajectories(rng, 120, T, STATE_DIM)
    checked = 0
    while checked < 120:
        phi = random_formula(rng, depth=3, max_bound=5)
        if phi.horizon > T:
            continue
        x = states[checked]
        ref = rtamt_signal(phi, x, regions)
        got = stl.robustness(phi, x, regions)
        assert got == pytest.approx(ref[0], abs=1e-12), str(phi)
        checked += 1


def test_formulas_past_horizon_match_rtamt():
    """Formulas whose windows all run past T, on short traces."""
    rng = np.random.default_rng(11)
    regions = random_regions(rng)
    checked = 0
    while checked < 80:
        phi = random_formula(rng, depth=3, max_bound=8)
        L = int(rng.integers(2, 8))
        if phi.horizon < L:
            continue
        x = random_trajectories(rng, 1, L - 1, STATE_DIM)[0]
        assert_same_signal(stl.robustness_signal(phi, x, regions), rtamt_signal(phi, x, regions), f"{phi} L={L}")
        checked += 1


HAND_PICKED = [
    "x[0] > 1.5", "x[1] >= -0.25", "x[2] < 3.0", "x[0] <= 2.0",
    "!(x[0] > 1.5)", "!!(x[1] < 2.0)", "!in(A)", "!in(0.5, 2.0, 3.0, 4.5)",
    "in(A) & !in(B)", "in(A) | (x[2] > 1.0)", "(x[0] > 1) -> (x[1] < 2)",
    "F[0,5] in(A)", "G[3,8] in(B)", "F[0,10] G[0,6] in(0.5, 2.0, 3.0, 4.5)",
    "(F[0,5] in(A)) & (G[3,8] in(B)) | F[7,8] in(C)", "!in(C) U[0,12] in(A)",
    "G[0,16] (x[0] > 0.5 -> F[1,3] x[1] < 2.0)", "F[0,2] !G[1,4] !(x[0] >= 2.5)",
    "(in(A) U[2,5] in(B)) U[0,4] G[0,2] in(C)", "!(!in(A) U[0,16] x[1] > 3.0)",
    "G[10,20] F[0,9] in(A)", "F[16,16] x[0] > 0", "F[17,40] x[0] > 0", "G[17,17] x[0] > 0",
    "x[0] > 0 U[15,30] x[1] > 2", "x[0] > 0 U[0,0] x[1] > 2", "F[3,3] (x[2] < 1 U[1,1] x[2] > 1)",
]


@pytest.mark.parametrize("text", HAND_PICKED)
def test_hand_picked_formulas_match_rtamt(text):
    rng = np.random.default_rng(zlib.crc32(text.encode()))
    regions = random_regions(rng)
    phi = stl.parse(text)
    for x in random_trajectories(rng, 3, T, STATE_DIM):
        assert_same_signal(stl.robustness_signal(phi, x, regions), rtamt_signal(phi, x, regions), text)


@settings(max_examples=60, deadline=None)
@given(phi=formulas(max_leaves=6), x=trajectories(st.integers(2, T + 1)), regions=regions_strategy())
def test_hypothesis_formulas_match_rtamt(phi, x, regions):
    assert_same_signal(stl.robustness_signal(phi, x, regions), rtamt_signal(phi, x, regions), str(phi))


# ------------------------------------------------------ naive reference ----


def test_naive_reference_on_hand_computed_trace():
    """The reference itself, on values worked out by hand."""
    x = np.array([[0.0], [2.0], [1.0], [3.0]])
    assert naive_signal(stl.parse("F[1,2] x[0] > 1"), x) == [1.0, 2.0, 2.0, -math.inf]
    assert naive_signal(stl.parse("G[0,5] x[0] > 0"), x) == [0.0, 1.0, 1.0, 3.0]
    assert naive_signal(stl.parse("G[4,5] x[0] > 0"), x) == [math.inf] * 4
    # p U[1,2] q: t=0: t1=1 -> min(q1=1, p0..p1 = min(0,2)) = 0; t1=2 -> min(q2=0, p0..2) = 0
    sig = naive_signal(stl.parse("x[0] > 0 U[1,2] x[0] > 1"), x)
    assert sig == [0.0, 1.0, 1.0, -math.inf]


def test_robustness_signal_matches_naive_loop_random():
    rng = np.random.default_rng(3)
    regions = random_regions(rng)
    X = random_trajectories(rng, 250, T, STATE_DIM)
    for j in range(250):
        phi = random_formula(rng, depth=4, max_bound=12)
        ours = stl.robustness_signal(phi, X[j], regions)
        assert_same_signal(ours, naive_signal(phi, X[j], regions), str(phi))
        t = int(rng.integers(0, T + 1))
        assert stl.robustness(phi, X[j], regions, t=t) == ours[t]


@settings(max_examples=150, deadline=None)
@given(phi=formulas(max_leaves=8), x=trajectories(), regions=regions_strategy())
def test_robustness_signal_matches_naive_loop(phi, x, regions):
    assert_same_signal(stl.robustness_signal(phi, x, regions), naive_signal(phi, x, regions), str(phi))


@settings(max_examples=60, deadline=None)
@given(
    a=st.integers(0, 25), width=st.integers(0, 25), L=st.integers(1, 18),
    op=st.sampled_from(["F", "G", "U"]), data=st.data(),
)
def test_windows_past_end_of_trace_match_naive(a, width, L, op, data):
    """One temporal operator over a predicate, every placement of its window vs the trace end."""
    x = data.draw(trajectories(length=st.just(L)))
    body = f"[{a},{a + width}]"
    text = {"F": f"F{body} x[0] > 2", "G": f"G{body} x[0] > 2", "U": f"x[1] > 1 U{body} x[0] > 2"}[op]
    phi = stl.parse(text)
    ours = stl.robustness_signal(phi, x)
    ref = naive_signal(phi, x)
    assert_same_signal(ours, ref, text)
    empty = [t + a > L - 1 for t in range(L)]
    fill = math.inf if op == "G" else -math.inf
    assert all(ours[t] == fill for t in range(L) if empty[t])


def test_batched_signal_matches_naive():
    """(B, T+1, n) input evaluates each trajectory independently."""
    rng = np.random.default_rng(5)
    regions = random_regions(rng)
    X = random_trajectories(rng, 6, T, STATE_DIM)
    for _ in range(20):
        phi = random_formula(rng, depth=4)
        sig = stl.robustness_signal(phi, X, regions)
        assert sig.shape == (6, T + 1)
        for j in range(6):
            assert_same_signal(sig[j], naive_signal(phi, X[j], regions), str(phi))
        np.testing.assert_array_equal(stl.robustness(phi, X, regions), sig[:, 0])
