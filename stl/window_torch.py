"""``F[a,b]`` / ``G[a,b]`` in smooth torch, fused: :func:`stl.semantics.window_recursion` in one pass.

The smooth max over ``k in [a, b]`` of ``x(t + k)`` is one log-sum-exp (it is associative), so
it is formed over the offset ``k`` on (L - k, rows) slices (offsets past ``T`` are never formed:
the window is cut at ``T``): a first pass takes the plain max ``m(t)`` (exact), a second sums
``exp(beta (x(t + k) - m(t)))``, one ``exp`` per offset. The backward is written out: the
softmax weights ``exp(beta x(t + k) - beta y(t))``, in [0, 1]. O(b - a) steps on (L, rows)
arrays and O(L) memory per row, where the table of windows was (rows, L, L).

The stand-in rule of :class:`stl.smooth_torch.SmoothTorch` is kept: a step whose window is
empty, or holds only values at most ``-big`` (``min``: at least ``+big``), gives exactly the
stand-in (zero gradient). Elsewhere values equal the table's to rounding; the table also summed
its masked entries at ``-+big``, so within a few ``1/beta`` of ``-+big`` they may differ by up to
``ln(L) / beta``.
"""

from __future__ import annotations

from typing import Any

import torch
from torch.autograd.function import once_differentiable

from stl.until_torch import offset_range


def _kept(a: Any, b: Any, k: int) -> Any:
    """Rows (R,) bool whose window ``[a, b]`` holds offset ``k``; ``None`` for int bounds (all do)."""
    return None if isinstance(a, int) else (a <= k) & (k <= b)


class _Window(torch.autograd.Function):
    """``x`` (R, L) -> (R, L); ``a``, ``b`` ints or (R,) long tensors; ``sign`` +1 (max) or -1
    (min). Inside, signals are ``sign * x``, time-major (L, R): every slice ``[k:]`` is one block."""

    @staticmethod
    def forward(ctx: Any, x: torch.Tensor, a: Any, b: Any, sign: float, beta: float, big: float) -> torch.Tensor:
        length = x.shape[-1]
        first, last = offset_range(a, b, length)
        signed = (x * sign).t().contiguous()
        high = torch.full_like(signed, -torch.inf)  # the plain max over the window, -inf if empty
        for k in range(first, last + 1):
            n, keep = length - k, _kept(a, b, k)
            term = signed[k:] if keep is None else signed[k:].masked_fill(~keep, -torch.inf)
            torch.maximum(high[:n], term, out=high[:n])
        stand_in = high <= -big
        scaled = signed * beta
        shift = high.masked_fill_(stand_in, 0.0).mul_(beta)
        total = torch.zeros_like(signed)  # sum of exp(beta x(t + k) - shift): in [1, number of terms]
        for k in range(first, last + 1):
            n, keep = length - k, _kept(a, b, k)
            part = torch.sub(scaled[k:], shift[:n]).exp_()
            total[:n] += part if keep is None else part.masked_fill_(~keep, 0.0)
        out = total.log_().add_(shift).masked_fill_(stand_in, torch.inf)  # beta * sign * y; +inf: no weight
        ctx.first, ctx.last, ctx.a, ctx.b = first, last, a, b
        ctx.save_for_backward(scaled, out)
        return (out * (sign / beta)).masked_fill_(stand_in, -sign * big).t()

    @staticmethod
    @once_differentiable
    def backward(ctx: Any, grad: torch.Tensor) -> tuple[Any, ...]:
        scaled, out = ctx.saved_tensors
        length = scaled.shape[0]
        grad = grad.t().contiguous()
        grad_x = torch.zeros_like(scaled)
        for k in range(ctx.first, ctx.last + 1):
            n, keep = length - k, _kept(ctx.a, ctx.b, k)
            weight = torch.sub(scaled[k:], out[:n]).exp_().mul_(grad[:n])  # d y(t) / d x(t + k), times grad
            grad_x[k:] += weight if keep is None else weight.masked_fill_(~keep, 0.0)
        return grad_x.t(), None, None, None, None, None


#: Signals of up to this many steps (T <= 32: the paper's T = 16 and every committed run) take the
#: window table, (L, L) or (R, L, L) entries summed by one log-sum-exp per step, as every committed
#: controller was trained with: its float rounding, and so those trainings, stay bit for bit. Longer
#: ones take the recursion (the same values to rounding), whose cost is O(L) per row and step.
TABLE_LENGTH = 33

_OFFSETS: dict[tuple[int, torch.device], torch.Tensor] = {}


def _offsets(length: int, device: torch.device) -> torch.Tensor:
    """(L, L) ``[t, s] -> s - t``, cached per length and device."""
    key = (length, device)
    if key not in _OFFSETS:
        steps = torch.arange(length, device=device)
        _OFFSETS[key] = steps[None, :] - steps[:, None]
    return _OFFSETS[key]


def _window_table(x: torch.Tensor, a: Any, b: Any, sign: float, beta: float, big: float) -> torch.Tensor:
    """The window as the table of its steps: (R, L) -> (R, L) (or (L,) -> (L,))."""
    fill = -big if sign > 0 else big
    offset = _offsets(x.shape[-1], x.device)
    if isinstance(a, int):
        mask = (offset >= a) & (offset <= b)  # (L, L)
    else:
        mask = (offset >= a[:, None, None]) & (offset <= b[:, None, None])  # (R, L, L)
    vals = sign * torch.where(mask, x.unsqueeze(-2), fill)
    out = sign * torch.logsumexp(beta * vals, dim=-1) / beta
    # an empty window, or one holding only the stand-in, gives exactly the stand-in
    return torch.where(vals.amax(dim=-1) <= -big, fill, out)


def smooth_window(x: torch.Tensor, a: Any, b: Any, mode: str, beta: float, big: float) -> torch.Tensor:
    """Smooth ``F[a,b]`` (``mode`` "max") or ``G[a,b]`` ("min") at every step: ``x`` (R, L) -> (R, L);
    ``a``, ``b`` ints or (R,) long tensors. Up to :data:`TABLE_LENGTH` steps by the table, beyond by
    the recursion."""
    sign = 1.0 if mode == "max" else -1.0
    if x.shape[-1] <= TABLE_LENGTH:
        return _window_table(x, a, b, sign, beta, big)
    return _Window.apply(x, a, b, sign, beta, big)
