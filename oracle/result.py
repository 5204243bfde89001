"""What every oracle solve returns: a status enum and a frozen result object (never a tuple)."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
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
    """A proven upper bound on the best robustness (the MILP relaxation), if any."""
    extras: dict[str, Any] = field(default_factory=dict)
    """Anything else worth recording (beta reached, build time, ...); JSON-serialisable."""

    @property
    def certified(self) -> bool:
        return self.status is OracleStatus.FEASIBLE

    def to_json(self) -> dict[str, Any]:
        """The ``study solve --json`` object (README, CLI) plus extras (non-finite numbers become null)."""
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
