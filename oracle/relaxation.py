"""Infeasibility proofs: a mixed-integer linear relaxation of the system with STL as big-M.

Each kind of system enters the program through its entry in :data:`RELAXATIONS` (per-step
state bounds and the step constraints); a system whose ``linear_dynamics()`` gives
``(A, B)`` needs none: it is encoded *exactly* (``x_{t+1} = A x_t + B u_t`` as equalities,
the controls as bounded variables). For a linear system the program's optimum is therefore
the best robustness any controller reaches, and its controls are a candidate witness:
re-simulated (numpy, the system's own step) and judged by the exact semantics and the state
bounds, they are :attr:`RelaxationResult.controls` only when their robustness is > 0. An exact
program is searched in two steps: first only for points within ``RelaxationConfig.target_gap`` of
its linear relaxation's bound, stopping at the first (then the optimum up to that gap, the
relaxation's bound its proof), on coarser time grids before the whole program, and where none
reaches it, everything (:func:`oracle.search.targeted`).

Modules: this one is the entry point (:func:`relaxation_bound`, :class:`RelaxationConfig`, the
soundness margin); :mod:`oracle.relaxations` holds each system's relaxation (the registry
:data:`~oracle.relaxations.RELAXATIONS`), :mod:`oracle.search` the program build and its searches.

The unicycle's relaxation keeps what is linear about the unicycle and drops the rest:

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
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from control.problem import ControlProblem
from oracle.config import ENCODINGS, RelaxationConfig  # noqa: F401  (importable from here too)
from oracle.milp import LIMIT_STATUS, solve
from oracle.relaxations import LINEAR, RELAXATIONS, SystemRelaxation, relaxation_for
from oracle.result import OracleStatus
from oracle.search import Program, Witness, program, witness, witness_inside
from oracle.stl_milp import check_formula, encode, reads_circles
from specs.spec import Spec
from stl.shapes import Region
from stl.syntax import Compare, Formula

__all__ = ["BOUND_MARGIN", "ENCODINGS", "LIMIT_STATUS", "LINEAR", "RELAXATIONS", "RelaxationConfig",
           "RelaxationResult", "SystemRelaxation", "Witness", "milp_robustness", "prove_infeasible",
           "relaxation_bound", "relaxation_for"]

#: Added to the solver's bound on the optimum (covers feasibility/integrality tolerances). Part of
#: the soundness argument (module docstring), not a tuning knob: a proof needs the solver's optimum
#: at most ``-BOUND_MARGIN``.
BOUND_MARGIN = 1e-5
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
    """the program encodes the system and the formula exactly (a linear system, no circle): its
    optimum is the best robustness. A circle's value is bounded by polygons (:mod:`oracle.stl_milp`),
    so with one the optimum is only an upper bound (a witness, re-simulated, is still one)"""
    witness: Witness | None = None
    """an exact program's optimal controls when, re-simulated, they are a witness (exact
    robustness > 0 within the state bounds); None otherwise"""

    @property
    def controls(self) -> np.ndarray | None:
        """(T, m) the witness's controls, or None"""
        return None if self.witness is None else self.witness.controls

    @property
    def states(self) -> np.ndarray | None:
        """(T+1, n) their numpy re-simulation, or None"""
        return None if self.witness is None else self.witness.states

    @property
    def robustness(self) -> float | None:
        """the exact robustness of ``states``, or None"""
        return None if self.witness is None else self.witness.robustness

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
        return self.witness is not None


# ------------------------------------------------------------ API ----


def relaxation_bound(spec: Spec, problem: ControlProblem = ControlProblem(), config: RelaxationConfig = RelaxationConfig(),
                     start: np.ndarray | None = None) -> RelaxationResult:
    """Upper-bound the best robustness a controller of ``problem`` (from ``spec.x0`` where it has
    one) can reach on ``spec``.

    ``INFEASIBLE`` only with a proof (the program's bound is ``<= 0``). For a linear system the
    program is exact: its optimal controls, when re-simulated they have exact robustness > 0
    within the state bounds, come back as a witness (``controls``, ``states``, ``robustness``;
    where the optimum sits on a state bound and the re-simulation leaves it by a rounding
    error, the states are moved inside: first by LPs, the program with its solution's binaries
    fixed and the states ``config.polish_margins`` inside, and where they give no witness while the
    solution's robustness is > 0, by solving the program once more with them
    ``config.witness_margin`` inside; a solution at <= 0 is no rounding error away from a witness).
    ``config.time_limit_s`` is HiGHS's limit per solve (the LPs take milliseconds), so a call takes up
    to twice it where the second solve runs. A solve stopped there gives ``UNKNOWN`` with HiGHS's
    dual bound as ``upper_bound`` (:attr:`RelaxationResult.proven_bound`), and a witness where its
    incumbent is one.
    ``start`` (T, m): controls to start an exact program's search from (a MIP start: the
    program with the controls fixed to them, clipped to their bounds, gives HiGHS its first
    incumbent, however poor its robustness; :func:`oracle.certify.certify` hands it the NLP's
    best point). A start outside the state bounds is dropped; relaxations (the unicycle) take none.
    Usage errors (unknown region, horizon > T, a predicate on a state component the system
    lacks, a system with no relaxation, a start of the wrong shape, a config that is not a
    RelaxationConfig) raise ValueError; solver trouble gives status ``UNKNOWN``.
    """
    regs = check_formula(spec, problem.system.state_dim, problem.system.kind)
    problem, formula = spec.started(problem), spec.formula
    system = problem.system
    problem.check_horizon(formula)
    dynamics = relaxation_for(system)
    if not isinstance(config, RelaxationConfig):
        raise ValueError(f"config must be a RelaxationConfig, got {type(config).__name__}")
    start = _checked_start(start, problem, dynamics.exact)
    exact = dynamics.exact and not reads_circles(formula, regs)  # the optimum is the best robustness
    lo, hi = dynamics.bounds(problem, config.polygon_sides)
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
    prog = program(formula, regs, problem, dynamics, lo, hi, config, start)
    return _verdict(formula, regs, problem, dynamics, prog, lo, hi, config)


