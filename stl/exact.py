"""Exact robustness with numpy (max/min, true infinities)."""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np

from stl.measures import max_state_index
from stl.regions import check_regions, regions_for
from stl.semantics import (
    Plan, compile_plan, evaluate_plan, evaluate_tree, until_recursion, window_recursion, window_steps,
)
from stl.syntax import Formula


class ExactNumpy:
    """Exact semantics on numpy signals of shape (rows, L)."""

    neg_inf = -np.inf
    pos_inf = np.inf

    # ---- signal algebra ----
    def const(self, like: np.ndarray, value: float) -> np.ndarray:
        return np.full(np.shape(like), value, dtype=np.float64)

    def neg(self, x: np.ndarray) -> np.ndarray:
        return -x

    def max2(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return np.maximum(x, y)

    def min2(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return np.minimum(x, y)

    def norm2(self, dx: np.ndarray, dy: np.ndarray) -> np.ndarray:
        return np.hypot(dx, dy)

    def window(self, x: np.ndarray, a: Any, b: Any, mode: str) -> np.ndarray:
        if mode not in ("max", "min"):
            raise ValueError(f"unknown window mode {mode!r}")
        length = x.shape[-1]
        fill = -np.inf if mode == "max" else np.inf
        if np.ndim(a) == 0:
            # shared bounds: s in window_steps(t, a, b, L - 1), a sparse table over the window's width
            # (log2 of it reductions, not one per step; exact: max and min do not round)
            steps = window_steps(0, int(a), int(b), length - 1)
            width = len(steps)
            if width == 0:
                return np.full(x.shape, fill)
            reduce = np.maximum if mode == "max" else np.minimum
            # y[t] = x[t + a], padded with the fill past the end, so y[t .. t + width - 1] exists for t < L
            y = np.concatenate([x[..., steps.start:], np.full(x.shape[:-1] + (steps.stop - 1,), fill)], axis=-1)
            p = 1
            while 2 * p <= width:  # now y[t] = reduce of the old y over [t, t + 2p)
                y = reduce(y[..., :-p], y[..., p:])
                p *= 2
            return reduce(y[..., :length], y[..., width - p:width - p + length])
        # per-row bounds: the recursion over the offset, O(max b) reductions on (rows, L)
        return window_recursion(x, np.asarray(a), np.asarray(b), mode, self, length)

    def keep_rows(self, x: np.ndarray, keep: Any, fill: float) -> np.ndarray:
        if np.ndim(keep) == 0:
            return x if keep else self.const(x, fill)
        return np.where(np.asarray(keep)[:, None], x, fill)

    def until(self, p: np.ndarray, q: np.ndarray, a: Any, b: Any, length: int) -> np.ndarray:
        return until_recursion(p, q, a, b, self, length)

    # ---- tree driver ----
    def length(self, states: np.ndarray) -> int:
        return states.shape[-2]

    def component(self, states: np.ndarray, index: int) -> np.ndarray:
        return states[..., index]

    # ---- plan driver ----
    def index(self, arr: np.ndarray, like: Any) -> np.ndarray:
        return arr

    def values(self, arr: np.ndarray, like: Any) -> np.ndarray:
        return arr

    def take(self, x: np.ndarray, idx: np.ndarray) -> np.ndarray:
        return x[idx]

    def cat(self, xs: Sequence[np.ndarray]) -> np.ndarray:
        return np.concatenate(xs, axis=0)

    def gather_components(self, states: np.ndarray, traj: np.ndarray, index: np.ndarray) -> np.ndarray:
        return states[traj[:, None], :, index]


EXACT = ExactNumpy()


def check_states(states: Any, min_width: int, what: str = "states") -> np.ndarray:
    """Validate a trajectory array (T+1, n) or (B, T+1, n); returns float64 (B, T+1, n) view."""
    try:
        arr = np.asarray(states, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be a numeric array of shape (T+1, n) or (B, T+1, n)") from None
    if arr.ndim not in (2, 3):
        raise ValueError(f"{what} must have shape (T+1, n) or (B, T+1, n), got shape {arr.shape}")
    if arr.shape[-2] < 1:
        raise ValueError(f"{what} have no time steps")
    if arr.shape[-1] < 1:
        raise ValueError(f"{what} have no columns (state components)")
    if arr.shape[-1] < min_width:
        raise ValueError(
            f"the formula reads state component {min_width - 1} but {what} have only {arr.shape[-1]} column(s)"
        )
    if not np.isfinite(arr).all():
        bad = "NaN" if np.isnan(arr).any() else "infinite values"
        raise ValueError(f"{what} contain {bad}")
    return arr


def check_step(t: object, length: int) -> None:
    """``t`` must be an integer step of a trajectory with ``length`` steps."""
    if not isinstance(t, (int, np.integer)) or isinstance(t, bool) or not 0 <= t < length:
        raise ValueError(f"t must be an integer step in [0, {length - 1}], got {t!r}")


def robustness_signal(phi: Formula, states: Any, regions: Mapping[str, Any] | None = None) -> np.ndarray:
    """Exact robustness at every step: states (T+1, n) -> (T+1,), (B, T+1, n) -> (B, T+1)."""
    if not isinstance(phi, Formula):
        raise ValueError(f"expected an stl.Formula, got {type(phi).__name__}")
    regs = regions_for(phi, regions)
    arr = check_states(states, max_state_index(phi) + 1)
    return evaluate_tree(phi, arr, EXACT, regs)


def robustness(phi: Formula, states: Any, regions: Mapping[str, Any] | None = None, t: int = 0) -> float | np.ndarray:
    """Exact robustness at step ``t``: states (T+1, n) -> float, (B, T+1, n) -> (B,)."""
    sig = robustness_signal(phi, states, regions)
    check_step(t, sig.shape[-1])
    out = sig[..., t]
    return float(out) if np.ndim(out) == 0 else out


def robustness_batch(
    formulas: Sequence[Formula] | Plan,
    states: Any,
    regions: Sequence[Mapping[str, Any]] | Mapping[str, Any] | None = None,
    t: int = 0,
) -> np.ndarray:
    """Exact robustness of many different formulas, formula j on trajectory j: (m, T+1, n) -> (m,)."""
    if isinstance(formulas, Plan):
        plan = formulas
    else:
        if isinstance(regions, Mapping) or regions is None:
            regs: Any = check_regions(regions)
        else:
            regs = [check_regions(r) for r in regions]
        plan = compile_plan(formulas, regs)
    arr = check_states(states, plan.max_index + 1)
    if arr.ndim != 3 or arr.shape[0] != len(plan.roots):
        raise ValueError(f"states must have shape ({len(plan.roots)}, T+1, n), got {arr.shape}")
    check_step(t, arr.shape[1])
    return evaluate_plan(plan, arr, EXACT)[:, t]
