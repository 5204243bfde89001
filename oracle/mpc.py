"""The oracle as online MPC: at every step the NLP re-plans the remaining controls from the
measured state, the past fixed (shrinking horizon).

One parametric NLP per formula structure, the NLP oracle's own (:func:`oracle.nlp_build._build` with
``disturbed``): x_0 and a disturbance W (T, n) are parameters, x_{k+1} = f(x_k, u_k) + W_k. At
step t the realised disturbances W_k = x_{k+1} - f(x_k, u_k) of the steps taken so far and the
applied controls (fixed by equal bounds) make the NLP's trajectory the measured one up to x_t;
after it W = 0, the nominal model. Each re-plan is one IPOPT solve of smooth robustness at one
temperature, warm-started from the previous plan and its multipliers, within a wall-time budget;
the first step starts from the given plan (the certified one). Its controls are applied as
clipped to the bounds; a solve that fails keeps the previous plan.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

import stl
from control.problem import ControlProblem
from control.systems import NUMPY, rollout
from oracle.nlp import NLPConfig
from oracle.nlp_build import _build, _BuiltNLP, circle_names, region_parameters, skeleton, structure_key
from stl.regions import regions_for
from stl.shapes import Region
from stl.syntax import Formula


@dataclass(frozen=True)
class MPCConfig:
    """How the MPC re-plans."""

    beta: float = 10.0
    """Temperature of the smooth robustness every re-plan maximises."""
    step_budget_s: float = 0.05
    """IPOPT wall-time limit per re-plan (seconds)."""
    max_iter: int = 100
    """IPOPT iterations per re-plan."""
    tol: float = 1e-4
    """IPOPT ``tol``."""

    def __post_init__(self) -> None:
        if not (self.beta > 0 and self.step_budget_s > 0 and self.max_iter >= 1 and self.tol > 0):
            raise ValueError(f"MPCConfig needs beta, step_budget_s, tol > 0 and max_iter >= 1, got {self}")


@dataclass(frozen=True)
class MPCEpisode:
    """One closed-loop episode. Shapes: controls (T, m) applied, states (T+1, n) realised,
    step_s (T,) each re-plan's wall time; ``robustness`` exact, of ``states``."""

    controls: np.ndarray
    states: np.ndarray
    robustness: float
    step_s: np.ndarray
    failed_solves: int


class ShrinkingHorizonMPC:
    """Runs episodes; keeps one built NLP per formula structure and problem."""

    def __init__(self, config: MPCConfig = MPCConfig()) -> None:
        self.config = config
        self._nlp = NLPConfig(betas=(config.beta,), tol=config.tol, max_iter=config.max_iter,
                              time_limit_s=config.step_budget_s, stop_at_witness=False)
        self._cache: dict[tuple[str, ControlProblem, frozenset[str]], _BuiltNLP] = {}

    def _get(self, phi: Formula, problem: ControlProblem, circles: frozenset[str]) -> _BuiltNLP:
        key = (structure_key(phi), problem, circles)
        if key not in self._cache:
            self._cache[key] = _build(phi, problem, self._nlp, disturbed=True, circles=circles)
        return self._cache[key]

    def replanner(self, formula: Formula | str, regions: Mapping[str, Sequence[float]] | None,
                  problem: ControlProblem, x0: np.ndarray, plan: np.ndarray) -> "Replanner":
        """One episode's re-plans from ``x0`` (n,), starting from ``plan`` (T, m)."""
        return Replanner(self, formula, regions, problem, x0, plan)

    def episode(self, formula: Formula | str, regions: Mapping[str, Sequence[float]] | None,
                problem: ControlProblem, x0: np.ndarray, noise: np.ndarray, plan: np.ndarray) -> MPCEpisode:
        """Run one episode from ``x0`` (n,) under ``noise`` (T, n) (w_t after step t), starting from
        ``plan`` (T, m)."""
        rp = self.replanner(formula, regions, problem, x0, plan)
        system, T = problem.system, problem.T
        states, applied, step_s = [rp.x0], [], np.zeros(T)
        for t in range(T):
            t0 = time.perf_counter()
            u = rp.replan(np.stack(states), applied)[t]
            step_s[t] = time.perf_counter() - t0
            # ---- apply u_t; the plant adds w_t ----
            applied.append(u)
            x = np.array(system.step(tuple(states[-1]), tuple(u), NUMPY), dtype=np.float64)
            states.append(x + noise[t])
        traj = np.stack(states)
        return MPCEpisode(np.stack(applied), traj, float(stl.robustness(rp.phi, traj, rp.regions)), step_s, rp.failed)


