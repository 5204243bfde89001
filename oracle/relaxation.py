"""Infeasibility proofs: a mixed-integer linear relaxation of the system with STL as big-M.

Each kind of system enters the program through its entry in :data:`RELAXATIONS` (per-step
state bounds and the step constraints); a system whose ``linear_dynamics()`` gives
``(A, B)`` needs none: it is encoded *exactly* (``x_{t+1} = A x_t + B u_t`` as equalities,
the controls as bounded variables). For a linear system the program's optimum is therefore
the best robustness any controller reaches, and its controls are a candidate witness:
re-simulated (numpy, the system's own step) and judged by the exact semantics and the state
bounds, they are :attr:`RelaxationResult.controls` only when their robustness is > 0. An exact
program is searched in two steps: first only for points within :data:`TARGET_GAP` of its linear
relaxation's bound, stopping at the first (then the optimum up to that gap, the relaxation's bound
its proof), on coarser time grids before the whole program, and where none reaches it, everything
(:func:`_targeted`).

The unicycle's relaxation (below) keeps what is linear about it and drops the rest.

The relaxation keeps what is linear about the unicycle and drops the rest:

* positions ``p_t`` in R^2, ``p_0`` the start; each step ``p_{t+1} - p_t`` lies in the
  regular ``N``-gon *circumscribing* the disk of radius ``r = v_max * dt``
  (``n_k . d <= r`` for the ``N`` unit normals ``n_k``). A unicycle step moves the
  position by the chord ``v dt sinc(omega dt / 2) [cos, sin](...)``, of length
  ``<= |v| dt <= r``, so it lies in the disk and hence in the polygon;
* headings ``theta_t`` with ``|theta_{t+1} - theta_t| <= omega_max * dt`` (exact for the
  unicycle: ``theta`` is linear in ``omega``), decoupled from the positions.

Every unicycle trajectory is therefore a trajectory of the relaxation, and

    max over the relaxation of rho(phi, p, theta, 0)  >=  max over unicycle controls of rho.

The program maximises the root's robustness; its optimum (plus :data:`BOUND_MARGIN`) is
:attr:`RelaxationResult.upper_bound`. When that bound is ``<= 0`` no unicycle trajectory
has robustness ``> 0``: the specification is infeasible, with this program as the proof.

STL encoding: :mod:`oracle.stl_milp` (the robustness as max/min constraints with big-Ms from
interval enclosures). The enclosures start from the states' bounds given here: ``p_t`` within
``p_0 +- t R`` per coordinate, ``R = r / cos(pi/N)`` the polygon's circumradius (the largest
step the polygon allows, so these bounds are implied by the step constraints and cut nothing
off); ``theta_t`` within ``theta_0 +- t omega_max dt``; a linear system's from its steps and
control bounds, cut by its hard state bounds.

Tolerances. HiGHS is run with ``mip_rel_gap = 0`` and a tiny absolute gap, and the bound
read from HiGHS's dual (best-bound) value, so an early stop cannot understate it; then
:data:`BOUND_MARGIN` is added for feasibility tolerances. A proof needs ``upper_bound <= 0``,
i.e. a solver optimum ``<= -BOUND_MARGIN``: rounding cannot turn a spec that the
relaxation satisfies with robustness ``>= 0`` into a "proof". The targeted search's answer is
bounded by the linear relaxation's optimum, never by HiGHS's dual bound under an objective bound,
and it never proves infeasibility (its target is > 0; where it is not reached, the whole search
gives the bound).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, Callable, Mapping, Sequence

import numpy as np

import stl
from control.problem import ControlProblem
from control.systems import Unicycle, rollout
from oracle.milp import LIMIT_STATUS, Expr, Model, Value, solve
from oracle.result import OracleStatus
from oracle.stl_milp import check_formula, coarsened, encode
from stl.syntax import Box, Compare, Formula

#: Added to the solver's bound on the optimum (covers feasibility/integrality tolerances).
BOUND_MARGIN = 1e-5
#: An exact program's witness retry keeps the states this far inside their bounds (relative).
WITNESS_MARGIN = 1e-6
#: The witness retry's LPs move the states this far inside (relative), in turn: the first is the
#: retry's own margin; the second covers a solver's residual on a dynamics row, which the
#: re-simulation carries forward (about T^2 times it in a double integrator's position).
POLISH_MARGINS = (WITNESS_MARGIN, 1e-4)
#: HiGHS's default wall-time limit per solve (s); an exact program's witness retry is a second solve.
MILP_TIME_LIMIT_S = 60.0
#: An exact program first looks only for points within this of its linear relaxation's bound (and
#: stops at the first one: it is within this of the optimum); where there is none, the full search.
#: Half of :data:`oracle.certify.OPTIMALITY_GAP`, so that such a point, after the witness polish
#: (up to ~2.5e-4), still counts as the optimum there and the NLP is skipped.
TARGET_GAP = 5e-4
#: The targeted search first tries the program restricted to each of these time grids in turn
#: (:func:`oracle.stl_milp.coarsened`: every 3rd step, then every 2nd), each for at most this share
#: of the time limit and with this cut pool; () for none. Chosen on instances drawn apart from the
#: committed scenarios (``results/scenarios/coarse/``), where (3, 2), (4, 2) and (4, 3, 2) tie.
COARSE_GRIDS = (3, 2)
COARSE_TIME_SHARE = 0.05
COARSE_CUT_POOL = 100
ENCODINGS = ("monotone", "exact")


@dataclass(frozen=True)
class RelaxationResult:
    """Outcome of :func:`relaxation_bound`.

    ``status``: ``INFEASIBLE`` (proved: no unicycle trajectory has robustness > 0),
    ``FEASIBLE`` (the *relaxation* reaches robustness > 0: a witness of the relaxation, not
    of the unicycle, so not a proof of anything), or ``UNKNOWN`` (solver trouble or a time
    limit before the bound fell to 0; see ``reason``).
    ``upper_bound``: an upper bound on the robustness any unicycle controller can reach
    (the relaxation's optimum plus :data:`BOUND_MARGIN`; ``+-inf`` when the formula's value
    is a constant), or None when the solver gave none.
    """

    status: OracleStatus
    upper_bound: float | None
    solve_time_s: float
    solver_status: str
    reason: str
    n_binaries: int = 0
    n_constraints: int = 0
    exact: bool = False
    """the program encodes the system exactly (a linear system): its optimum is the best robustness"""
    controls: np.ndarray | None = None
    """(T, m) an exact program's optimal controls when, re-simulated, they are a witness (exact
    robustness > 0 within the state bounds); None otherwise"""
    states: np.ndarray | None = None
    """(T+1, n) their numpy re-simulation"""
    robustness: float | None = None
    """the exact robustness of ``states``"""

    @property
    def proved_infeasible(self) -> bool:
        return self.status is OracleStatus.INFEASIBLE

    @property
    def proven_bound(self) -> float | None:
        """``upper_bound`` where it is a proof: a finished solve, or one HiGHS stopped at a limit
        (its dual bound, a bound on every open node, holds there too); None after solver trouble."""
        if self.status is not OracleStatus.UNKNOWN or self.solver_status == LIMIT_STATUS:
            return self.upper_bound
        return None

    @property
    def has_witness(self) -> bool:
        return self.controls is not None


# ------------------------------------------------------ the systems ----


def _relaxed_bounds(system: Unicycle, T: int, polygon_sides: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-step state bounds (T+1, 3) implied by the relaxed unicycle dynamics (the big-M source)."""
    r = system.v_max * system.dt
    circum = r / math.cos(math.pi / polygon_sides)
    steps = np.arange(T + 1, dtype=np.float64)
    x0 = np.asarray(system.x0, dtype=np.float64)
    reach = np.stack([steps * circum, steps * circum, steps * system.omega_max * system.dt], axis=1)
    return x0[None, :] - reach, x0[None, :] + reach


