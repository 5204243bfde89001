"""The NLP oracle's programs (:mod:`oracle.nlp`): the structure skeleton a built NLP is shared by,
the CasADi build (multiple shooting, the windows and boxes as parameters) and the witness screen.
"""

from __future__ import annotations

import re
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable, Mapping, Sequence

import casadi as ca
import numpy as np

from control.problem import ControlProblem
from control.systems import math_for
from stl.measures import region_names
from stl.semantics import evaluate_tree
from stl.shapes import Circle, Region
from stl.smooth_casadi import SmoothCasadi
from stl.syntax import Always, And, Eventually, Formula, Not, Or, Until, Visitor

if TYPE_CHECKING:
    from oracle.config import NLPConfig

#: F/G bounds at or above this are slot markers of a structure skeleton, not real steps.
SLOT_MARK = 1_000_000
#: Hard state bounds are imposed this far inside (relative to max(1, |bound|)) in the NLP.
STATE_MARGIN = 1e-6

# ------------------------------------------------------------ structure ----


class _Skeleton(Visitor):
    """Rebuilds a formula with slot markers for its F/G intervals, collecting the bounds."""

    def __init__(self) -> None:
        self.bounds: list[tuple[int, int]] = []

    def visit_Eventually(self, node: Eventually | Always) -> Formula:
        slot = SLOT_MARK + len(self.bounds)
        self.bounds.append((node.a, node.b))
        return type(node)(slot, slot, self.visit(node.arg))

    visit_Always = visit_Eventually

    def visit_Not(self, node: Not) -> Formula:
        return Not(self.visit(node.arg))

    def visit_And(self, node: And | Or) -> Formula:
        return type(node)(self.visit(node.left), self.visit(node.right))

    visit_Or = visit_And

    def visit_Until(self, node: Until) -> Formula:
        return Until(node.a, node.b, self.visit(node.left), self.visit(node.right))

    def visit_TrueF(self, node: Formula) -> Formula:
        return node

    visit_FalseF = visit_InRegion = visit_InBox = visit_InCircle = visit_Compare = visit_TrueF


def skeleton(phi: Formula) -> tuple[Formula, list[tuple[int, int]]]:
    """The formula with every F/G interval replaced by slot markers, and the bounds by slot.

    Until keeps its literal interval: its rule unrolls over the interval's steps, so it
    belongs to the structure. Region names stay (their boxes are parameters by name).
    """
    rebuild = _Skeleton()
    return rebuild.visit(phi), rebuild.bounds


def circle_names(regions: Mapping[str, Region]) -> frozenset[str]:
    """The names of the circles of a regions map: a built NLP's structure (a circle's rule is not a box's)."""
    return frozenset(k for k, v in regions.items() if isinstance(v, Circle))


def region_parameters(region: Region) -> tuple[float, float, float, float]:
    """A region's four parameters in the NLP's p: a box's bounds, a circle's ``(cx, cy, r, 0)``."""
    if isinstance(region, Circle):
        return (float(region.cx), float(region.cy), float(region.r), 0.0)
    return tuple(float(v) for v in region)  # type: ignore[return-value]


def _symbolic_regions(P: Any, off: int, names: Sequence[str], circles: frozenset[str]) -> dict[str, Any]:
    """The regions as parameters: name i's four entries of ``P`` from ``off + 4 i``
    (:func:`region_parameters`), a circle's first three as a :class:`Circle`."""
    out: dict[str, Any] = {}
    for i, name in enumerate(names):
        p = tuple(P[off + 4 * i + k] for k in range(4))
        out[name] = Circle(*p[:3]) if name in circles else p
    return out


def structure_key(phi: Formula) -> str:
    """Canonical text with F/G intervals abstracted: ``(F[_,_] in(A)) & (G[_,_] in(B))``."""
    skel, _ = skeleton(phi)
    return re.sub(r"\[1\d{6},1\d{6}\]", "[_,_]", str(skel))  # markers are 1_000_000 + slot


class _SlotOps(SmoothCasadi):
    """SmoothCasadi whose marker windows read their bounds from symbolic slots."""

    def __init__(self, beta: Any, slots: Sequence[tuple[Any, Any]]) -> None:
        super().__init__(beta)
        self.slots = list(slots)

    def window(self, x: Any, a: Any, b: Any, mode: str) -> Any:
        if isinstance(a, int) and a >= SLOT_MARK:
            sa, sb = self.slots[a - SLOT_MARK]
            return super().window(x, sa, sb, mode)
        return super().window(x, a, b, mode)


