"""Smooth robustness as a CasADi expression (SX or MX), for the NLP oracle.

Same rules and the same finite stand-ins for infinity (``+-big``) as
:mod:`stl.smooth_torch`; a signal is a ``1 x L`` row.
"""

from __future__ import annotations

from typing import Any, Mapping

import casadi as ca
import numpy as np

from stl.exact import check_step
from stl.measures import max_state_index
from stl.regions import regions_for
from stl.semantics import evaluate_tree, until_recursion, window_steps
from stl.smooth_torch import BIG
from stl.syntax import Formula


def _is_symbolic(v: Any) -> bool:
    return isinstance(v, (ca.SX, ca.MX))


class SmoothCasadi:
    """Smooth semantics on CasADi rows (1, L).

    Interval bounds are Python ints, or CasADi scalars (a parametric NLP's windows);
    ``beta`` is a positive float or a CasADi scalar parameter (taken on trust).
    """

    def __init__(self, beta: Any, big: float = BIG) -> None:
        if _is_symbolic(beta):
            self.beta: Any = beta
        else:
            if not beta > 0:
                raise ValueError(f"beta must be positive, got {beta!r}")
            self.beta = float(beta)
        self.neg_inf = -float(big)
        self.pos_inf = float(big)

    def _lse(self, v: Any, sign: float) -> Any:
        """sign * (1/beta) log sum exp(sign * beta * v) over a row, stabilised by its max."""
        w = sign * v
        m = ca.mmax(w)
        out = m + ca.log(ca.sum2(ca.exp(self.beta * (w - m)))) / self.beta
        return sign * ca.if_else(m <= self.neg_inf, self.neg_inf, out)  # only stand-ins: exactly it

    def const(self, like: Any, value: float) -> Any:
        return ca.DM(np.full((1, like.shape[1]), min(max(value, self.neg_inf), self.pos_inf)))

    def neg(self, x: Any) -> Any:
        return -x

    def max2(self, x: Any, y: Any) -> Any:
        m = ca.fmax(x, y)
        out = m + ca.log(ca.exp(self.beta * (x - m)) + ca.exp(self.beta * (y - m))) / self.beta
        return ca.if_else(m <= self.neg_inf, self.neg_inf, out)  # -big is the identity

    def min2(self, x: Any, y: Any) -> Any:
        return -self.max2(-x, -y)

    def norm2(self, dx: Any, dy: Any) -> Any:
        """``sqrt(dx^2 + dy^2)``, exact in value; at 0 its derivatives are 0, not NaN (the square root
        reads 1 there and its branch is dropped: CasADi's if_else zeroes the branch not taken)."""
        sq = dx * dx + dy * dy
        positive = sq > 0
        return ca.if_else(positive, ca.sqrt(ca.if_else(positive, sq, 1.0)), 0.0)

    def window(self, x: Any, a: Any, b: Any, mode: str) -> Any:
        if mode not in ("max", "min"):
            raise ValueError(f"unknown window mode {mode!r}")
        sign, fill = (1.0, self.neg_inf) if mode == "max" else (-1.0, self.pos_inf)
        last = x.shape[1] - 1
        if _is_symbolic(a) or _is_symbolic(b):
            return self._symbolic_window(x, a, b, sign, fill)
        if int(a) == int(b):  # one step: x(t + a), the stand-in past T (the until's shift)
            k = int(a)
            return ca.horzcat(x[0, k:], ca.DM(np.full((1, min(k, last + 1)), fill))) if k else x
        cols = []
        for t in range(last + 1):
            steps = window_steps(t, int(a), int(b), last)
            cols.append(self._lse(x[0, steps.start : steps.stop], sign) if steps else ca.DM(fill))
        return ca.horzcat(*cols)

    def _symbolic_window(self, x: Any, a: Any, b: Any, sign: float, fill: float) -> Any:
        """Window with symbolic bounds: every s >= t enters, masked by a <= s - t <= b.

        Masked entries become the stand-in ``fill``; their exp underflows to exactly 0,
        so for integer-valued bounds the value equals the int-bound window's.
        """
        last = x.shape[1] - 1
        cols = []
        for t in range(last + 1):
            row = []
            for s in range(t, last + 1):
                inside = ca.logic_and(s - t >= a, s - t <= b)
                row.append(ca.if_else(inside, x[0, s], fill))
            cols.append(self._lse(ca.horzcat(*row), sign))
        return ca.horzcat(*cols)

    def keep_rows(self, x: Any, keep: Any, fill: float) -> Any:
        if _is_symbolic(keep):
            return ca.if_else(keep, x, self.const(x, fill))
        return x if bool(keep) else self.const(x, fill)

    def until(self, p: Any, q: Any, a: Any, b: Any, length: int) -> Any:
        return until_recursion(p, q, a, b, self, length)

    def length(self, states: Any) -> int:
        return states.shape[0]

    def component(self, states: Any, index: int) -> Any:
        return states[:, index].T


def robustness(phi: Formula, states: Any, regions: Mapping[str, Any] | None, beta: float, t: int = 0) -> Any:
    """Smooth robustness expression: states (T+1, n) CasADi matrix (or array) -> scalar."""
    regs = regions_for(phi, regions)
    if isinstance(states, np.ndarray):
        states = ca.DM(states)
    if states.shape[1] < max_state_index(phi) + 1:
        raise ValueError(f"the formula reads state component {max_state_index(phi)} but states have {states.shape[1]} column(s)")
    check_step(t, states.shape[0])
    return evaluate_tree(phi, states, SmoothCasadi(beta), regs)[0, t]
