"""The MILP's searches (:mod:`oracle.relaxation` is the entry point): the program build and solve,
the targeted search with its coarse time grids, the MIP start and the witness polish.

Every knob is a field of :class:`oracle.relaxation.RelaxationConfig`, passed in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Mapping

import numpy as np

import stl
from control.problem import ControlProblem
from control.systems import rollout
from oracle.milp import Expr, Model, Value, solve
from oracle.relaxations import SystemRelaxation
from oracle.stl_milp import coarsened, encode
from stl.shapes import Region
from stl.syntax import Formula

if TYPE_CHECKING:
    from oracle.config import RelaxationConfig


@dataclass(frozen=True)
class Program:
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


@dataclass(frozen=True)
class Witness:
    """An exact program's controls, re-simulated: exact robustness > 0 within the state bounds."""

    controls: np.ndarray
    """(T, m) clipped to the control bounds"""
    states: np.ndarray
    """(T+1, n) their numpy re-simulation"""
    robustness: float
    """the exact robustness of ``states``"""


def polish(prog: Program, x_lo: np.ndarray, x_hi: np.ndarray, time_limit_s: float) -> Program:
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


def program(phi: Formula, regs: Mapping[str, Region], problem: ControlProblem, dynamics: SystemRelaxation,
            lo: np.ndarray, hi: np.ndarray, config: RelaxationConfig, start: np.ndarray | None = None) -> Program:
    """Encode the formula over states within ``lo``/``hi`` (T+1, n), add the steps and the initial
    state, solve (from ``start``'s controls (T, m) where the program is exact, see :func:`mip_start`)."""
    time_limit_s = config.time_limit_s
    enc = encode(phi, regs, lo, hi, config.encoding, config.circle_sides)
    model = enc.model
    n_bin, n_rows = sum(model.binary), len(model.rows)
    if isinstance(enc.root, float):
        return Program(enc.root, n_bin, n_rows)
    system = problem.system
    uvars = dynamics.add_steps(model, enc.state_vars, system, config.polygon_sides)
    for i, v in enumerate(system.x0):  # the start is fixed
        model.rows.append(({int(enc.state_vars[0, i]): 1.0}, float(v), True))
    guess, elapsed = None, 0.0
    if start is not None and uvars is not None:
        guess, elapsed = mip_start(model, enc.root, uvars, start, time_limit_s)
    solution: list[np.ndarray] = []
    status = ""
    if uvars is not None and start is None:
        status, bound, seconds = targeted(model, enc.root, config, solution)
        elapsed += seconds
    if not status:  # no target, or no point reached it: the whole search
        solution.clear()
        status, bound, seconds = solve(model, enc.root, time_limit_s, solution if uvars is not None else None,
                                        start=guess)
        elapsed += seconds
    controls = solution[0][uvars] if solution and uvars is not None else None
    return Program(enc.root, n_bin, n_rows, status, bound, elapsed, controls, model, enc.state_vars, uvars,
                   solution[0] if solution else None)


def targeted(model: Model, root: Expr, config: RelaxationConfig,
             solution: list[np.ndarray]) -> tuple[str, float | None, float]:
    """The search for a point within ``config.target_gap`` of the linear relaxation's bound U,
    stopping at the first one. Such a point is within that gap of the optimum, so the answer is
    ``("optimal", U, s)`` with U as the bound (always valid; HiGHS's own dual bound is not once it
    prunes by a target). The predicates' caps often make U the optimum itself (a box's half-width),
    and then this is several times faster than the whole search.

    First on the program restricted to coarser time grids (:func:`oracle.stl_milp.coarsened`, each
    of ``config.coarse_grids`` in turn) as a feasibility program: the root at least ``U - target_gap``
    as a row, no objective, a small cut pool (``coarse_cut_pool``), for at most ``coarse_time_share``
    of the time limit; a point's binaries fixed, the whole program's LP then maximises the root (its
    point is the answer). Where none finds one, on the whole program: HiGHS prunes every node that
    cannot reach the target. ``("", None, s)`` where no point reached it (none does, or the time ran
    out; HiGHS may then hand back a point below it) or U is <= target_gap (nothing to target: a
    witness needs robustness > 0): the caller searches everything."""
    time_limit_s, gap = config.time_limit_s, config.target_gap
    status, lp_bound, seconds = solve(model, root, time_limit_s, relax=True)
    if status != "optimal" or lp_bound is None or lp_bound <= gap:
        return "", None, seconds
    target = lp_bound - gap
    for every in config.coarse_grids:
        coarse = coarsened(model, every)  # a copy: its rows are its own
        if coarse is None:
            continue
        coarse.row([(root, -1.0)], {}, -target)  # root >= target
        point: list[np.ndarray] = []
        _, _, more = solve(coarse, Expr({}, 0.0, 0.0, 0.0), config.coarse_time_share * time_limit_s, point,
                           cut_pool=config.coarse_cut_pool)
        seconds += more
        if point:
            _, _, more = solve(model, root, time_limit_s, solution, fix_binaries=point[0])
            seconds += more
            if solution and root.at(solution[0]) >= target:
                return "optimal", lp_bound, seconds
            solution.clear()
    status, _, more = solve(model, root, time_limit_s, solution, at_least=target, gap=gap)
    if solution and root.at(solution[0]) >= target:
        return "optimal", lp_bound, seconds + more
    solution.clear()
    return "", None, seconds + more


def mip_start(model: Model, root: Expr, uvars: np.ndarray, controls: np.ndarray,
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


def witness(phi: Formula, regs: Mapping[str, Region], problem: ControlProblem, u: np.ndarray | None) -> Witness | None:
    """An exact program's controls (T, m), clipped to their bounds and re-simulated: a Witness when
    exact robustness > 0 within the state bounds, else None."""
    system = problem.system
    if u is None or not np.isfinite(u).all():
        return None
    controls = np.clip(u, np.asarray(system.u_min, dtype=np.float64), np.asarray(system.u_max, dtype=np.float64))
    states = rollout(system, controls)
    rho = float(stl.robustness(phi, states, regs))
    if not (rho > 0 and problem.admits(states)):
        return None
    return Witness(controls, states, rho)


def witness_inside(phi: Formula, regs: Mapping[str, Region], problem: ControlProblem, dynamics: SystemRelaxation,
                   prog: Program, lo: np.ndarray, hi: np.ndarray,
                   config: RelaxationConfig) -> tuple[Witness | None, float]:
    """An exact program's optimum on a state bound, whose re-simulation left it by a rounding error,
    moved inside: (a witness or None, seconds spent). First the same program with the solution's
    binaries fixed (an LP: the same max/min choices, the states ``config.polish_margins`` inside, in
    turn); when that gives no witness, the whole program again with the state bounds
    ``config.witness_margin`` inside (``lo``/``hi`` (T+1, n): the program's state enclosure)."""
    found: Witness | None = None
    elapsed = 0.0
    for margin in config.polish_margins:
        polished = polish(prog, *problem.state_bounds(inside=margin), config.time_limit_s)
        elapsed += polished.seconds
        found = witness(phi, regs, problem, polished.controls)
        if found is not None:
            break
    x_lo, x_hi = problem.state_bounds(inside=config.witness_margin)
    objective = prog.objective
    # a point at <= 0 is no rounding error away from a witness: a second solve would only be another search
    if found is None and objective is not None and objective > 0:
        inner = program(phi, regs, problem, dynamics, np.maximum(lo, x_lo), np.minimum(hi, x_hi), config)
        elapsed += inner.seconds
        found = witness(phi, regs, problem, inner.controls)
    return found, elapsed