def _add_dynamics(model: Model, svars: np.ndarray, system: Unicycle, polygon_sides: int) -> None:
    """The unicycle's relaxed steps: the position step in the N-gon, the heading step bounded."""
    r = system.v_max * system.dt
    w = system.omega_max * system.dt
    angles = 2 * math.pi * np.arange(polygon_sides) / polygon_sides
    normals = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    for t in range(svars.shape[0] - 1):
        (x, y, th), (x1, y1, th1) = (int(v) for v in svars[t]), (int(v) for v in svars[t + 1])
        for cx, cy in normals:
            model.rows.append(({x1: cx, x: -cx, y1: cy, y: -cy}, r, False))
        model.rows.append(({th1: 1.0, th: -1.0}, w, False))
        model.rows.append(({th1: -1.0, th: 1.0}, w, False))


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
                     f"oracle.relaxation.RELAXATIONS, or give it linear_dynamics()")


# ------------------------------------------------------------ API ----


def relaxation_bound(formula: Formula, regions: Mapping[str, Sequence[float]] | None = None,
                     problem: ControlProblem = ControlProblem(), polygon_sides: int = 16,
                     time_limit_s: float = MILP_TIME_LIMIT_S, encoding: str = "monotone",
                     start: np.ndarray | None = None) -> RelaxationResult:
    """Upper-bound the best robustness a controller of ``problem`` can reach on ``formula``.

    ``INFEASIBLE`` only with a proof (the program's bound is ``<= 0``). For a linear system the
    program is exact: its optimal controls, when re-simulated they have exact robustness > 0
    within the state bounds, come back as a witness (``controls``, ``states``, ``robustness``;
    where the optimum sits on a state bound and the re-simulation leaves it by a rounding
    error, the states are moved inside: first by LPs, the program with its solution's binaries
    fixed and the states :data:`POLISH_MARGINS` inside, and where they give no witness while the
    solution's robustness is > 0, by solving the program once more with them
    :data:`WITNESS_MARGIN` inside; a solution at <= 0 is no rounding error away from a witness).
    ``time_limit_s`` is HiGHS's limit per solve (the LPs take milliseconds), so a call takes up to
    twice it where the second solve runs. A solve stopped there gives ``UNKNOWN`` with HiGHS's
    dual bound as ``upper_bound`` (:attr:`RelaxationResult.proven_bound`), and a witness where its
    incumbent is one.
    ``start`` (T, m): controls to start an exact program's search from (a MIP start: the
    program with the controls fixed to them, clipped to their bounds, gives HiGHS its first
    incumbent, however poor its robustness; :func:`oracle.certify.certify` hands it the NLP's
    best point). A start outside the state bounds is dropped; relaxations (the unicycle) take none.
    Usage errors (unknown region, horizon > T, a predicate on a state component the system
    lacks, a system with no relaxation, a start of the wrong shape) raise ValueError; solver
    trouble gives status ``UNKNOWN``.
    """
    system = problem.system
    regs = check_formula(formula, regions, system.state_dim, system.kind)
    problem.check_horizon(formula)
    dynamics = relaxation_for(system)
    if encoding not in ENCODINGS:
        raise ValueError(f"encoding must be one of {ENCODINGS}, got {encoding!r}")
    if not isinstance(polygon_sides, int) or polygon_sides < 3:
        raise ValueError(f"polygon_sides must be an integer >= 3, got {polygon_sides!r}")
    if not time_limit_s > 0:
        raise ValueError(f"time_limit_s must be positive, got {time_limit_s!r}")
    exact = dynamics.exact
    if start is not None:
        start = np.asarray(start, dtype=np.float64)
        if start.shape != (problem.T, system.control_dim) or not np.isfinite(start).all():
            raise ValueError(f"start must be finite controls of shape ({problem.T}, {system.control_dim}), "
                             f"got shape {start.shape}")
        if not exact:
            raise ValueError(f"a start needs an exact program; {type(system).__name__}'s is a relaxation")
    lo, hi = dynamics.bounds(problem, polygon_sides)
    if problem.has_state_bounds:  # the hard bounds hold on every trajectory that counts
        x_lo, x_hi = problem.state_bounds()
        lo, hi = np.maximum(lo, x_lo[None, :]), np.minimum(hi, x_hi[None, :])
        if bool((lo > hi).any()):
            t = int(np.argwhere(lo > hi)[0, 0])
            return RelaxationResult(OracleStatus.INFEASIBLE, -math.inf, 0.0, "bounds",
                                    f"no trajectory stays within the state bounds up to step {t}", exact=exact)
    if not (np.isfinite(lo).all() and np.isfinite(hi).all()):
        return RelaxationResult(OracleStatus.UNKNOWN, None, 0.0, "bounds",
                                "the reachable states overflow (no finite big-M); add state bounds", exact=exact)
    prog = _program(formula, regs, problem, dynamics, lo, hi, polygon_sides, time_limit_s, encoding, start)
    n_bin, n_rows = prog.n_binaries, prog.n_constraints
    if isinstance(prog.root, float):
        status = OracleStatus.FEASIBLE if prog.root > 0 else OracleStatus.INFEASIBLE
        return RelaxationResult(status, prog.root, 0.0, "constant",
                                f"the formula's robustness is the constant {prog.root}", n_bin, n_rows, exact)
    status, bound, elapsed = prog.status, prog.bound, prog.seconds
    if bound is None:
        return RelaxationResult(OracleStatus.UNKNOWN, None, elapsed, status,
                                f"the solver returned no bound (status {status})", n_bin, n_rows, exact)
    upper = bound + BOUND_MARGIN
    if upper <= 0:  # an optimum, or HiGHS's dual bound after a time limit: both are proofs
        return RelaxationResult(OracleStatus.INFEASIBLE, upper, elapsed, status,
                                f"no relaxation trajectory has robustness above {upper:.3g}", n_bin, n_rows, exact)
    witness = _witness(formula, regs, problem, prog.controls) if exact else {}
    if exact and not witness and problem.has_state_bounds and prog.controls is not None:
        # the optimum on a bound: step inside. First the same program with the solution's binaries
        # fixed (an LP: the same max/min choices, the states POLISH_MARGINS inside); when that gives
        # no witness, the whole program again with the bounds WITNESS_MARGIN inside
        for margin in POLISH_MARGINS:
            polished = _polish(prog, *problem.state_bounds(inside=margin), time_limit_s)
            elapsed += polished.seconds
            witness = _witness(formula, regs, problem, polished.controls)
            if witness:
                break
        x_lo, x_hi = problem.state_bounds(inside=WITNESS_MARGIN)
        objective = prog.objective
        # a point at <= 0 is no rounding error away from a witness: a second solve would only be another search
        if not witness and objective is not None and objective > 0:
            inner = _program(formula, regs, problem, dynamics, np.maximum(lo, x_lo), np.minimum(hi, x_hi),
                             polygon_sides, time_limit_s, encoding)
            elapsed += inner.seconds
            witness = _witness(formula, regs, problem, inner.controls)
    if status != "optimal":
        return RelaxationResult(OracleStatus.UNKNOWN, upper, elapsed, status,
                                f"solver stopped ({status}) with bound {upper:.6g} > 0", n_bin, n_rows, exact,
                                **witness)
    if exact:
        note = ("the exact program's optimum, re-simulated, is a witness" if witness else
                "the exact program reaches it, but its controls re-simulated give no witness (tolerances)")
        return RelaxationResult(OracleStatus.FEASIBLE, upper, elapsed, status,
                                f"best robustness {bound:.6g} > 0: {note}", n_bin, n_rows, exact, **witness)
    return RelaxationResult(OracleStatus.FEASIBLE, upper, elapsed, status,
                            f"the relaxation reaches robustness {bound:.6g} > 0 (not a proof)", n_bin, n_rows)


