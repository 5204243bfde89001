"""The F / G windows (:func:`stl.semantics.window_recursion`, fused in :mod:`stl.window_torch`)
against their definition written directly: for every t, one log-sum-exp (smooth) or one max / min
(exact) over s in [t + a, t + b] cut at T, an empty window giving -BIG / +BIG (-inf / +inf),
O(T^2) loops in float64. Values and gradients, shared and per-row bounds, nested F G and G F."""

from __future__ import annotations

from typing import Callable

import numpy as np
import pytest
import torch

import stl
from stl import smooth_torch
from stl.exact import EXACT
from stl.semantics import evaluate_tree, window_recursion
from stl.smooth_torch import BIG, SmoothTorch

L = 17  # T = 16


@pytest.fixture(autouse=True, params=["recursion", "table"])
def window_path(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> str:
    """Every test on both smooth paths: the recursion (for long signals) and the window table (up to
    ``stl.window_torch.TABLE_LENGTH`` steps, the committed runs' rounding)."""
    from stl import window_torch

    monkeypatch.setattr(window_torch, "TABLE_LENGTH", 0 if request.param == "recursion" else 10**6)
    return request.param
BETA = 10.0
#: (a, b): a = 0 and a > 0, inside the trace, cut at T, b >= T, one step, and empty (a > T)
WINDOWS = [(0, 1), (0, 3), (2, 5), (0, 20), (5, 16), (12, 30), (16, 16), (3, 3), (17, 20), (0, 200)]
MODES = ("max", "min")


def reference_smooth(x: torch.Tensor, a: int, b: int, mode: str, beta: float) -> torch.Tensor:
    """The smooth window from its definition: (R, L) -> (R, L); an empty window gives -+BIG."""
    sign = 1.0 if mode == "max" else -1.0
    last = x.shape[-1] - 1
    cols = []
    for t in range(last + 1):
        part = x[:, t + a : min(t + b, last) + 1]
        if part.shape[-1]:
            cols.append(sign * torch.logsumexp(sign * beta * part, dim=-1) / beta)
        else:
            cols.append(torch.full_like(x[:, 0], -sign * BIG) + 0.0 * x[:, 0])  # keeps the graph
    return torch.stack(cols, dim=-1)


def reference_exact(x: np.ndarray, a: int, b: int, mode: str) -> np.ndarray:
    """The exact window from its definition: (R, L) -> (R, L); an empty window gives -+inf."""
    last = x.shape[-1] - 1
    out = np.full(x.shape, -np.inf if mode == "max" else np.inf)
    for t in range(last + 1):
        part = x[:, t + a : min(t + b, last) + 1]
        if part.shape[-1]:
            out[:, t] = part.max(axis=-1) if mode == "max" else part.min(axis=-1)
    return out


def signal(seed: int, rows: int = 6, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """A random signal (rows, L), differentiable."""
    rng = np.random.default_rng(seed)
    return torch.tensor(rng.normal(size=(rows, L)) * 2.0, dtype=dtype, requires_grad=True)


Window = Callable[[torch.Tensor], torch.Tensor]


def value_and_grad(fn: Window, x: torch.Tensor, weights: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The window's value and d(sum of weights * value)/dx: random weights test every step."""
    out = fn(x)
    (grad,) = torch.autograd.grad((out * weights).sum(), x)
    return out.detach(), grad


def weights_like(x: torch.Tensor, seed: int) -> torch.Tensor:
    """Seeded weights in [0, 1), the shape and dtype of ``x``."""
    return torch.rand(x.shape, generator=torch.Generator().manual_seed(seed), dtype=torch.float64).to(x.dtype)


def per_row(bounds: list[tuple[int, int]], fn: Callable[[torch.Tensor, int, int], torch.Tensor]
            ) -> tuple[torch.Tensor, torch.Tensor, Window]:
    """Per-row bound tensors (R,) and the reference run row by row with each row's bounds."""
    a = torch.tensor([lo for lo, _ in bounds])
    b = torch.tensor([hi for _, hi in bounds])
    return a, b, lambda x: torch.cat([fn(x[i : i + 1], lo, hi) for i, (lo, hi) in enumerate(bounds)])


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("a,b", WINDOWS)
def test_smooth_window_equals_definition_float64(a, b, mode):
    x = signal(a * 100 + b)
    weights = weights_like(x, b)
    got = value_and_grad(lambda y: SmoothTorch(BETA).window(y, a, b, mode), x, weights)
    want = value_and_grad(lambda y: reference_smooth(y, a, b, mode, BETA), x, weights)
    for g, w in zip(got, want):
        torch.testing.assert_close(g, w, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("a,b", [(0, 10), (2, 5), (12, 30), (0, 200)])
def test_smooth_window_float32_equals_definition_to_rounding(a, b, mode):
    x = signal(a + 7 * b, rows=64)
    weights = weights_like(x, a)
    x32 = x.detach().float().requires_grad_(True)
    got = value_and_grad(lambda y: SmoothTorch(BETA).window(y, a, b, mode), x32, weights.float())
    want = value_and_grad(lambda y: reference_smooth(y, a, b, mode, BETA), x, weights)
    for g, w in zip(got, want):
        torch.testing.assert_close(g.double(), w, rtol=1e-5, atol=2e-5)


@pytest.mark.parametrize("mode", MODES)
def test_smooth_window_per_row_bounds_equal_definition(mode):
    bounds = [(0, 3), (2, 5), (0, 20), (17, 20), (16, 16), (5, 16), (3, 3)]
    x = signal(3, rows=len(bounds))
    a, b, reference = per_row(bounds, lambda y, lo, hi: reference_smooth(y, lo, hi, mode, BETA))
    weights = weights_like(x, 3)
    got = value_and_grad(lambda y: SmoothTorch(BETA).window(y, a, b, mode), x, weights)
    want = value_and_grad(reference, x, weights)
    for g, w in zip(got, want):
        torch.testing.assert_close(g, w, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("a,b", [(0, 4), (2, 30), (9, 12)])
def test_smooth_window_gradcheck(a, b, mode):
    x = torch.tensor(np.random.default_rng(a + b).normal(size=(3, 10)), dtype=torch.float64, requires_grad=True)
    ops = SmoothTorch(2.0)
    assert torch.autograd.gradcheck(lambda y: ops.window(y, a, b, mode), (x,))
    rows_a, rows_b = torch.tensor([a, 0, a + 1]), torch.tensor([b, 2, b])
    assert torch.autograd.gradcheck(lambda y: ops.window(y, rows_a, rows_b, mode), (x,))


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("a,b", WINDOWS)
def test_fused_window_is_the_generic_recursion(a, b, mode):
    x = signal(11 + a)
    ops = SmoothTorch(BETA)
    torch.testing.assert_close(ops.window(x, a, b, mode), window_recursion(x, a, b, mode, ops, L), rtol=1e-12, atol=1e-12)


def test_smooth_window_of_one_signal_is_its_row():
    x = signal(4)
    ops = SmoothTorch(BETA)
    torch.testing.assert_close(ops.window(x[2], 1, 6, "min"), ops.window(x, 1, 6, "min")[2], rtol=0, atol=0)


def test_smooth_window_stand_ins_exact_and_gradients_finite():
    x = signal(5)
    ops = SmoothTorch(BETA)
    false, true = torch.full_like(x, -BIG), torch.full_like(x, BIG)
    assert (ops.window(false, 0, 3, "max") == -BIG).all() and (ops.window(true, 0, 3, "min") == BIG).all()
    assert (ops.window(x, 2, 5, "max")[:, L - 2 :] == -BIG).all()  # t + 2 > T: empty windows
    assert (ops.window(x, 2, 5, "min")[:, L - 2 :] == BIG).all()
    mixed = torch.where(torch.arange(L) < L // 2, x, -BIG).detach().requires_grad_(True)
    out = ops.window(mixed, 1, 3, "max")
    (grad,) = torch.autograd.grad(out.sum(), mixed)
    assert (out[:, L // 2 :] == -BIG).all() and (grad[:, L // 2 + 1 :] == 0).all()  # only stand-ins: no weight
    assert torch.isfinite(out).all() and torch.isfinite(grad).all()


@pytest.mark.parametrize("text,inner,outer", [
    ("F[0,10] G[0,5] x[0] > 0.5", (0, 5, "min"), (0, 10, "max")),
    ("G[2,7] F[1,12] x[0] > 0.5", (1, 12, "max"), (2, 7, "min")),
    ("F[3,20] G[10,14] x[0] > 0.5", (10, 14, "min"), (3, 20, "max")),
])
def test_nested_windows_equal_definition(text, inner, outer):
    """A whole formula through the tree driver, every step: the nested definition's values and
    d/d(states), where the inner window's empty steps (+-BIG) reach the outer window."""
    x = signal(17, rows=5)
    states = x[..., None]  # (R, L, 1)
    phi = stl.parse(text)
    weights = weights_like(x, 2)

    def reference(y: torch.Tensor) -> torch.Tensor:
        return reference_smooth(reference_smooth(y - 0.5, *inner, BETA), *outer, BETA)

    got = value_and_grad(lambda y: evaluate_tree(phi, y[..., None], SmoothTorch(BETA), {}), x, weights)
    want = value_and_grad(reference, x, weights)
    for g, w in zip(got, want):
        torch.testing.assert_close(g, w, rtol=1e-10, atol=1e-10)
    torch.testing.assert_close(smooth_torch.robustness(phi, states, None, BETA), want[0][:, 0], rtol=1e-10, atol=1e-10)
    exact = reference_exact(reference_exact(x.detach().numpy() - 0.5, *inner), *outer)
    np.testing.assert_allclose(stl.robustness(phi, states.detach().numpy()), exact[:, 0], rtol=1e-12)


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("a,b", WINDOWS)
def test_exact_window_equals_definition(a, b, mode):
    x = np.random.default_rng(a * 31 + b).normal(size=(6, L)).round(1)  # ties included
    np.testing.assert_array_equal(EXACT.window(x, a, b, mode), reference_exact(x, a, b, mode))


@pytest.mark.parametrize("mode", MODES)
def test_exact_window_per_row_bounds_equal_definition(mode):
    bounds = [(0, 3), (2, 5), (0, 20), (17, 20), (16, 16), (5, 16), (0, 0)]
    x = np.random.default_rng(2).normal(size=(len(bounds), L))
    x[1, 4], x[2, 0] = np.inf, -np.inf
    a, b = np.array([lo for lo, _ in bounds]), np.array([hi for _, hi in bounds])
    want = np.concatenate([reference_exact(x[i : i + 1], lo, hi, mode) for i, (lo, hi) in enumerate(bounds)])
    np.testing.assert_array_equal(EXACT.window(x, a, b, mode), want)
