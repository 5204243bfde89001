"""First guesses that steer a linear system towards the regions a formula names (long horizons).

Only for certify-mode starts on horizons above ``NLPConfig.long_horizon`` (:mod:`oracle.nlp`): the
middle of the control bounds (zero for a symmetric box) leaves a linear system at its start, far
from every goal, and IPOPT then spends most of a call climbing out of that plateau. The candidates
are dead-beat steers (each step the clipped least-squares control towards a waypoint's centre, then
held there): to each goal region, to each ordered pair of goals with a few hold times at the
first, and (few goals) to each ordered triple. The one whose numpy rollout has the best exact robustness is the guess; it is judged like any
other guess (a witness only when its exact robustness is > 0 within the state bounds).
"""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np

import stl
from control.problem import ControlProblem
from control.systems import LinearSystem, rollout
from stl.shapes import Region, region_centre
from stl.syntax import Formula, InRegion, Not

#: a pair's hold times at its first goal, as fractions of T
HOLDS = (0.0, 0.125, 0.25)
#: ordered triples of goals are tried for formulas with at most this many goals
MAX_TRIPLE_GOALS = 4


def goal_names(phi: Formula) -> list[str]:
    """The region names that occur somewhere not directly negated (obstacles are only ever ``!in``)."""
    total: dict[str, int] = {}
    negated: dict[str, int] = {}
    for node in phi.walk():
        if isinstance(node, InRegion):
            total[node.name] = total.get(node.name, 0) + 1
        elif isinstance(node, Not) and isinstance(node.arg, InRegion):
            negated[node.arg.name] = negated.get(node.arg.name, 0) + 1
    return [k for k, c in total.items() if c > negated.get(k, 0)]


def steer(system: LinearSystem, T: int, waypoints: Sequence[tuple[np.ndarray, int]]) -> np.ndarray:
    """(T, m) controls: at step k the clipped least-squares control that puts the position (components
    0, 1) on the first waypoint whose step is > k (the last one after them all)."""
    A, B = np.asarray(system.A, dtype=float), np.asarray(system.B, dtype=float)
    lo, hi = np.asarray(system.u_min, dtype=float), np.asarray(system.u_max, dtype=float)
    pinv = np.linalg.pinv(B[:2])
    x = np.asarray(system.x0, dtype=float)
    u = np.zeros((T, system.control_dim))
    for k in range(T):
        target = next((w for w, until in waypoints if until > k), waypoints[-1][0])
        u[k] = np.clip(pinv @ (target - (A @ x)[:2]), lo, hi)
        x = A @ x + B @ u[k]
    return u


def candidates(phi: Formula, regions: Mapping[str, Region], system: LinearSystem, T: int) -> list[np.ndarray]:
    """The steers to each goal, to each ordered pair of goals (every hold of :data:`HOLDS`) and, with at
    most :data:`MAX_TRIPLE_GOALS` goals, to each ordered triple (the second left by 2T/3)."""
    centres = {k: np.asarray(region_centre(regions[k]), dtype=float) for k in goal_names(phi)}
    out = [steer(system, T, [(c, T)]) for c in centres.values()]
    for a, ca in centres.items():
        for b, cb in centres.items():
            if a == b:
                continue
            reach = _steps_to(system, ca, T)
            for hold in HOLDS:
                out.append(steer(system, T, [(ca, reach + int(hold * T)), (cb, T)]))
    if len(centres) <= MAX_TRIPLE_GOALS:  # ordered triples, no holds (an until's K, then D and G)
        out += [steer(system, T, [(centres[a], _steps_to(system, centres[a], T)), (centres[b], 2 * T // 3),
                                  (centres[c], T)])
                for a in centres for b in centres for c in centres if len({a, b, c}) == 3]
    return out


def steered_guess(phi: Formula, regions: Mapping[str, Region], problem: ControlProblem) -> np.ndarray | None:
    """The best candidate by exact robustness (state-bound violations last), None without goals or
    for a system that is not a :class:`LinearSystem` with at least two state components."""
    system = problem.system
    if not isinstance(system, LinearSystem) or system.state_dim < 2:
        return None
    best, best_key = None, None
    for u in candidates(phi, regions, system, problem.T):
        states = rollout(system, u)
        key = (problem.admits(states), float(stl.robustness(phi, states, regions)))
        if best_key is None or key > best_key:
            best, best_key = u, key
    return best


def _steps_to(system: LinearSystem, centre: np.ndarray, T: int) -> int:
    """The steps the steer from x_0 takes to come within 1e-6 of ``centre`` (at most T)."""
    A, B = np.asarray(system.A, dtype=float), np.asarray(system.B, dtype=float)
    lo, hi = np.asarray(system.u_min, dtype=float), np.asarray(system.u_max, dtype=float)
    pinv = np.linalg.pinv(B[:2])
    x = np.asarray(system.x0, dtype=float)
    for k in range(T):
        if np.linalg.norm(x[:2] - centre) <= 1e-6:
            return k
        x = A @ x + B @ np.clip(pinv @ (centre - (A @ x)[:2]), lo, hi)
    return T
