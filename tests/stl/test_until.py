"""The until's recursion (:func:`stl.semantics.until_recursion`, fused in :mod:`stl.until_torch`)
against its definition written directly: for every t, the max over t1 in t + [a, b] (cut at T)
of min(q(t1), min over [t, t1] of p), each max / min one log-sum-exp (smooth) or one max / min
(exact), O(T^2) loops in float64. Values and gradients, shared and per-row bounds."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from stl.exact import EXACT
from stl.semantics import until_recursion
from stl.smooth_torch import BIG, SmoothTorch

L = 17  # T = 16
BETA = 10.0
#: (a, b): a = 0 and a > 0, inside the trace, cut at T, one step, and empty (a > T)
WINDOWS = [(0, 0), (0, 3), (2, 5), (0, 20), (5, 16), (12, 30), (16, 16), (17, 20), (0, 200)]


def reference_smooth(p: torch.Tensor, q: torch.Tensor, a: int, b: int, beta: float) -> torch.Tensor:
    """The smooth until from its definition: (R, L) -> (R, L); an empty window gives -BIG."""
    last = p.shape[-1] - 1
    cols = []
    for t in range(last + 1):
        terms = []
        for t1 in range(t + a, min(t + b, last) + 1):
            prefix = -torch.logsumexp(-beta * p[:, t : t1 + 1], dim=-1) / beta
            pair = torch.stack([q[:, t1], prefix], dim=-1)
            terms.append(-torch.logsumexp(-beta * pair, dim=-1) / beta)
        if terms:
            cols.append(torch.logsumexp(beta * torch.stack(terms, dim=-1), dim=-1) / beta)
        else:
            cols.append(torch.full_like(p[:, 0], -BIG) + 0.0 * p[:, 0])  # keeps the graph
    return torch.stack(cols, dim=-1)


def reference_exact(p: np.ndarray, q: np.ndarray, a: int, b: int) -> np.ndarray:
    """The exact until from its definition: (R, L) -> (R, L); an empty window gives -inf."""
    last = p.shape[-1] - 1
    out = np.full(p.shape, -np.inf)
    for t in range(last + 1):
        for t1 in range(t + a, min(t + b, last) + 1):
            out[:, t] = np.maximum(out[:, t], np.minimum(q[:, t1], p[:, t : t1 + 1].min(axis=-1)))
    return out


def signals(seed: int, rows: int = 6, dtype: torch.dtype = torch.float64) -> tuple[torch.Tensor, torch.Tensor]:
    rng = np.random.default_rng(seed)
    p, q = (torch.tensor(rng.normal(size=(rows, L)) * 2.0, dtype=dtype, requires_grad=True) for _ in range(2))
    return p, q


def value_and_grads(fn, p: torch.Tensor, q: torch.Tensor, weights: torch.Tensor):
    """The until's value and d(sum of weights * value)/d(p, q): random weights test every step."""
    out = fn(p, q)
    gp, gq = torch.autograd.grad((out * weights).sum(), (p, q), allow_unused=True)
    zero = torch.zeros_like(p)
    return out.detach(), zero if gp is None else gp, zero if gq is None else gq


@pytest.mark.parametrize("a,b", WINDOWS)
def test_smooth_until_equals_definition_float64(a, b):
    p, q = signals(a * 100 + b)
    weights = torch.rand(p.shape, generator=torch.Generator().manual_seed(b), dtype=p.dtype)
    ops = SmoothTorch(BETA)
    got = value_and_grads(lambda x, y: ops.until(x, y, a, b, L), p, q, weights)
    want = value_and_grads(lambda x, y: reference_smooth(x, y, a, b, BETA), p, q, weights)
    for g, w in zip(got, want):
        torch.testing.assert_close(g, w, rtol=1e-10, atol=1e-10)
    assert torch.isfinite(got[1]).all() and torch.isfinite(got[2]).all()