@dataclass(frozen=True)
class _Program:
    """One built and solved program (``root`` a float: a constant formula, nothing solved)."""

    root: Value
    n_binaries: int
    n_constraints: int
    status: str = "constant"
    bound: float | None = None
    seconds: float = 0.0
    controls: np.ndarray | None = None
    """(T, m) the solution's controls (exact programs), None when it has none"""
    model: Model | None = None
    state_vars: np.ndarray | None = None
    """(T+1, n) the states' variable ids"""
    control_vars: np.ndarray | None = None
    """(T, m) the controls' variable ids (exact programs)"""
    solution: np.ndarray | None = None
    """every variable's value (by id) at the solver's point, None without one"""

    @property
    def objective(self) -> float | None:
        """The root's value at the solver's point (its incumbent, after a time limit), None without one."""
        if self.solution is None or isinstance(self.root, float):
            return None
        value = self.root.at(self.solution)
        return value if math.isfinite(value) else None


def _polish(prog: _Program, x_lo: np.ndarray, x_hi: np.ndarray, time_limit_s: float) -> _Program:
    """``prog``'s model again with its solution's binaries fixed and the states within ``x_lo``/``x_hi``
    (n,) at every step after the start: an LP. Its controls, or None where it has no point.
    Nothing else changes, so every big-M stays valid (the state bounds only shrink)."""
    if prog.model is None or prog.solution is None or prog.control_vars is None or prog.state_vars is None \
            or isinstance(prog.root, float):
        return replace(prog, status="no solution to polish", seconds=0.0, controls=None)
    var_lo, var_hi = list(prog.model.lo), list(prog.model.hi)
    for row in prog.state_vars[1:]:  # clamped to the enclosure: a state the steps pin to a bound stays there
        for i, v in enumerate(row):
            lo, hi = var_lo[int(v)], var_hi[int(v)]
            var_lo[int(v)] = min(max(lo, float(x_lo[i])), hi)
            var_hi[int(v)] = max(min(hi, float(x_hi[i])), var_lo[int(v)])
    solution: list[np.ndarray] = []
    status, bound, elapsed = solve(prog.model, prog.root, time_limit_s, solution, (var_lo, var_hi), prog.solution)
    controls = solution[0][prog.control_vars] if solution and status == "optimal" else None
    return replace(prog, status=status, bound=bound, seconds=elapsed, controls=controls)