class _IterateWatch(ca.Callback):
    """IPOPT's iteration callback: hands every iterate's x to ``check`` while one is set; a True
    answer stops the solve (IPOPT returns ``User_Requested_Stop`` with that iterate).

    The solver keeps only a C++ reference, so the watch lives in its :class:`_BuiltNLP`. It
    also holds the structure's screen (:func:`_build_screen`), built on the first solve that
    stops at a witness (a process that only runs ``best`` solves never builds one).
    """

    def __init__(self, n_x: int, n_g: int, n_p: int) -> None:
        ca.Callback.__init__(self)
        self._dims = {"x": n_x, "f": 1, "g": n_g, "lam_x": n_x, "lam_g": n_g, "lam_p": n_p}
        self.check: Callable[[np.ndarray], bool] | None = None
        self.screen: Callable[[np.ndarray, np.ndarray], Any] | None = None
        self.screen_build_time_s = 0.0
        self.construct("stl_nlp_watch", {})

    def get_n_in(self) -> int:
        return ca.nlpsol_n_out()

    def get_n_out(self) -> int:
        return 1

    def get_name_in(self, i: int) -> str:
        return ca.nlpsol_out(i)

    def get_name_out(self, i: int) -> str:
        return "stop"

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(self._dims[ca.nlpsol_out(i)], 1)

    def eval(self, arg: Sequence[Any]) -> list[float]:
        check = self.check
        return [1.0 if check is not None and check(np.asarray(arg[0], dtype=float).ravel()) else 0.0]


class _ExactSlotOps(_SlotOps):
    """The exact semantics (max and min, no temperature) on the same symbolic windows: the
    iterate screen. The +-big stand-ins replace numpy's +-inf, which keeps every sign."""

    def _lse(self, v: Any, sign: float) -> Any:
        return sign * ca.mmax(sign * v)

    def max2(self, x: Any, y: Any) -> Any:
        return ca.fmax(x, y)


@dataclass(frozen=True)
class _BuiltNLP:
    """One IPOPT solver and how to fill its parameters p = [beta, (a_j, b_j)..., boxes...]."""

    solver: ca.Function
    parametric: bool
    n_slots: int
    regions: tuple[str, ...]
    lbx: np.ndarray
    ubx: np.ndarray
    n_g: int
    build_time_s: float
    watch: _IterateWatch | None = None
    """The iteration callback (``stop_at_witness``), else None."""
    circles: frozenset[str] = frozenset()
    """the names in ``regions`` that are circles (built with the circle's rule)"""


