"""First guesses that steer a system towards the regions a formula names (long horizons).

Only for certify-mode starts on horizons above ``NLPConfig.long_horizon`` (:mod:`oracle.nlp`): the
middle of the control bounds (zero for a symmetric box) leaves a linear system at its start, far
from every goal, and IPOPT then spends most of a call climbing out of that plateau. The candidates
are steers towards waypoints, each held once reached: to each goal region, to each ordered pair of
goals with a few hold times at the first, and (few goals) to each ordered triple. Each step's
control is, for a linear system, the clipped least-squares control that puts the position on the
waypoint (dead-beat); for any other system with ``steer`` and ``steer_gain`` (the Dubins car, the
unicycle: :mod:`control.systems`), ``u_max * gain * steer(x, waypoint)`` clipped to the bounds
(turn to face it, the speed that covers its distance in a step). The one whose numpy rollout has
the best exact robustness is the guess; it is judged like any other guess (a witness only when its
exact robustness is > 0 within the state bounds).
"""

from __future__ import annotations

import math
from typing import Any, Callable, Mapping, Sequence

import numpy as np

import stl
from control.problem import ControlProblem
from control.systems import NUMPY, Dubins, LinearSystem, rollout
from stl.shapes import Region, region_centre, region_inradius
from stl.syntax import Formula, InRegion, Not

#: a pair's hold times at its first goal, as fractions of T
HOLDS = (0.0, 0.125, 0.25)
#: ordered triples of goals are tried for formulas with at most this many goals
MAX_TRIPLE_GOALS = 4
#: a steer has reached a goal within this distance of its centre: a linear system's dead-beat steer
#: lands on it (1e-6); any other within this share of the region's inradius (a car circles a point)
LINEAR_REACH, REACH_SHARE = 1e-6, 0.5

Controller = Callable[[np.ndarray, np.ndarray], np.ndarray]
Stepper = Callable[[np.ndarray, np.ndarray], np.ndarray]


def controller(system: Any) -> tuple[Controller, Stepper] | None:
    """(u(x, target), x'(x, u)) of the steer for ``system`` (numpy, float64), or None for a system
    it does not know how to steer (fewer than two state components, or no ``steer``)."""
    lo, hi = np.asarray(system.u_min, dtype=float), np.asarray(system.u_max, dtype=float)
    if isinstance(system, LinearSystem):
        if system.state_dim < 2:
            return None
        A, B = np.asarray(system.A, dtype=float), np.asarray(system.B, dtype=float)
        pinv = np.linalg.pinv(B[:2])
        return (lambda x, target: np.clip(pinv @ (target - (A @ x)[:2]), lo, hi)), (lambda x, u: A @ x + B @ u)
    if isinstance(system, Dubins):  # its steer covers the distance in a step: brake so as to stop there
        h, a_max = system.dt, system.a_max

        def brake(x: np.ndarray, target: np.ndarray) -> np.ndarray:
            error, _ = system.steer(tuple(x), tuple(target), NUMPY)
            along = float(np.hypot(target[0] - x[0], target[1] - x[1])) * max(math.cos(error), 0.0)
            v_goal = min(along / h, math.sqrt(2.0 * a_max * along))
            return np.clip(np.array([error / h, (v_goal - x[3]) / h]), lo, hi)

        return brake, (lambda x, u: np.asarray(system.step(tuple(x), tuple(u), NUMPY), dtype=float))
    if not (hasattr(system, "steer") and hasattr(system, "steer_gain")):
        return None
    gain = np.asarray(system.steer_gain, dtype=float) * hi

    def ctrl(x: np.ndarray, target: np.ndarray) -> np.ndarray:
        return np.clip(gain * np.asarray(system.steer(tuple(x), tuple(target), NUMPY), dtype=float), lo, hi)

    return ctrl, (lambda x, u: np.asarray(system.step(tuple(x), tuple(u), NUMPY), dtype=float))


def goal_names(phi: Formula) -> list[str]:
    """The region names that occur somewhere not directly negated (obstacles are only ever ``!in``), in
    the order of those occurrences (an until's key before the door it opens: ``!in(D) U in(K)``)."""
    negated: dict[str, int] = {}  # a ``!in(name)`` just seen: its region comes next in the walk
    out: list[str] = []
    for node in phi.walk():
        if isinstance(node, Not) and isinstance(node.arg, InRegion):
            negated[node.arg.name] = negated.get(node.arg.name, 0) + 1
        elif isinstance(node, InRegion):
            if negated.get(node.name, 0) > 0:
                negated[node.name] -= 1
            elif node.name not in out:
                out.append(node.name)
    return out


