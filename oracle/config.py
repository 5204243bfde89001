"""The oracle's options objects: every tuning knob of the NLP (:class:`NLPConfig`) and of the MILP
(:class:`RelaxationConfig`), passed in, never a module global that callers overwrite."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class NLPConfig:
    """How the NLP oracle solves (defaults: the prototype's measured choices)."""

    betas: tuple[float, ...] = (5.0, 50.0)
    """Temperature continuation; each solve warm-starts the next."""
    tol: float = 1e-4
    """IPOPT ``tol``."""
    max_iter: int = 300
    """IPOPT iterations per solve."""
    restarts: int = 4
    """Random restarts tried (uniform within the control bounds) when a start fails to certify."""
    time_limit_s: float = 5.0
    """IPOPT wall-time limit per solve."""
    call_time_limit_s: float = 30.0
    """No new solve starts once a call has run this long."""
    seed: int = 0
    """Seed of the restarts' Generator when ``solve`` is given none."""
    parametric: bool = True
    """Reuse one NLP per structure (windows as parameters); False builds per literal formula."""
    max_cached: int = 256
    """Built NLPs kept (least recently used dropped)."""
    stop_at_witness: bool = True
    """Certify mode (``best=False``) stops at the first verified witness: the first guess is
    judged before IPOPT runs and every IPOPT iterate after (an iteration callback). Witnesses
    come sooner and with less robustness. False: every solve runs to IPOPT's convergence (the
    path before #14)."""
    long_horizon: int = 32
    """Horizons T above this are long: IPOPT approximates the Hessian (L-BFGS) instead of CasADi
    building it (at T = 64 the exact Hessian of the parametric windows took most of a call), the
    first guess is judged before the NLP is built, and the default guess steers a linear system towards the formula's regions (:mod:`oracle.guess`).
    Horizons up to it (the paper's T = 16) keep the exact Hessian and the old guesses."""

    def __post_init__(self) -> None:
        if not self.betas or any(not b > 0 for b in self.betas):
            raise ValueError(f"betas must be positive, got {self.betas!r}")
        if self.restarts < 0 or self.max_iter < 0:
            raise ValueError("restarts and max_iter must be >= 0")
        if self.long_horizon < 0:
            raise ValueError(f"long_horizon must be >= 0, got {self.long_horizon}")


#: The STL encodings of :mod:`oracle.stl_milp` (the choices of ``RelaxationConfig.encoding``).
ENCODINGS = ("monotone", "exact")


@dataclass(frozen=True)
class RelaxationConfig:
    """Every tuning knob of the MILP (:func:`oracle.relaxation.relaxation_bound`); the defaults are the committed ones."""

    polygon_sides: int = 16
    """N of the N-gon that relaxes the unicycle's position step (>= 3; linear systems ignore it)"""
    circle_sides: int = 16
    """N of the N-gons that bound a circle's value ``r - |q - c|`` (>= 3; :mod:`oracle.stl_milp`, Circles):
    more sides, a tighter bound and more binaries under a negation"""
    encoding: str = "monotone"
    """the STL encoding (:data:`ENCODINGS`): ``monotone`` writes only the side the objective pushes against"""
    time_limit_s: float = 60.0
    """HiGHS's wall-time limit per solve (s); an exact program's witness retry is a second solve"""
    witness_margin: float = 1e-6
    """an exact program's witness retry keeps the states this far inside their bounds (relative)"""
    polish_margins: tuple[float, ...] = (1e-6, 1e-4)
    """the witness retry's LPs move the states this far inside (relative), in turn: the first is the
    retry's own margin; the second covers a solver's residual on a dynamics row, which the
    re-simulation carries forward (about T^2 times it in a double integrator's position)"""
    target_gap: float = 5e-4
    """an exact program first looks only for points within this of its linear relaxation's bound (and
    stops at the first one: it is within this of the optimum); where there is none, the full search.
    Half of :data:`oracle.certify.OPTIMALITY_GAP`, so that such a point, after the witness polish
    (up to ~2.5e-4), still counts as the optimum there and the NLP is skipped"""
    coarse_grids: tuple[int, ...] = (3, 2)
    """the targeted search first tries the program restricted to each of these time grids in turn
    (:func:`oracle.stl_milp.coarsened`: every 3rd step, then every 2nd); () for none. Chosen on
    instances drawn apart from the committed scenarios (``results/scenarios/coarse/``), where (3, 2),
    (4, 2) and (4, 3, 2) tie"""
    coarse_time_share: float = 0.05
    """each coarse program runs for at most this share of ``time_limit_s``"""
    coarse_cut_pool: int = 100
    """HiGHS's cut pool soft limit on the coarse programs"""

    def __post_init__(self) -> None:
        if self.encoding not in ENCODINGS:
            raise ValueError(f"encoding must be one of {ENCODINGS}, got {self.encoding!r}")
        if isinstance(self.polygon_sides, bool) or not isinstance(self.polygon_sides, int) or self.polygon_sides < 3:
            raise ValueError(f"polygon_sides must be an integer >= 3, got {self.polygon_sides!r}")
        if isinstance(self.circle_sides, bool) or not isinstance(self.circle_sides, int) or self.circle_sides < 3:
            raise ValueError(f"circle_sides must be an integer >= 3, got {self.circle_sides!r}")
        if not _positive(self.time_limit_s):
            raise ValueError(f"time_limit_s must be a positive number of seconds, got {self.time_limit_s!r}")
        margins = (self.witness_margin, self.target_gap, *self.polish_margins)
        if not all(_positive(m) or m == 0 for m in margins):
            raise ValueError(f"margins and gaps must be numbers >= 0, got {margins!r}")
        if not all(isinstance(g, int) and not isinstance(g, bool) for g in self.coarse_grids):
            raise ValueError(f"coarse_grids must be integers (steps), got {self.coarse_grids!r}")
        if not (_positive(self.coarse_time_share) and self.coarse_time_share <= 1):
            raise ValueError(f"coarse_time_share must be in (0, 1], got {self.coarse_time_share!r}")
        if isinstance(self.coarse_cut_pool, bool) or not isinstance(self.coarse_cut_pool, int) \
                or self.coarse_cut_pool < 1:
            raise ValueError(f"coarse_cut_pool must be a positive integer, got {self.coarse_cut_pool!r}")


def _positive(x: Any) -> bool:
    return not isinstance(x, bool) and isinstance(x, (int, float)) and x > 0