class Replanner:
    """The re-plans of one episode, one step at a time (:meth:`ShrinkingHorizonMPC.replanner`): each
    fixes the applied controls, takes the realised disturbances from the measured states, and
    re-solves the rest warm-started from the last plan (or a given one) and its multipliers."""

    def __init__(self, mpc: ShrinkingHorizonMPC, formula: Formula | str, regions: Mapping[str, Sequence[float]] | None,
                 problem: ControlProblem, x0: np.ndarray, plan: np.ndarray) -> None:
        self.phi = stl.parse(formula) if isinstance(formula, str) else formula
        problem.check_horizon(self.phi)
        self.regions: dict[str, Region] = regions_for(self.phi, regions)
        self.problem = problem
        system = problem.system
        self.built = built = mpc._get(self.phi, problem, circle_names(self.regions))
        _, bounds = skeleton(self.phi)
        self.p_head = [mpc.config.beta, *(v for ab in bounds for v in ab),
                       *(v for k in built.regions for v in region_parameters(self.regions[k]))]
        self.u_lo, self.u_hi = np.asarray(system.u_min, float), np.asarray(system.u_max, float)
        self.x0 = np.asarray(x0, np.float64)
        self.plan = np.clip(np.asarray(plan, np.float64), self.u_lo, self.u_hi)
        self.lam_x, self.lam_g = np.zeros(built.lbx.shape), np.zeros(built.n_g)
        self.failed = 0

    def replan(self, states: np.ndarray, applied: Sequence[np.ndarray], guess: np.ndarray | None = None) -> np.ndarray:
        """The plan (T, m) from step t = len(applied) on, given the measured states (t+1, n) and the
        applied controls (t of (m,)); ``guess`` (T, m): warm-start the remaining controls from it
        instead of the last plan. A failed solve keeps the last plan (counted in ``failed``)."""
        built, system, T = self.built, self.problem.system, self.problem.T
        m, n, t = system.control_dim, system.state_dim, len(applied)
        states = np.asarray(states, np.float64)
        if t:
            self.plan[:t] = np.asarray(applied, np.float64)
        if guess is not None:
            self.plan[t:] = np.clip(np.asarray(guess, np.float64)[t:], self.u_lo, self.u_hi)
        w_real = np.zeros((T, n))
        for k in range(t):  # the realised disturbances: measured minus the nominal step
            w_real[k] = states[k + 1] - np.array(system.step(tuple(states[k]), tuple(self.plan[k]), NUMPY), np.float64)
        # ---- the past fixed: applied controls by equal bounds, realised disturbances as parameters ----
        lbx, ubx = built.lbx.copy(), built.ubx.copy()
        for j in range(m):  # vec(U) is column-major: control j's T entries in a row
            lbx[j * T:j * T + t] = ubx[j * T:j * T + t] = self.plan[:t, j]
        p = np.concatenate([self.p_head, self.x0, w_real.ravel()])
        traj = rollout(system, self.plan, self.x0, w_real)
        w0 = np.concatenate([self.plan.T.ravel(), traj[1:].T.ravel()])
        zeros_g = np.zeros(built.n_g)
        try:
            sol = built.solver(x0=w0, p=p, lbx=lbx, ubx=ubx, lbg=zeros_g, ubg=zeros_g, lam_x0=self.lam_x,
                               lam_g0=self.lam_g)
            w = np.asarray(sol["x"], dtype=float).ravel()
            ok = bool(np.isfinite(w).all())
        except Exception:  # a failed re-plan keeps the previous plan
            ok = False
        if ok:
            self.plan = np.concatenate([self.plan[:t], np.clip(w[:T * m].reshape(m, T).T, self.u_lo, self.u_hi)[t:]])
            self.lam_x = np.asarray(sol["lam_x"], dtype=float).ravel()
            self.lam_g = np.asarray(sol["lam_g"], dtype=float).ravel()
        else:
            self.failed += 1
        return self.plan.copy()