def _program(phi: Formula, regs: Mapping[str, Box], problem: ControlProblem, dynamics: SystemRelaxation,
             lo: np.ndarray, hi: np.ndarray, polygon_sides: int, time_limit_s: float, encoding: str,
             start: np.ndarray | None = None) -> _Program:
    """Encode the formula over states within ``lo``/``hi`` (T+1, n), add the steps and the initial
    state, solve (from ``start``'s controls (T, m) where the program is exact, see :func:`_mip_start`)."""
    enc = encode(phi, regs, lo, hi, encoding)
    model = enc.model
    n_bin, n_rows = sum(model.binary), len(model.rows)
    if isinstance(enc.root, float):
        return _Program(enc.root, n_bin, n_rows)
    system = problem.system
    uvars = dynamics.add_steps(model, enc.state_vars, system, polygon_sides)
    for i, v in enumerate(system.x0):  # the start is fixed
        model.rows.append(({int(enc.state_vars[0, i]): 1.0}, float(v), True))
    guess, elapsed = None, 0.0
    if start is not None and uvars is not None:
        guess, elapsed = _mip_start(model, enc.root, uvars, start, time_limit_s)
    solution: list[np.ndarray] = []
    status = ""
    if uvars is not None and start is None:
        status, bound, seconds = _targeted(model, enc.root, time_limit_s, solution)
        elapsed += seconds
    if not status:  # no target, or no point reached it: the whole search
        solution.clear()
        status, bound, seconds = solve(model, enc.root, time_limit_s, solution if uvars is not None else None,
                                        start=guess)
        elapsed += seconds
    controls = solution[0][uvars] if solution and uvars is not None else None
    return _Program(enc.root, n_bin, n_rows, status, bound, elapsed, controls, model, enc.state_vars, uvars,
                    solution[0] if solution else None)


