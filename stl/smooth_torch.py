"""Smooth robustness in torch: log-sum-exp with temperature ``beta``, batched, differentiable.

``max ~ (1/beta) log sum exp(beta a_i)``, ``min ~ -(1/beta) log sum exp(-beta a_i)``.
Infinities are replaced by ``+-big`` (finite), so gradients never see NaN; an empty
window gives exactly ``-big`` (F, U) or ``+big`` (G). The log-sum-exp max over-estimates
the true max by up to ``ln(n)/beta``: judge satisfaction with :func:`stl.robustness`.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Mapping, Sequence

import numpy as np
import torch

from stl.exact import check_step
from stl.measures import max_state_index
from stl.regions import check_regions, regions_for
from stl.semantics import Plan, compile_plan, evaluate_plan, evaluate_tree
from stl.syntax import Formula
from stl.until_torch import smooth_until
from stl.window_torch import smooth_window

#: Stand-in for infinity inside log-sum-exp and torch.where.
BIG = 1e6


class SmoothTorch:
    """Smooth semantics on torch signals (rows, L); ``a``/``b`` ints or (rows,) long tensors."""

    def __init__(self, beta: float, big: float = BIG) -> None:
        if not beta > 0:
            raise ValueError(f"beta must be positive, got {beta!r}")
        self.beta = float(beta)
        self.neg_inf = -float(big)
        self.pos_inf = float(big)

    def _clip(self, value: float) -> float:
        return min(max(value, self.neg_inf), self.pos_inf)

    # ---- signal algebra ----
    def const(self, like: torch.Tensor, value: float) -> torch.Tensor:
        return torch.full_like(like, self._clip(value))

    def neg(self, x: torch.Tensor) -> torch.Tensor:
        return -x

    def max2(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        out = torch.logaddexp(self.beta * x, self.beta * y) / self.beta
        # -big is the identity: max2(-big, -big) is exactly -big, not -big + ln(2)/beta
        return torch.where(torch.maximum(x, y) <= self.neg_inf, self.neg_inf, out)

    def min2(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        return -self.max2(-x, -y)

    def norm2(self, dx: torch.Tensor, dy: torch.Tensor) -> torch.Tensor:
        """``sqrt(dx^2 + dy^2)``, exact in value; at 0 its gradient is 0 (a subgradient), not NaN:
        the square root reads 1 there and its result is masked out."""
        sq = dx * dx + dy * dy
        positive = sq > 0
        return torch.where(positive, torch.sqrt(torch.where(positive, sq, torch.ones_like(sq))), torch.zeros_like(sq))

    def window(self, x: torch.Tensor, a: Any, b: Any, mode: str) -> torch.Tensor:
        """:func:`stl.semantics.window_recursion`, fused (:mod:`stl.window_torch`): (rows, L) or (L,)."""
        if mode not in ("max", "min"):
            raise ValueError(f"unknown window mode {mode!r}")
        fill = self.neg_inf if mode == "max" else self.pos_inf
        if isinstance(a, int) and a == b:  # one step: x(t + a), past T (and beyond the stand-in) the stand-in
            shifted = torch.nn.functional.pad(x[..., a:], (0, min(a, x.shape[-1])), value=fill) if a else x
            return shifted.clamp_min(fill) if mode == "max" else shifted.clamp_max(fill)
        if x.ndim == 1:
            return self.window(x[None], a, b, mode)[0]
        return smooth_window(x, a, b, mode, self.beta, self.pos_inf)

    def until(self, p: torch.Tensor, q: torch.Tensor, a: Any, b: Any, length: int) -> torch.Tensor:
        """:func:`stl.semantics.until_recursion`, fused (:mod:`stl.until_torch`): (rows, L) or (L,)."""
        if p.ndim == 1:
            return self.until(p[None], q[None], a, b, length)[0]
        return smooth_until(p, q, a, b, self.beta, self.pos_inf)

    def keep_rows(self, x: torch.Tensor, keep: Any, fill: float) -> torch.Tensor:
        if isinstance(keep, bool):
            return x if keep else self.const(x, fill)
        return torch.where(keep[:, None], x, fill)

    # ---- tree driver ----
    def length(self, states: torch.Tensor) -> int:
        return states.shape[-2]

    def component(self, states: torch.Tensor, index: int) -> torch.Tensor:
        return states[..., index]

    # ---- plan driver ----
    def index(self, arr: Any, like: torch.Tensor) -> torch.Tensor:
        if isinstance(arr, torch.Tensor):
            return arr
        return torch.as_tensor(arr, device=like.device)

    def values(self, arr: Any, like: torch.Tensor) -> torch.Tensor:
        if isinstance(arr, torch.Tensor):
            return arr
        return torch.as_tensor(arr, dtype=like.dtype, device=like.device)

    def take(self, x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
        return x.index_select(0, idx)

    def cat(self, xs: Sequence[torch.Tensor]) -> torch.Tensor:
        return torch.cat(list(xs), dim=0)

    def gather_components(self, states: torch.Tensor, traj: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
        return states[traj[:, None], :, index]


def plan_to_torch(plan: Plan, device: torch.device | str = "cpu", dtype: torch.dtype = torch.float32) -> Plan:
    """Move a plan's index arrays to ``device`` once, for repeated evaluation."""
    dev = torch.device(device)

    def conv(v: Any) -> Any:
        if isinstance(v, np.ndarray):
            return torch.as_tensor(v, dtype=dtype if v.dtype.kind == "f" else None, device=dev)
        return v

    groups = tuple(dataclasses.replace(g, **{f.name: conv(getattr(g, f.name)) for f in dataclasses.fields(g)}) for g in plan.groups)
    return Plan(groups, conv(plan.roots), plan.max_index)


