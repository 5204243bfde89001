"""The per-system relaxations of the MILP (:mod:`oracle.relaxation`): how each kind of system enters it.

The unicycle's relaxation keeps what is linear about it and drops the rest (positions step within
the regular ``N``-gon circumscribing the disk of radius ``v_max * dt``, headings step by at most
``omega_max * dt``; the soundness argument is :mod:`oracle.relaxation`'s docstring). A system whose
``linear_dynamics()`` gives ``(A, B)`` needs no entry in :data:`RELAXATIONS`: it is encoded exactly
(:data:`LINEAR`).

The Dubins car's relaxation is the same polygon with the speed bounds of each step: the speed
``v_t`` lies in ``[lo_t, hi_t]``, ``lo_0 = hi_0 = v_0`` and ``lo_{t+1} = clip(lo_t - a_max dt)``,
``hi_{t+1} = clip(hi_t + a_max dt)`` (the clip to ``[v_min, v_max]`` is monotone), so the step
``v_t dt [cos, sin](theta_t)`` has length ``<= r_t = max(|lo_t|, |hi_t|) dt`` and lies in the
``N``-gon circumscribing that disk; ``|v_{t+1} - v_t| <= a_max dt`` from ``t = 1`` on (``v_t`` is in
``[v_min, v_max]`` there, a fixed point of the 1-Lipschitz clip; ``v_0`` may lie outside it);
headings are wrapped, so ``theta_t`` for ``t >= 1`` only lies in ``[-pi, pi]``, with no step
constraint. Every Dubins trajectory is a trajectory of this program.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from control.problem import ControlProblem
from control.systems import Dubins, Unicycle
from oracle.milp import Model


def _relaxed_bounds(system: Unicycle, T: int, polygon_sides: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-step state bounds (T+1, 3) implied by the relaxed unicycle dynamics (the big-M source)."""
    r = system.v_max * system.dt
    circum = r / math.cos(math.pi / polygon_sides)
    steps = np.arange(T + 1, dtype=np.float64)
    x0 = np.asarray(system.x0, dtype=np.float64)
    reach = np.stack([steps * circum, steps * circum, steps * system.omega_max * system.dt], axis=1)
    return x0[None, :] - reach, x0[None, :] + reach


def _normals(polygon_sides: int) -> np.ndarray:
    """(N, 2) the unit normals of the regular N-gon."""
    angles = 2 * math.pi * np.arange(polygon_sides) / polygon_sides
    return np.stack([np.cos(angles), np.sin(angles)], axis=1)


def _add_polygon_step(model: Model, now: np.ndarray, then: np.ndarray, r: float, normals: np.ndarray) -> None:
    """The position step from state vars ``now`` to ``then`` (components 0, 1) in the regular
    N-gon circumscribing the disk of radius ``r`` (``n_k . d <= r`` for its unit normals (N, 2))."""
    (x, y), (x1, y1) = (int(v) for v in now[:2]), (int(v) for v in then[:2])
    for cx, cy in normals:
        model.rows.append(({x1: cx, x: -cx, y1: cy, y: -cy}, r, False))


def _add_bounded_step(model: Model, now: int, then: int, w: float) -> None:
    """``|then - now| <= w`` for two var ids."""
    model.rows.append(({then: 1.0, now: -1.0}, w, False))
    model.rows.append(({then: -1.0, now: 1.0}, w, False))


def _add_dynamics(model: Model, svars: np.ndarray, system: Unicycle, polygon_sides: int) -> None:
    """The unicycle's relaxed steps: the position step in the N-gon, the heading step bounded."""
    r = system.v_max * system.dt
    w = system.omega_max * system.dt
    normals = _normals(polygon_sides)
    for t in range(svars.shape[0] - 1):
        _add_polygon_step(model, svars[t], svars[t + 1], r, normals)
        _add_bounded_step(model, int(svars[t, 2]), int(svars[t + 1, 2]), w)


def _dubins_speeds(system: Dubins, T: int) -> tuple[np.ndarray, np.ndarray]:
    """(T+1,) each step's speed interval: from v_0, widened by a_max dt a step, clipped."""
    lo, hi = [float(system.x0[3])], [float(system.x0[3])]
    dv = system.a_max * system.dt
    for _ in range(T):
        lo.append(min(max(lo[-1] - dv, system.v_min), system.v_max))
        hi.append(min(max(hi[-1] + dv, system.v_min), system.v_max))
    return np.asarray(lo), np.asarray(hi)