def _targeted(model: Model, root: Expr, time_limit_s: float,
              solution: list[np.ndarray]) -> tuple[str, float | None, float]:
    """The search for a point within :data:`TARGET_GAP` of the linear relaxation's bound U, stopping
    at the first one. Such a point is within that gap of the optimum, so the answer is
    ``("optimal", U, s)`` with U as the bound (always valid; HiGHS's own dual bound is not once it
    prunes by a target). The predicates' caps often make U the optimum itself (a box's half-width),
    and then this is several times faster than the whole search.

    First on the program restricted to coarser time grids (:func:`oracle.stl_milp.coarsened`, each
    of :data:`COARSE_GRIDS` in turn) as a feasibility program: the root at least ``U - TARGET_GAP``
    as a row, no objective, a small cut pool, for at most :data:`COARSE_TIME_SHARE` of the time
    limit; a point's binaries fixed, the whole program's LP then maximises the root (its point is
    the answer). Where none finds one, on the whole program: HiGHS prunes every node that cannot
    reach the target. ``("", None, s)`` where no point reached it (none does, or the time ran out;
    HiGHS may then hand back a point below it) or U is <= TARGET_GAP (nothing to target: a witness
    needs robustness > 0): the caller searches everything."""
    status, lp_bound, seconds = solve(model, root, time_limit_s, relax=True)
    if status != "optimal" or lp_bound is None or lp_bound <= TARGET_GAP:
        return "", None, seconds
    target = lp_bound - TARGET_GAP
    for every in COARSE_GRIDS:
        coarse = coarsened(model, every)  # a copy: its rows are its own
        if coarse is None:
            continue
        coarse.row([(root, -1.0)], {}, -target)  # root >= target
        point: list[np.ndarray] = []
        _, _, more = solve(coarse, Expr({}, 0.0, 0.0, 0.0), COARSE_TIME_SHARE * time_limit_s, point,
                           cut_pool=COARSE_CUT_POOL)
        seconds += more
        if point:
            _, _, more = solve(model, root, time_limit_s, solution, fix_binaries=point[0])
            seconds += more
            if solution and root.at(solution[0]) >= target:
                return "optimal", lp_bound, seconds
            solution.clear()
    status, _, more = solve(model, root, time_limit_s, solution, at_least=target, gap=TARGET_GAP)
    if solution and root.at(solution[0]) >= target:
        return "optimal", lp_bound, seconds + more
    solution.clear()
    return "", None, seconds + more


