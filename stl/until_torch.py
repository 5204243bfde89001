"""``p U[a,b] q`` in smooth torch, fused: :func:`stl.semantics.until_recursion` in one pass.

The recursion over the offset ``k`` (the running prefix softmin ``P_k(t) = smin(P_{k-1}(t),
p(t + k))``, the result ``R(t) = smax over k in [a, b] of smin(q(t + k), P_k(t))``) runs on
``beta``-scaled, negated signals (``-beta p``), so each step is two ``torch.logaddexp`` on
(rows, L - k) slices (offsets past ``T`` are never formed: the window is cut at ``T``) and one
into the running smax. The backward is written out: the softmax weights of each log-sum-exp,
``exp(input - output)``, all in [0, 1] and never ``inf - inf``. O(b) steps on (rows, L) arrays,
where the table of windows was O(L) steps on (rows, L, L).

The stand-in rule of :class:`stl.smooth_torch.SmoothTorch` is kept where it decides a value:
a step with an empty window, or whose terms are all at most ``-big``, gives exactly ``-big``
(zero gradient). Elsewhere values equal the unfused rule's to rounding (log-sum-exp is
associative); near ``+-big`` they may differ by ``ln(n) / beta``.
"""

from __future__ import annotations

from typing import Any

import torch
from torch.autograd.function import once_differentiable

from stl.semantics import last_offset


def offset_range(a: Any, b: Any, length: int) -> tuple[int, int]:
    """First and last offset ``k`` the recursion visits; per-row bounds (R,) cover all rows."""
    if isinstance(a, int):
        return a, min(b, length - 1)
    if torch.compiler.is_compiling():  # no data-dependent ints in a graph: every offset
        return 0, length - 1
    return max(int(a.min()), 0), last_offset(b, length)


class _Until(torch.autograd.Function):
    """``(p, q)`` (R, L) -> (R, L); ``a``, ``b`` ints or (R,) long tensors. Inside, signals are
    time-major (L, R), so that every shifted slice ``[k:]`` is one contiguous block."""

    @staticmethod
    def forward(ctx: Any, p: torch.Tensor, q: torch.Tensor, a: Any, b: Any, beta: float,
                big: float) -> torch.Tensor:
        length = p.shape[-1]
        first, last = offset_range(a, b, length)
        neg_p, neg_q = (p * -beta).t().contiguous(), (q * -beta).t().contiguous()
        # -beta P_k = top_k + rest_k: top_k the plain max (exact), rest_k in [0, ln(k + 1)] (small,
        # so a chain of log-sum-exps does not round at the scale of beta |p|)
        tops, rests, prefix = [neg_p], [torch.zeros_like(neg_p)], [neg_p]  # (L - k, R)
        terms: dict[int, torch.Tensor] = {}  # beta * smin(q(t + k), P_k(t)), -inf where k is not kept
        high = torch.full_like(neg_p, -torch.inf)  # the max of the kept terms
        for k in range(last + 1):
            n = length - k
            if k:
                top = torch.maximum(tops[-1][:n], neg_p[k:])
                rest = torch.sub(tops[-1][:n], top).add_(rests[-1][:n])
                torch.logaddexp(rest, torch.sub(neg_p[k:], top), out=rest)
                tops.append(top)
                rests.append(rest)
                prefix.append(top + rest)
            if k < first:
                continue
            term = torch.logaddexp(neg_q[k:], prefix[k]).neg_()
            if not isinstance(a, int):
                term.masked_fill_(~((a <= k) & (k <= b)), -torch.inf)
            torch.maximum(high[:n], term, out=high[:n])
            terms[k] = term
        stand_in = high <= -beta * big
        shift = high.masked_fill(stand_in, 0.0)
        total = torch.zeros_like(neg_p)  # sum of exp(term - shift): in [1 / (number of terms), number of terms]
        for k, term in terms.items():
            total[: length - k] += torch.sub(term, shift[: length - k]).exp_()
        acc = (total.log_() + shift).masked_fill_(stand_in, torch.inf)  # beta R; +inf: no weight in backward
        ctx.first, ctx.last = first, last
        ctx.tops, ctx.rests, ctx.prefix, ctx.terms = tops, rests, prefix, terms
        ctx.save_for_backward(neg_p, neg_q, acc)
        return (acc / beta).masked_fill_(stand_in, -big).t()

    @staticmethod
    @once_differentiable
    def backward(ctx: Any, grad: torch.Tensor) -> tuple[Any, ...]:
        neg_p, neg_q, acc = ctx.saved_tensors
        tops, rests, prefix, terms = ctx.tops, ctx.rests, ctx.prefix, ctx.terms
        length = neg_p.shape[0]
        grad = grad.t().contiguous()
        grad_p, grad_q = torch.zeros_like(neg_p), torch.zeros_like(neg_q)
        carry = None  # d/dP_k(t) through P_{k+1}(t), (L - k - 1, R)
        for k in range(ctx.last, -1, -1):
            n = length - k
            grad_prefix = torch.zeros_like(prefix[k])
            if k >= ctx.first:
                term = terms[k]
                weight = grad[:n] * torch.exp(term - acc[:n])  # d R / d term_k
                grad_q[k:] += weight * torch.exp(neg_q[k:] + term)
                grad_prefix += weight * torch.exp(prefix[k] + term)
            if carry is not None:
                grad_prefix[: n - 1] += carry
            if k:  # the weights of P_k's log-sum-exp, from its exact max and small rest
                top, rest = tops[k], rests[k]
                grad_p[k:] += grad_prefix * torch.exp(neg_p[k:] - top - rest)
                carry = grad_prefix * torch.exp(tops[k - 1][:n] - top + (rests[k - 1][:n] - rest))
            else:
                grad_p += grad_prefix
        return grad_p.t(), grad_q.t(), None, None, None, None


def smooth_until(p: torch.Tensor, q: torch.Tensor, a: Any, b: Any, beta: float, big: float) -> torch.Tensor:
    """Smooth ``p U[a,b] q`` at every step: ``p``, ``q`` (R, L) -> (R, L); ``a``, ``b`` ints or (R,)."""
    return _Until.apply(p, q, a, b, beta, big)
