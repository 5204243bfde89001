"""A synthesis problem (:class:`ControlProblem`): a system, a horizon, a workspace, optional
state bounds, a start distribution and a disturbance; problem files: :mod:`control.files`."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, Sequence

import numpy as np

from control.systems import HORIZON, System, Unicycle
from control.uncertainty import Disturbance, StartBox
from stl.syntax import Formula


@dataclass(frozen=True)
class ControlProblem:
    """A synthesis problem: a system (with its start ``system.x0``), a horizon T (T controls,
    T+1 states), the workspace the specifications' regions live in, optional hard state
    bounds, and optionally a start distribution (x0 drawn per specification; ``system.x0`` then
    is its centre) and a disturbance. The defaults are the paper's problem; :mod:`control.problem`
    reads one from a file.
    """

    system: System = field(default_factory=Unicycle)
    T: int = HORIZON
    workspace: tuple[float, float, float, float] = (0.0, 5.0, 0.0, 5.0)
    x_min: tuple[float, ...] | None = None
    """per state component, -inf for none; None: no lower bounds at all"""
    x_max: tuple[float, ...] | None = None
    """per state component, +inf for none; None: no upper bounds at all"""
    start: StartBox | None = None
    """the start distribution; None: always ``system.x0``"""
    disturbance: Disturbance | None = None
    """the additive disturbance after each step; None: none (the nominal model)"""

    def starting_at(self, x0: Sequence[float]) -> "ControlProblem":
        """This problem with the system's start replaced by ``x0`` (n,) (one draw of ``start``: the
        oracle certifies the pair (x0, phi) on it); ValueError unless x0 has n finite entries."""
        start = tuple(float(v) for v in np.asarray(x0, dtype=np.float64).reshape(-1))
        if len(start) != self.system.state_dim or not all(math.isfinite(v) for v in start):
            raise ValueError(f"x0 must be {self.system.state_dim} finite numbers (one per state component), "
                             f"got {list(start)}")
        return replace(self, system=replace(self.system, x0=start))

    def check_horizon(self, phi: Formula) -> None:
        """Synthesis needs the whole formula decided within T steps."""
        if phi.horizon > self.T:  # (robustness of a given trajectory cuts windows at its end instead)
            raise ValueError(f"formula horizon {phi.horizon} exceeds the problem horizon T = {self.T} (synthesis "
                             f"needs horizon <= T; only study check cuts windows at a trajectory's end): {phi}")

    @property
    def has_state_bounds(self) -> bool:
        return self.x_min is not None or self.x_max is not None

    def state_bounds(self, inside: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """(n,) lower and upper state bounds, +-inf where there are none; ``inside``: each finite
        bound moved this far inwards, relative to max(1, |bound|) (a solver's tolerance margin)."""
        n = self.system.state_dim
        lo = np.full(n, -np.inf) if self.x_min is None else np.asarray(self.x_min, dtype=np.float64)
        hi = np.full(n, np.inf) if self.x_max is None else np.asarray(self.x_max, dtype=np.float64)
        if inside:
            lo = lo + inside * np.maximum(1.0, np.abs(np.where(np.isfinite(lo), lo, 0.0)))
            hi = hi - inside * np.maximum(1.0, np.abs(np.where(np.isfinite(hi), hi, 0.0)))
        return lo, hi

    def bound_violation(self, states: Any) -> float:
        """How far states (..., n) leave the state bounds (0.0 inside them, or without bounds)."""
        if not self.has_state_bounds:
            return 0.0
        x = np.asarray(states, dtype=np.float64)
        lo, hi = self.state_bounds()
        return float(max(np.max(lo - x, initial=0.0), np.max(x - hi, initial=0.0)))

    def _margin_terms(self, states: Any, cat: Any, as_array: Any) -> Any:
        """(B, M) every finite state bound's margin at steps 1..T (x_0 is given) of ``states``
        (B, T+1, n), with the array library's ``cat`` and ``as_array`` (numpy or torch)."""
        lo, hi = self.state_bounds()
        lo_i, hi_i = np.flatnonzero(np.isfinite(lo)), np.flatnonzero(np.isfinite(hi))
        b = states.shape[0]
        return cat([(states[:, 1:, lo_i] - as_array(lo[lo_i])).reshape(b, -1),
                    (as_array(hi[hi_i]) - states[:, 1:, hi_i]).reshape(b, -1)], 1)

    def bound_margins(self, states: np.ndarray) -> np.ndarray:
        """(B,) each rollout's (B, T+1, n) smallest margin to the finite state bounds over steps
        1..T (x_0 is given): negative outside them, +inf without any."""
        x = np.asarray(states, dtype=np.float64)
        m = self._margin_terms(x, np.concatenate, np.asarray)
        return m.min(1) if m.shape[1] else np.full(len(x), np.inf)

    def smooth_within_bounds(self, rho: Any, states: Any, beta: float) -> Any:
        """The state bounds as one more smooth conjunct: (B,) the log-sum-exp minimum (temperature
        ``beta``) of ``rho`` (B,) and every finite bound margin of ``states`` (B, T+1, n) over steps
        1..T, as torch tensors; ``rho`` itself without bounds."""
        import torch

        m = self._margin_terms(states, torch.cat,
                               lambda v: torch.as_tensor(v, dtype=states.dtype, device=states.device))
        if not m.shape[1]:
            return rho
        return -torch.logsumexp(-beta * torch.cat([rho[:, None], m], 1), 1) / beta

    def admits(self, states: Any) -> bool:
        """Whether a trajectory respects the state bounds (always, without bounds)."""
        return self.bound_violation(states) == 0.0