def _mip_start(model: Model, root: Expr, uvars: np.ndarray, controls: np.ndarray,
               time_limit_s: float) -> tuple[np.ndarray | None, float]:
    """Every variable's value (by id) with the controls (T, m) fixed to ``controls`` (clipped to
    their bounds): the program's best point with those controls (the states follow from them,
    HiGHS's presolve settles most binaries), or None where they leave the state bounds; seconds."""
    var_lo, var_hi = np.array(model.lo), np.array(model.hi)
    ids = uvars.ravel()
    var_lo[ids] = var_hi[ids] = np.clip(np.asarray(controls, dtype=np.float64).ravel(), var_lo[ids], var_hi[ids])
    solution: list[np.ndarray] = []
    status, _, seconds = solve(model, root, time_limit_s, solution, (var_lo, var_hi))
    return (solution[0] if solution and status == "optimal" else None), seconds


def _witness(phi: Formula, regs: Mapping[str, Box], problem: ControlProblem, u: np.ndarray | None) -> dict[str, Any]:
    """An exact program's controls (T, m), clipped to their bounds and re-simulated: the witness
    fields of a RelaxationResult when exact robustness > 0 within the state bounds, else {}."""
    system = problem.system
    if u is None or not np.isfinite(u).all():
        return {}
    controls = np.clip(u, np.asarray(system.u_min, dtype=np.float64), np.asarray(system.u_max, dtype=np.float64))
    states = rollout(system, controls)
    rho = float(stl.robustness(phi, states, regs))
    if not (rho > 0 and problem.admits(states)):
        return {}
    return {"controls": controls, "states": states, "robustness": rho}


def prove_infeasible(formula: Formula, regions: Mapping[str, Sequence[float]] | None = None,
                     problem: ControlProblem = ControlProblem(), **kwargs: Any) -> bool:
    """True only when :func:`relaxation_bound` proves no controller reaches robustness > 0."""
    return relaxation_bound(formula, regions, problem, **kwargs).proved_infeasible


def milp_robustness(formula: Formula, states: Any, regions: Mapping[str, Sequence[float]] | None = None,
                    encoding: str = "exact", sense: str = "max", slack: float = 1.0,
                    time_limit_s: float = 60.0) -> float:
    """The MILP encoding's root robustness with the states fixed to ``states`` (T+1, 2 or 3).

    For testing the encoding against :func:`stl.robustness`: no dynamics, no horizon check
    (windows past the end are cut, as in the exact semantics). ``sense='min'`` minimises the
    root instead (with ``encoding='exact'`` both must give the exact value). Variable bounds
    are the given states ``+- slack``, so big-M constants are exercised, not degenerate.
    Raises RuntimeError when the solver gives no optimum.
    """
    regs = check_formula(formula, regions)
    arr = np.asarray(states, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] not in (2, 3) or not np.isfinite(arr).all():
        raise ValueError(f"states must be a finite array (T+1, 2 or 3), got shape {arr.shape}")
    if arr.shape[1] == 2:
        if any(isinstance(n, Compare) and n.index == 2 for n in formula.walk()):
            raise ValueError("the formula reads state component 2 but states have 2 columns")
        arr = np.concatenate([arr, np.zeros((arr.shape[0], 1))], axis=1)
    if encoding not in ENCODINGS or sense not in ("max", "min"):
        raise ValueError(f"bad encoding {encoding!r} or sense {sense!r}")
    enc = encode(formula, regs, arr - slack, arr + slack, encoding)
    if isinstance(enc.root, float):
        return enc.root
    model = enc.model
    for t in range(arr.shape[0]):
        for i in range(3):
            model.rows.append(({int(enc.state_vars[t, i]): 1.0}, float(arr[t, i]), True))
    root = enc.root if sense == "max" else enc.root.neg()
    status, bound, _ = solve(model, root, time_limit_s)
    if bound is None or status != "optimal":
        raise RuntimeError(f"MILP solve failed: {status}")
    return bound if sense == "max" else -bound