def _build(phi: Formula, problem: ControlProblem, config: NLPConfig, disturbed: bool = False,
           circles: frozenset[str] = frozenset()) -> _BuiltNLP:
    """The NLP of ``phi`` on ``problem``, the regions named in ``circles`` circles, the others boxes.
    ``disturbed`` (the MPC's, :mod:`oracle.mpc`): x_0 and a disturbance W (T, n),
    x_{k+1} = f(x_k, u_k) + W_k, are parameters too, after the others."""
    t0 = time.perf_counter()
    system, T = problem.system, problem.T
    n, m = system.state_dim, system.control_dim
    if config.parametric:
        form, bounds = skeleton(phi)
    else:
        form, bounds = phi, []
    names = tuple(region_names(phi))
    n_p = 1 + 2 * len(bounds) + 4 * len(names)
    free_start = disturbed or problem.start is not None  # x_0: the n parameters after the others
    P = ca.SX.sym("p", n_p + (n if free_start else 0) + (T * n if disturbed else 0))
    beta = P[0]
    slots = [(P[1 + 2 * j], P[2 + 2 * j]) for j in range(len(bounds))]
    boxes = _symbolic_regions(P, 1 + 2 * len(bounds), names, circles)

    # ---- decision variables: controls and states after x_0 (multiple shooting) ----
    U = ca.SX.sym("U", T, m)
    Xf = ca.SX.sym("X", T, n)
    start = P[n_p:n_p + n].T if free_start else ca.DM(np.asarray(system.x0, dtype=float)).T
    X = ca.vertcat(start, Xf)  # (T+1, n), x_0 fixed (a parameter with a start distribution, or for the MPC)

    # ---- dynamic constraints ----
    cm = math_for("casadi")
    defects = []
    for k in range(T):
        nxt = system.step(tuple(X[k, i] for i in range(n)), tuple(U[k, j] for j in range(m)), cm)
        if disturbed:  # W_k, row-major after x_0
            nxt = tuple(v + P[n_p + n * (k + 1) + i] for i, v in enumerate(nxt))
        defects.append(ca.horzcat(*nxt) - X[k + 1, :])
    g = ca.vec(ca.vertcat(*defects))

    # ---- objective: smooth robustness at t = 0 ----
    rho = evaluate_tree(form, X, _SlotOps(beta, slots), boxes)[0, 0]
    w = ca.vertcat(ca.vec(U), ca.vec(Xf))

    # ---- bounds: controls from the system config, states free or within the problem's bounds ----
    lo = np.repeat(np.asarray(system.u_min, dtype=float), T)  # column-major vec(U)
    hi = np.repeat(np.asarray(system.u_max, dtype=float), T)
    if problem.has_state_bounds:  # kept a hair inside, so the re-simulated witness stays within them
        x_lo, x_hi = problem.state_bounds(inside=STATE_MARGIN)
        lbx = np.concatenate([lo, np.repeat(x_lo, T)])
        ubx = np.concatenate([hi, np.repeat(x_hi, T)])
    else:
        lbx = np.concatenate([lo, np.full(T * n, -np.inf)])
        ubx = np.concatenate([hi, np.full(T * n, np.inf)])

    opts = {
        "print_time": False,
        "ipopt.print_level": 0,
        "ipopt.sb": "yes",
        "ipopt.tol": config.tol,
        "ipopt.max_iter": config.max_iter,
        "ipopt.max_wall_time": config.time_limit_s,
        # the continuation hands each solve the previous primal-dual point
        "ipopt.warm_start_init_point": "yes",
        "error_on_fail": False,
    }
    if T > config.long_horizon:  # the exact Hessian's build dominates long horizons (config.long_horizon)
        opts["ipopt.hessian_approximation"] = "limited-memory"
    watch = None
    if config.stop_at_witness:
        watch = _IterateWatch(int(w.shape[0]), int(g.shape[0]), int(P.shape[0]))
        opts["iteration_callback"] = watch
    solver = ca.nlpsol("stl_nlp", "ipopt", {"x": w, "p": P, "f": -rho, "g": g}, opts)
    return _BuiltNLP(solver, config.parametric, len(bounds), names, lbx, ubx, int(g.shape[0]),
                     time.perf_counter() - t0, watch, circles)


def _build_screen(phi: Formula, problem: ControlProblem, parametric: bool,
                  circles: frozenset[str] = frozenset()) -> ca.Function:
    """(controls (T, m), p) -> exact robustness of the controls' single-shooting rollout, with the
    system's own step (CasADi math) and the NLP's parameter layout p: the iteration callback's
    screen. It only decides where a solve stops; a witness is still judged by the numpy rollout
    and :func:`stl.robustness`."""
    system, T = problem.system, problem.T
    m = system.control_dim
    form, bounds = skeleton(phi) if parametric else (phi, [])
    names = tuple(region_names(phi))
    n, free_start = system.state_dim, problem.start is not None
    P = ca.SX.sym("p", 1 + 2 * len(bounds) + 4 * len(names) + (n if free_start else 0))
    slots = [(P[1 + 2 * j], P[2 + 2 * j]) for j in range(len(bounds))]
    boxes = _symbolic_regions(P, 1 + 2 * len(bounds), names, circles)
    U = ca.SX.sym("U", T, m)
    cm = math_for("casadi")
    x = tuple(P[P.shape[0] - n + i] for i in range(n)) if free_start else tuple(ca.SX(v) for v in system.x0)
    rows = []
    for k in range(T + 1):
        rows.append(ca.horzcat(*x))
        if k < T:
            x = tuple(system.step(x, tuple(U[k, j] for j in range(m)), cm))
    exact = evaluate_tree(form, ca.vertcat(*rows), _ExactSlotOps(P[0], slots), boxes)[0, 0]
    if problem.has_state_bounds:  # a rollout that leaves the bounds is no witness: screen it out
        x_lo, x_hi = problem.state_bounds()
        margins = [v for row in rows[1:] for i in range(system.state_dim)
                   for v in ((row[i] - x_lo[i]) if np.isfinite(x_lo[i]) else None,
                             (x_hi[i] - row[i]) if np.isfinite(x_hi[i]) else None) if v is not None]
        if margins:
            exact = ca.fmin(exact, ca.mmin(ca.vertcat(*margins)))  # on or past a bound: <= 0
    return ca.Function("stl_screen", [U, P], [exact])


def _build_key(problem: ControlProblem) -> ControlProblem:
    """The problem as a cache key: with a start distribution, x_0 is a parameter, so every start
    shares the build of the problem at the box's centre."""
    if problem.start is None:
        return problem
    return problem.starting_at(problem.start.centre)