def steer(system: Any, T: int, waypoints: Sequence[tuple[np.ndarray, int]]) -> np.ndarray:
    """(T, m) controls: at step k the steer towards the first waypoint whose step is > k (the last one
    after them all)."""
    ctrl, step = controller(system)  # type: ignore[misc]
    x = np.asarray(system.x0, dtype=float)
    u = np.zeros((T, system.control_dim))
    for k in range(T):
        target = next((w for w, until in waypoints if until > k), waypoints[-1][0])
        u[k] = ctrl(x, target)
        x = step(x, u[k])
    return u


def chase(system: Any, T: int, goals: Sequence[tuple[np.ndarray, float]], hold: int) -> np.ndarray:
    """(T, m) controls: steer to each goal's centre in turn, on to the next ``hold`` steps after coming
    within its distance (``goals``: (centre, distance) pairs), the last one held to T."""
    ctrl, step = controller(system)  # type: ignore[misc]
    x = np.asarray(system.x0, dtype=float)
    u = np.zeros((T, system.control_dim))
    i, left = 0, None  # left: the step at which to move on from goal i
    for k in range(T):
        if left is None and np.linalg.norm(x[:2] - goals[i][0]) <= goals[i][1]:
            left = k + hold
        if left is not None and k >= left and i + 1 < len(goals):
            i, left = i + 1, None
        u[k] = ctrl(x, goals[i][0])
        x = step(x, u[k])
    return u


def candidates(phi: Formula, regions: Mapping[str, Region], system: Any, T: int) -> list[np.ndarray]:
    """The steers to each goal, to each ordered pair of goals (every hold of :data:`HOLDS`), with more
    than two goals the chase through all of them in the formula's order (every hold), and with at
    most :data:`MAX_TRIPLE_GOALS` goals each ordered triple (the second left by 2T/3)."""
    centres = {k: np.asarray(region_centre(regions[k]), dtype=float) for k in goal_names(phi)}
    linear = isinstance(system, LinearSystem)
    near = {k: LINEAR_REACH if linear else REACH_SHARE * region_inradius(regions[k]) for k in centres}
    out = [steer(system, T, [(c, T)]) for c in centres.values()]
    for a, ca in centres.items():
        for b, cb in centres.items():
            if a == b:
                continue
            reach = _steps_to(system, ca, T, near[a])
            for hold in HOLDS:
                out.append(steer(system, T, [(ca, reach + int(hold * T)), (cb, T)]))
    names = list(centres)
    if len(names) > 2:  # every goal in the order the formula names them, each left once reached (+ a hold)
        out += [chase(system, T, [(centres[k], near[k]) for k in names], int(hold * T)) for hold in HOLDS]
    if len(centres) <= MAX_TRIPLE_GOALS:  # ordered triples, no holds (an until's K, then D and G)
        out += [steer(system, T, [(centres[a], _steps_to(system, centres[a], T, near[a])), (centres[b], 2 * T // 3),
                                  (centres[c], T)])
                for a in centres for b in centres for c in centres if len({a, b, c}) == 3]
    return out


def steered_guess(phi: Formula, regions: Mapping[str, Region], problem: ControlProblem) -> np.ndarray | None:
    """The best candidate by exact robustness (state-bound violations last), None without goals or
    for a system :func:`controller` cannot steer."""
    system = problem.system
    if controller(system) is None:
        return None
    best, best_key = None, None
    for u in candidates(phi, regions, system, problem.T):
        states = rollout(system, u)
        key = (problem.admits(states), float(stl.robustness(phi, states, regions)))
        if best_key is None or key > best_key:
            best, best_key = u, key
    return best


def _steps_to(system: Any, centre: np.ndarray, T: int, near: float) -> int:
    """The steps the steer from x_0 takes to come within ``near`` of ``centre`` (at most T)."""
    ctrl, step = controller(system)  # type: ignore[misc]
    x = np.asarray(system.x0, dtype=float)
    for k in range(T):
        if np.linalg.norm(x[:2] - centre) <= near:
            return k
        x = step(x, ctrl(x, centre))
    return T