def plan_robustness(plan: Plan, states: torch.Tensor, beta: float) -> torch.Tensor:
    """Smooth robustness at t = 0 of a plan already on the device (:func:`plan_to_torch`):
    states (m, T+1, n) -> (m,). No checks: the kernel :func:`robustness_batch` runs after its
    checks, for callers that compile it (``torch.compile``)."""
    return evaluate_plan(plan, states, SmoothTorch(beta))[:, 0]


def _check_tensor(states: torch.Tensor, width: int) -> None:
    if not isinstance(states, torch.Tensor):
        raise ValueError(f"states must be a torch tensor, got {type(states).__name__}")
    if states.ndim not in (2, 3) or not states.is_floating_point():
        raise ValueError(f"states must be a float tensor (T+1, n) or (B, T+1, n), got {tuple(states.shape)} {states.dtype}")
    if states.shape[-1] < 1 or states.shape[-2] < 1:
        raise ValueError(f"states must have at least one time step and one column, got {tuple(states.shape)}")
    if states.shape[-1] < width:
        raise ValueError(f"the formula reads state component {width - 1} but states have only {states.shape[-1]} column(s)")


def robustness(
    phi: Formula, states: torch.Tensor, regions: Mapping[str, Any] | None, beta: float, t: int = 0
) -> torch.Tensor:
    """Smooth robustness of one formula: states (T+1, n) -> scalar, (B, T+1, n) -> (B,)."""
    regs = regions_for(phi, regions)
    _check_tensor(states, max_state_index(phi) + 1)
    check_step(t, states.shape[-2])
    return evaluate_tree(phi, states, SmoothTorch(beta), regs)[..., t]


def robustness_batch(
    formulas: Sequence[Formula] | Plan,
    states: torch.Tensor,
    regions: Sequence[Mapping[str, Any]] | Mapping[str, Any] | None = None,
    beta: float = 10.0,
    t: int = 0,
) -> torch.Tensor:
    """Smooth robustness of many different formulas at once, formula j on trajectory j.

    states (m, T+1, n) -> (m,). Pass a :class:`Plan` (see :func:`plan_to_torch`) to
    skip compiling when the same formulas are evaluated repeatedly.
    """
    if isinstance(formulas, Plan):
        plan = formulas
    else:
        if isinstance(regions, Mapping) or regions is None:
            regs: Any = check_regions(regions)
        else:
            regs = [check_regions(r) for r in regions]
        plan = compile_plan(formulas, regs)
    _check_tensor(states, plan.max_index + 1)
    if states.ndim != 3 or states.shape[0] != len(plan.roots):
        raise ValueError(f"states must have shape ({len(plan.roots)}, T+1, n), got {tuple(states.shape)}")
    check_step(t, states.shape[1])
    return evaluate_plan(plan, states, SmoothTorch(beta))[:, t]
