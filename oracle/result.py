"""What every oracle solve returns: a status enum and a frozen result object (never a tuple)."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Any

import numpy as np


class OracleStatus(str, enum.Enum):
    """``feasible`` needs a witness, ``infeasible`` a proof; anything else is ``unknown``."""

    FEASIBLE = "feasible"
    INFEASIBLE = "infeasible"
    UNKNOWN = "unknown"


def _finite_or_none(v: float | None) -> float | None:
    return None if v is None or not math.isfinite(v) else float(v)


@dataclass(frozen=True)
class NLPDiagnostics:
    """How the NLP's answer was made (recorded, not used by any decision)."""

    build_time_s: float
    """seconds spent building the NLP this call used (0 where it was cached)"""
    structure: str
    """the formula's structure key (:func:`oracle.nlp.structure_key`): the built NLP it shares"""
    screen_build_time_s: float | None = None
    """seconds spent building the witness screen, None where the call had none"""


@dataclass(frozen=True)
class RelaxationSummary:
    """The MILP relaxation's verdict as one oracle call saw it (:class:`oracle.relaxation.RelaxationResult`)."""

    status: OracleStatus
    time_s: float
    """seconds over every MILP solve of the call"""
    reason: str
    solver_status: str
    """HiGHS's status (``optimal``, ``user_limit``, ...)"""
    exact: bool = False
    """the program encodes the system exactly (a linear system)"""


@dataclass(frozen=True)
class OracleResult:
    """One oracle answer for one specification.

    Shapes: ``controls`` (T, m), ``states`` (T+1, n) for the problem's system (the unicycle:
    ``[v, omega]`` and ``[q_x, q_y, theta]``), the numpy re-simulation of ``controls`` from
    ``x_0`` (so they are always consistent).
    """

    status: OracleStatus
    robustness: float | None = None
    """Exact robustness of ``states`` (stl.robustness); None when no trajectory came back."""
    smooth_robustness: float | None = None
    """The NLP's objective (log-sum-exp robustness at the last beta solved)."""
    controls: np.ndarray | None = None
    states: np.ndarray | None = None
    solve_time_s: float = 0.0
    """Wall time of the whole call, building included."""
    iterations: int = 0
    """IPOPT iterations summed over every solve of the call."""
    starts: int = 0
    """Initial guesses tried (1 = the default or given guess only)."""
    solver_status: str = ""
    """IPOPT's return status of the solve that produced ``controls``."""
    reason: str = ""
    """Why the status is ``unknown`` (a crash, NaN, time-out, no witness); '' otherwise."""
    upper_bound: float | None = None
    """A proven upper bound on the best robustness (the MILP relaxation, or the ceiling), if any."""
    bound_from: str | None = None
    """``ceiling``: ``upper_bound`` is the regions' ceiling (:func:`stl.ceiling.robustness_ceiling`),
    which the witness is within :data:`oracle.certify.OPTIMALITY_GAP` of, so the relaxation was
    not run; None otherwise."""
    nlp: NLPDiagnostics | None = None
    """How the NLP ran; None where it did not (or crashed)."""
    best_start: int | None = None
    """The start (0 = the first guess) that produced ``controls``; None where no NLP solve finished."""
    beta: float | None = None
    """The beta of the solve that produced ``controls``; None for a guess that needed no solve."""
    witness_from: str | None = None
    """Where the witness came from: ``guess``, ``iterate`` (a solve stopped there), ``solution``
    (the NLP's) or ``milp`` (an exact MILP's); None without one."""
    relaxation: RelaxationSummary | None = None
    """The MILP relaxation's verdict; None where it did not run."""
    nlp_skipped: bool = False
    """An exact MILP settled the spec before the NLP ran."""
    milp_start: str | None = None
    """``nlp``: the exact MILP started from the NLP's best point (a MIP start); None otherwise."""

    @property
    def certified(self) -> bool:
        return self.status is OracleStatus.FEASIBLE

    def to_json(self) -> dict[str, Any]:
        """The ``study solve --json`` object (README, CLI) plus :attr:`extras` (non-finite numbers become null)."""
        out: dict[str, Any] = {
            "status": self.status.value,
            "robustness": _finite_or_none(self.robustness),
            "solve_time_s": float(self.solve_time_s),
            "controls": [] if self.controls is None else np.asarray(self.controls, dtype=float).tolist(),
            "states": [] if self.states is None else np.asarray(self.states, dtype=float).tolist(),
            "smooth_robustness": _finite_or_none(self.smooth_robustness),
            "iterations": int(self.iterations),
            "starts": int(self.starts),
            "solver_status": self.solver_status,
            "reason": self.reason,
            "upper_bound": _finite_or_none(self.upper_bound),
        }
        out.update(self.extras)
        return out

    @property
    def extras(self) -> dict[str, Any]:
        """The diagnostics fields as the JSON object's extra keys (``nlp_skipped``, ``build_time_s``,
        ``structure``, ``screen_build_time_s``, ``beta``, ``best_start``, ``witness_from``,
        ``relaxation_status``, ``relaxation_time_s``, ``relaxation_reason``, ``relaxation_solver_status``,
        ``relaxation_exact``, ``milp_start``, ``bound_from``), each only where it applies."""
        out: dict[str, Any] = {}
        if self.nlp_skipped:
            out["nlp_skipped"] = True
        if self.nlp is not None:
            out.update(build_time_s=self.nlp.build_time_s, structure=self.nlp.structure)
            if self.nlp.screen_build_time_s is not None:
                out["screen_build_time_s"] = self.nlp.screen_build_time_s
        if self.best_start is not None:
            out.update(beta=self.beta, best_start=self.best_start)
        if self.witness_from is not None:
            out["witness_from"] = self.witness_from
        if self.relaxation is not None:
            r = self.relaxation
            out.update(relaxation_status=r.status.value, relaxation_time_s=r.time_s, relaxation_reason=r.reason,
                       relaxation_solver_status=r.solver_status)
            if r.exact:
                out["relaxation_exact"] = True
        if self.milp_start is not None:
            out["milp_start"] = self.milp_start
        if self.bound_from is not None:
            out["bound_from"] = self.bound_from
        return out