def _dubins_bounds(system: Dubins, T: int, polygon_sides: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-step state bounds (T+1, 4) implied by the relaxed Dubins steps (the big-M source)."""
    v_lo, v_hi = _dubins_speeds(system, T)
    circum = np.maximum(np.abs(v_lo), np.abs(v_hi))[:-1] * system.dt / math.cos(math.pi / polygon_sides)
    reach = np.concatenate([[0.0], np.cumsum(circum)])
    x0 = np.asarray(system.x0, dtype=np.float64)
    lo = np.stack([x0[0] - reach, x0[1] - reach, np.full(T + 1, -math.pi), v_lo], axis=1)
    hi = np.stack([x0[0] + reach, x0[1] + reach, np.full(T + 1, math.pi), v_hi], axis=1)
    lo[0, 2] = hi[0, 2] = x0[2]  # the start's heading as given; wrapped from the first step on
    return lo, hi


def _add_dubins_dynamics(model: Model, svars: np.ndarray, system: Dubins, polygon_sides: int) -> None:
    """The Dubins car's relaxed steps: each position step in its speed's N-gon, the speed step
    bounded from step 1 on (the heading is free within [-pi, pi])."""
    v_lo, v_hi = _dubins_speeds(system, svars.shape[0] - 1)
    normals = _normals(polygon_sides)
    for t in range(svars.shape[0] - 1):
        r = float(max(abs(v_lo[t]), abs(v_hi[t])) * system.dt)
        _add_polygon_step(model, svars[t], svars[t + 1], r, normals)
        if t >= 1:
            _add_bounded_step(model, int(svars[t, 3]), int(svars[t + 1, 3]), system.a_max * system.dt)


def _linear_bounds(problem: ControlProblem, polygon_sides: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-step state bounds (T+1, n) of a linear system: interval arithmetic through
    ``x' = A x + B u`` from ``x_0`` with ``u`` in its box, cut by the state bounds at every step
    (so they are implied by the constraints and cut off no admissible trajectory)."""
    a, b = (np.asarray(m, dtype=np.float64) for m in problem.system.linear_dynamics())
    u_lo, u_hi = (np.asarray(v, dtype=np.float64) for v in (problem.system.u_min, problem.system.u_max))
    x_lo, x_hi = problem.state_bounds()
    a_pos, a_neg, b_pos, b_neg = np.maximum(a, 0), np.minimum(a, 0), np.maximum(b, 0), np.minimum(b, 0)
    lo = [np.asarray(problem.system.x0, dtype=np.float64)]
    hi = [lo[0].copy()]
    with np.errstate(over="ignore", invalid="ignore"):
        for _ in range(problem.T):
            nlo = a_pos @ lo[-1] + a_neg @ hi[-1] + b_pos @ u_lo + b_neg @ u_hi
            nhi = a_pos @ hi[-1] + a_neg @ lo[-1] + b_pos @ u_hi + b_neg @ u_lo
            lo.append(np.maximum(nlo, x_lo))
            hi.append(np.minimum(nhi, x_hi))
    return np.stack(lo), np.stack(hi)


def _add_linear_dynamics(model: Model, svars: np.ndarray, system: Any, polygon_sides: int) -> np.ndarray:
    """``x_{t+1} = A x_t + B u_t`` as equalities, with bounded control variables: (T, m) their ids."""
    a, b = system.linear_dynamics()
    uvars = np.array([[model.var(float(lo), float(hi)) for lo, hi in zip(system.u_min, system.u_max)]
                      for _ in range(svars.shape[0] - 1)], dtype=np.int64).reshape(svars.shape[0] - 1, -1)
    for t in range(svars.shape[0] - 1):
        for i in range(svars.shape[1]):
            coeffs = {int(svars[t + 1, i]): 1.0}
            for j, c in enumerate(a[i]):
                if c != 0:
                    coeffs[int(svars[t, j])] = coeffs.get(int(svars[t, j]), 0.0) - float(c)
            for k, c in enumerate(b[i]):
                if c != 0:
                    coeffs[int(uvars[t, k])] = -float(c)
            model.rows.append((coeffs, 0.0, True))
    return uvars


@dataclass(frozen=True)
class SystemRelaxation:
    """How one kind of system enters the program: a sound relaxation of its steps, or (``exact``)
    the steps themselves."""

    exact: bool
    bounds: Callable[[ControlProblem, int], tuple[np.ndarray, np.ndarray]]
    """(problem, polygon_sides) -> per-step state bounds (T+1, n) implied by the steps (big-M)"""
    add_steps: Callable[[Model, np.ndarray, Any, int], np.ndarray | None]
    """(model, state var ids (T+1, n), system, polygon_sides) -> writes the step constraints;
    the control var ids (T, m), or None when the program has no controls"""


#: The relaxation of each system that is not linear, by class; linear systems need no entry.
RELAXATIONS: dict[type, SystemRelaxation] = {
    Unicycle: SystemRelaxation(False, lambda p, sides: _relaxed_bounds(p.system, p.T, sides), _add_dynamics),
    Dubins: SystemRelaxation(False, lambda p, sides: _dubins_bounds(p.system, p.T, sides), _add_dubins_dynamics),
}
LINEAR = SystemRelaxation(True, _linear_bounds, _add_linear_dynamics)


def relaxation_for(system: Any) -> SystemRelaxation:
    """The system's entry in :data:`RELAXATIONS`, the exact linear encoding, or ValueError."""
    entry = RELAXATIONS.get(type(system))
    if entry is not None:
        return entry
    if getattr(system, "linear_dynamics", lambda: None)() is not None:
        return LINEAR
    raise ValueError(f"no MILP relaxation for the system {type(system).__name__}: register one in "
                     f"oracle.relaxations.RELAXATIONS, or give it linear_dynamics()")