@pytest.mark.parametrize("a,b", [(0, 20), (2, 5), (12, 30)])
def test_smooth_until_float32_equals_definition_to_rounding(a, b):
    p, q = signals(a + 7 * b, rows=64)
    weights = torch.rand(p.shape, generator=torch.Generator().manual_seed(a), dtype=p.dtype)
    ops = SmoothTorch(BETA)
    p32, q32 = (x.detach().float().requires_grad_(True) for x in (p, q))
    got = value_and_grads(lambda x, y: ops.until(x, y, a, b, L), p32, q32, weights.float())
    want = value_and_grads(lambda x, y: reference_smooth(x, y, a, b, BETA), p, q, weights)
    for g, w in zip(got, want):
        torch.testing.assert_close(g.double(), w, rtol=1e-5, atol=2e-5)


def test_smooth_until_per_row_bounds_equal_definition():
    bounds = [(0, 3), (2, 5), (0, 20), (17, 20), (16, 16), (5, 16)]
    p, q = signals(3, rows=len(bounds))
    a = torch.tensor([lo for lo, _ in bounds])
    b = torch.tensor([hi for _, hi in bounds])
    weights = torch.rand(p.shape, generator=torch.Generator().manual_seed(3), dtype=p.dtype)

    def reference(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        return torch.cat([reference_smooth(x[i : i + 1], y[i : i + 1], lo, hi, BETA) for i, (lo, hi) in enumerate(bounds)])

    got = value_and_grads(lambda x, y: SmoothTorch(BETA).until(x, y, a, b, L), p, q, weights)
    want = value_and_grads(reference, p, q, weights)
    for g, w in zip(got, want):
        torch.testing.assert_close(g, w, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("a,b", [(0, 4), (2, 30)])
def test_smooth_until_gradcheck(a, b):
    rng = np.random.default_rng(a + b)
    p, q = (torch.tensor(rng.normal(size=(3, 8)), dtype=torch.float64, requires_grad=True) for _ in range(2))
    ops = SmoothTorch(2.0)
    assert torch.autograd.gradcheck(lambda x, y: ops.until(x, y, a, b, 8), (p, q))


@pytest.mark.parametrize("a,b", WINDOWS)
def test_fused_until_is_the_generic_recursion(a, b):
    p, q = signals(11 + a)
    ops = SmoothTorch(BETA)
    torch.testing.assert_close(ops.until(p, q, a, b, L), until_recursion(p, q, a, b, ops, L), rtol=1e-12, atol=1e-12)


def test_smooth_until_stand_ins_exact_and_gradients_finite():
    p, q = signals(5)
    ops = SmoothTorch(BETA)
    false = torch.full_like(q, -BIG)
    true = torch.full_like(p, BIG)
    assert (ops.until(p, false, 0, 3, L) == -BIG).all()  # every term is the stand-in
    assert (ops.until(p, q, 2, 5, L)[:, L - 2 :] == -BIG).all()  # t + 2 > T: empty windows
    for x, y in ((true, q), (p, false), (false, q), (p, true)):
        x, y = x.detach().requires_grad_(True), y.detach().requires_grad_(True)
        out = ops.until(x, y, 1, 6, L)
        gx, gy = torch.autograd.grad(out.sum(), (x, y))
        assert torch.isfinite(out).all() and torch.isfinite(gx).all() and torch.isfinite(gy).all()


@pytest.mark.parametrize("a,b", WINDOWS)
def test_exact_until_equals_definition(a, b):
    rng = np.random.default_rng(a * 31 + b)
    p, q = rng.normal(size=(2, 6, L)).round(1)  # ties included
    np.testing.assert_array_equal(EXACT.until(p, q, a, b, L), reference_exact(p, q, a, b))


def test_exact_until_per_row_bounds_equal_definition():
    bounds = [(0, 3), (2, 5), (0, 20), (17, 20), (16, 16)]
    rng = np.random.default_rng(2)
    p, q = rng.normal(size=(2, len(bounds), L))
    a = np.array([lo for lo, _ in bounds])
    b = np.array([hi for _, hi in bounds])
    want = np.concatenate([reference_exact(p[i : i + 1], q[i : i + 1], lo, hi) for i, (lo, hi) in enumerate(bounds)])
    np.testing.assert_array_equal(EXACT.until(p, q, a, b, L), want)