def _checked_start(start: np.ndarray | None, problem: ControlProblem, exact: bool) -> np.ndarray | None:
    """``start`` as a float array (T, m), or ValueError for a bad shape or a start on a relaxation."""
    if start is None:
        return None
    system = problem.system
    start = np.asarray(start, dtype=np.float64)
    if start.shape != (problem.T, system.control_dim) or not np.isfinite(start).all():
        raise ValueError(f"start must be finite controls of shape ({problem.T}, {system.control_dim}), "
                         f"got shape {start.shape}")
    if not exact:
        raise ValueError(f"a start needs an exact program; {type(system).__name__}'s is a relaxation")
    return start


def _verdict(formula: Formula, regs: Mapping[str, Region], problem: ControlProblem, dynamics: SystemRelaxation,
             prog: Program, lo: np.ndarray, hi: np.ndarray, config: RelaxationConfig) -> RelaxationResult:
    """The solved program as a result: a proof, a bound, an exact program's witness (moved inside
    the state bounds where it sits on one, :func:`oracle.search.witness_inside`)."""
    controls = dynamics.exact  # the program has the controls: its point, re-simulated, may be a witness
    exact = controls and not reads_circles(formula, regs)  # ... and its optimum is the best robustness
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
    found = witness(formula, regs, problem, prog.controls) if controls else None
    if controls and found is None and problem.has_state_bounds and prog.controls is not None:
        found, more = witness_inside(formula, regs, problem, dynamics, prog, lo, hi, config)  # the optimum on a bound
        elapsed += more
    if status != "optimal":
        return RelaxationResult(OracleStatus.UNKNOWN, upper, elapsed, status,
                                f"solver stopped ({status}) with bound {upper:.6g} > 0", n_bin, n_rows, exact, found)
    if exact:
        note = ("the exact program's optimum, re-simulated, is a witness" if found is not None else
                "the exact program reaches it, but its controls re-simulated give no witness (tolerances)")
        return RelaxationResult(OracleStatus.FEASIBLE, upper, elapsed, status,
                                f"best robustness {bound:.6g} > 0: {note}", n_bin, n_rows, exact, found)
    why = "its circles bounded by polygons" if controls else "a relaxation"
    return RelaxationResult(OracleStatus.FEASIBLE, upper, elapsed, status,
                            f"the program ({why}) reaches robustness {bound:.6g} > 0: an upper bound, not a proof",
                            n_bin, n_rows, exact, found)


def prove_infeasible(spec: Spec, problem: ControlProblem = ControlProblem(), **kwargs: Any) -> bool:
    """True only when :func:`relaxation_bound` proves no controller reaches robustness > 0."""
    return relaxation_bound(spec, problem, **kwargs).proved_infeasible


def milp_robustness(spec: Spec, states: Any, encoding: str = "exact", sense: str = "max", slack: float = 1.0,
                    time_limit_s: float = 60.0) -> float:
    """The MILP encoding's root robustness with the states fixed to ``states`` (T+1, 2 or 3).

    For testing the encoding against :func:`stl.robustness`: no dynamics, no horizon check
    (windows past the end are cut, as in the exact semantics). ``sense='min'`` minimises the
    root instead (with ``encoding='exact'`` both must give the exact value). Variable bounds
    are the given states ``+- slack``, so big-M constants are exercised, not degenerate.
    Raises RuntimeError when the solver gives no optimum. A circle's value there is its polygon
    bound (:mod:`oracle.stl_milp`, Circles), not the exact one.
    """
    regs = check_formula(spec)
    formula = spec.formula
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
