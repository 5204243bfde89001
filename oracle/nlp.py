"""The NLP oracle: maximise smooth robustness over the controls with IPOPT, then certify exactly.

One parametric NLP is built per formula *structure* (the formula with its F/G interval
bounds abstracted; region names kept) and reused: the windows, the region boxes and the
temperature beta are NLP parameters. Multiple shooting: the variables are the controls
U (T, m) and the states X_1..X_T (T, n), tied by X_{k+1} = step(X_k, U_k) with the
system's own ``step`` (CasADi math). A solve is a beta continuation (default 5 then 50,
each warm-started from the previous solution and multipliers); after every IPOPT solve
the controls are clipped to the bounds, re-simulated in numpy and judged with the exact
semantics. ``feasible`` only with that witness; this oracle never says ``infeasible``
(that needs the relaxation's proof); everything else, crashes included, is ``unknown``.

Certifying (``best=False``) needs a witness, not an optimum: with
``NLPConfig.stop_at_witness`` (the default) the first guess of every start is judged
before any IPOPT solve, and an IPOPT iteration callback screens every iterate (the exact
robustness of the clipped controls' rollout, one CasADi function per structure) and stops
the solve at the first one above 0. The point the solve returns is then judged by the same
numpy check as every other solution, so the screen only decides where to stop, never what
is certified. IPOPT converges in a median of about 30 iterations; a witness shows up
within the first few (`benchmarks/bench_oracle.py`). ``best=True`` runs every solve to
convergence on both paths, with the same iterates.

A problem with a start distribution (``ControlProblem.start``) is certified from one start per
call: the caller passes ``problem.starting_at(x0)``. Its NLPs take x_0 as n more parameters
(after the boxes), so one build serves every start (the cache key is the problem with its start
at the box's centre); a problem without one keeps x_0 a constant, as before.
"""

from __future__ import annotations

import math
import time
from collections import OrderedDict
from typing import Any, Callable

import numpy as np

import stl
from control.problem import ControlProblem
from control.systems import Unicycle, rollout
from oracle.config import NLPConfig
from oracle.guess import steered_guess
from oracle.nlp_build import (  # noqa: F401 (SLOT_MARK, STATE_MARGIN: re-exported)
    SLOT_MARK,
    STATE_MARGIN,
    _build,
    _build_key,
    _build_screen,
    _BuiltNLP,
    circle_names,
    region_parameters,
    skeleton,
    structure_key,
)
from oracle.result import NLPDiagnostics, OracleResult, OracleStatus
from specs.spec import Spec
from stl.measures import max_state_index, region_names
from stl.shapes import Region, region_centre
from stl.syntax import Formula

# --------------------------------------------------------------- oracle ----


class NLPOracle:
    """Solves one specification at a time, caching built NLPs per structure."""

    def __init__(self, config: NLPConfig = NLPConfig()) -> None:
        self.config = config
        self._cache: OrderedDict[tuple[str, ControlProblem, frozenset[str]], _BuiltNLP] = OrderedDict()
        self.builds = 0
        """NLPs built so far (cache misses)."""

    def clear_cache(self) -> None:
        self._cache.clear()

    def _get(self, phi: Formula, problem: ControlProblem, circles: frozenset[str] = frozenset()) -> _BuiltNLP:
        key = (structure_key(phi) if self.config.parametric else str(phi), _build_key(problem), circles)
        built = self._cache.get(key)
        if built is None:
            built = _build(phi, problem, self.config, circles=circles)
            self.builds += 1
            self._cache[key] = built
            while len(self._cache) > self.config.max_cached:
                self._cache.popitem(last=False)
        else:
            self._cache.move_to_end(key)
        return built

    def default_guess(self, spec: Spec, problem: ControlProblem) -> np.ndarray:
        """A deterministic (T, m) guess: turn once towards the centroid of the named regions, then
        drive at the speed that reaches it by T/2 (zero controls sit on a saddle: no gradient in omega).
        On a horizon above ``config.long_horizon``: the steer of :mod:`oracle.guess` (any system it can steer)."""
        system, T = problem.system, problem.T
        u = np.zeros((T, system.control_dim))
        names, regions = region_names(spec.formula), spec.regions_dict
        steered = steered_guess(spec.formula, regions, problem) if T > self.config.long_horizon else None
        if steered is not None:  # a long horizon: towards the goals (oracle.guess)
            return steered
        if not isinstance(system, Unicycle):  # no saddle at zero for these: the middle of the bounds
            return np.broadcast_to((np.asarray(system.u_min, float) + np.asarray(system.u_max, float)) / 2,
                                   (T, system.control_dim)).copy()
        if names:
            c = np.mean([region_centre(regions[k]) for k in names], axis=0)
            d = c - np.asarray(system.x0[:2])
            heading = math.atan2(d[1], d[0]) - system.x0[2]
            u[0, 1] = float(np.clip(heading / system.dt, -system.omega_max, system.omega_max))
            u[:, 0] = float(np.clip(np.hypot(*d) / (system.dt * max(T / 2, 1)), 0.1 * system.v_max, system.v_max))
        else:
            u[:, 0] = 0.5 * np.asarray(system.u_max)[0]
        return u

    def random_guess(self, problem: ControlProblem, rng: np.random.Generator) -> np.ndarray:
        """A restart's (T, m) guess: uniform within the control bounds."""
        system = problem.system
        return rng.uniform(np.asarray(system.u_min, dtype=float), np.asarray(system.u_max, dtype=float),
                           size=(problem.T, system.control_dim))

    def solve(
        self,
        spec: Spec,
        problem: ControlProblem = ControlProblem(),
        init_controls: np.ndarray | None = None,
        best: bool = False,
        starts: int | None = None,
        rng: np.random.Generator | int | None = None,
    ) -> OracleResult:
        """Search for a witness of ``spec`` on ``problem`` (from ``spec.x0`` where it has one).

        ``init_controls`` (T, m): the first guess (default :meth:`default_guess`). Random
        restarts follow while no witness is found. ``best``: run every beta of every start
        and keep the best exact robustness instead of stopping at the first witness (which,
        with ``config.stop_at_witness``, may be the guess itself or an IPOPT iterate).
        ``starts``: the number of starts (default 1 + config.restarts). Usage errors (a
        horizon beyond T, an unknown region, a state component the system lacks, a bad guess
        shape) raise ValueError; solver trouble never raises: it gives ``unknown`` with the reason.
        """
        t0 = time.perf_counter()
        if not isinstance(spec, Spec):
            raise ValueError(f"expected a specs.Spec, got {type(spec).__name__}")
        phi, regs, problem = spec.formula, spec.regions_dict, spec.started(problem)
        problem.check_horizon(phi)
        if max_state_index(phi) >= problem.system.state_dim:  # a usage error, not a solver crash
            raise ValueError(f"the formula reads state component {max_state_index(phi)}; the system has "
                             f"components 0..{problem.system.state_dim - 1} only")
        shape = (problem.T, problem.system.control_dim)
        if init_controls is not None:
            init_controls = np.asarray(init_controls, dtype=float)
            if init_controls.shape != shape:
                raise ValueError(f"init_controls must have shape {shape}, got {init_controls.shape}")
        n_starts = 1 + self.config.restarts if starts is None else int(starts)
        if n_starts < 1:
            raise ValueError(f"starts must be >= 1, got {starts}")
        gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(
            self.config.seed if rng is None else rng)  # never global random state
        try:
            return self._solve(spec, regs, problem, init_controls, best, n_starts, gen, t0)
        except Exception as exc:  # a crash must not kill a batch
            return OracleResult(OracleStatus.UNKNOWN, solve_time_s=time.perf_counter() - t0,
                                reason=f"solver crashed: {type(exc).__name__}: {exc}")

    def _solve(self, spec: Spec, regs: dict[str, Region], problem: ControlProblem,
               init: np.ndarray | None, best: bool, n_starts: int, gen: np.random.Generator,
               t0: float) -> OracleResult:
        cfg, phi = self.config, spec.formula
        system = problem.system
        if cfg.stop_at_witness and not best and problem.T > cfg.long_horizon:  # the guess before any build
            early = self._guess_witness(spec, problem, init, t0)
            if early is not None:
                return early
        built = self._get(phi, problem, circle_names(regs))
        _, bounds = skeleton(phi) if built.parametric else (None, [])
        p_tail = [v for ab in bounds for v in ab] + [v for k in built.regions for v in region_parameters(regs[k])]
        if problem.start is not None:  # the start is a parameter of the built NLP
            p_tail += [float(v) for v in system.x0]
        u_lo, u_hi = np.asarray(system.u_min, dtype=float), np.asarray(system.u_max, dtype=float)
        watch = built.watch
        stop_early = cfg.stop_at_witness and not best and watch is not None
        if stop_early and watch.screen is None:  # type: ignore[union-attr]
            ts = time.perf_counter()
            watch.screen = _build_screen(phi, problem, built.parametric, built.circles)  # type: ignore[union-attr]
            watch.screen_build_time_s = time.perf_counter() - ts  # type: ignore[union-attr]
        is_witness = _screen(watch, problem, np.array([cfg.betas[0], *p_tail]))  # beta is unused by the screen

        best_res: dict[str, Any] | None = None
        iterations, used, errors = 0, 0, []
        for i in range(n_starts):
            if time.perf_counter() - t0 > cfg.call_time_limit_s:
                errors.append(f"time-out: call ran past {cfg.call_time_limit_s} s")
                break
            used += 1
            if i == 0:
                u0 = self.default_guess(spec, problem) if init is None else np.clip(init, u_lo, u_hi)
            else:
                u0 = self.random_guess(problem, gen)
            states0 = rollout(system, u0)
            if stop_early:  # a guess that is already a witness needs no solve
                rob0 = float(stl.robustness(phi, states0, regs))
                if rob0 > 0 and problem.admits(states0):
                    best_res = {"robustness": rob0, "smooth_robustness": None, "controls": u0, "states": states0,
                                "solver_status": "", "beta": None, "start": i, "witness": "guess", "admitted": True}
                    break
            best_res, more = self._continuation(built, phi, regs, problem, u0, states0, i, p_tail, best_res,
                                                best, is_witness if stop_early else None, errors)
            iterations += more
            if best_res is not None and best_res["robustness"] > 0 and best_res["admitted"] and not best:
                break
        return _answer(built, phi, problem, best_res, iterations, used, errors, time.perf_counter() - t0)

    def _guess_witness(self, spec: Spec, problem: ControlProblem, init: np.ndarray | None,
                       t0: float) -> OracleResult | None:
        """The first guess as the answer where it is already a witness (exact robustness > 0 within the
        state bounds), before the NLP is built; None otherwise (the same guess is then start 0)."""
        system = problem.system
        u0 = self.default_guess(spec, problem) if init is None else \
            np.clip(init, np.asarray(system.u_min, dtype=float), np.asarray(system.u_max, dtype=float))
        states0 = rollout(system, u0)
        rob0 = float(stl.robustness(spec.formula, states0, spec.regions_dict))
        if not (rob0 > 0 and problem.admits(states0)):
            return None
        return OracleResult(OracleStatus.FEASIBLE, robustness=rob0, controls=u0, states=states0,
                            solve_time_s=time.perf_counter() - t0, starts=1, solver_status="",
                            nlp=NLPDiagnostics(0.0, structure_key(spec.formula)), best_start=0,
                            witness_from="guess")

    def _continuation(self, built: _BuiltNLP, phi: Formula, regs: dict[str, Region], problem: ControlProblem,
                      u0: np.ndarray, states0: np.ndarray, i: int, p_tail: list[float],
                      best_res: dict[str, Any] | None, best: bool, is_witness: Callable[[np.ndarray], bool] | None,
                      errors: list[str]) -> tuple[dict[str, Any] | None, int]:
        """Start ``i``'s beta continuation from the guess ``u0`` (T, m) with its rollout ``states0``:
        the best point so far (kept where none is better) and IPOPT's iterations. ``is_witness``: the
        iterate screen that stops a solve (None: every solve to convergence). Errors are appended."""
        system, T = problem.system, problem.T
        m = system.control_dim
        u_lo, u_hi = np.asarray(system.u_min, dtype=float), np.asarray(system.u_max, dtype=float)
        zeros_g = np.zeros(built.n_g)
        watch = built.watch
        iterations = 0
        w0 = np.concatenate([u0.T.ravel(), states0[1:].T.ravel()])
        lam_x, lam_g = np.zeros_like(w0), zeros_g
        for beta in self.config.betas:
            if is_witness is not None:
                watch.check = is_witness  # type: ignore[union-attr]
            try:
                sol = built.solver(x0=w0, p=np.array([beta, *p_tail]), lbx=built.lbx, ubx=built.ubx,
                                   lbg=zeros_g, ubg=zeros_g, lam_x0=lam_x, lam_g0=lam_g)
                stats = built.solver.stats()
            except Exception as exc:  # IPOPT or CasADi raising mid-solve
                errors.append(f"{type(exc).__name__}: {exc}")
                break
            finally:
                if watch is not None:
                    watch.check = None
            iterations += int(stats.get("iter_count", 0))
            status = str(stats.get("return_status", "unknown"))
            w = np.asarray(sol["x"], dtype=float).ravel()
            f = float(sol["f"])
            if not (np.isfinite(w).all() and math.isfinite(f)):
                errors.append(f"NaN in the solution at beta={beta} ({status})")
                break
            controls = np.clip(w[: T * m].reshape(m, T).T, u_lo, u_hi)
            states = rollout(system, controls)
            rob = float(stl.robustness(phi, states, regs))
            if not math.isfinite(rob) and not np.isinf(rob):
                errors.append(f"exact robustness is NaN at beta={beta}")
                break
            admitted = problem.admits(states)  # within the state bounds (always, without any)
            if best_res is None or (admitted, rob) > (best_res["admitted"], best_res["robustness"]):
                best_res = {"robustness": rob, "smooth_robustness": -f, "controls": controls,
                            "states": states, "solver_status": status, "beta": beta, "start": i,
                            "witness": "iterate" if status == "User_Requested_Stop" else "solution",
                            "admitted": admitted}
            if rob > 0 and admitted and not best:
                break
            if status in ("Maximum_WallTime_Exceeded", "Invalid_Number_Detected"):
                errors.append(f"{status} at beta={beta}")
                break
            w0 = w
            lam_x = np.asarray(sol["lam_x"], dtype=float).ravel()
            lam_g = np.asarray(sol["lam_g"], dtype=float).ravel()
        return best_res, iterations


def _screen(watch: Any, problem: ControlProblem, p_screen: np.ndarray) -> Callable[[np.ndarray], bool]:
    """The callback's screen of an iterate (its exact robustness > 0)."""
    T, m = problem.T, problem.system.control_dim
    u_lo, u_hi = np.asarray(problem.system.u_min, dtype=float), np.asarray(problem.system.u_max, dtype=float)

    def is_witness(w: np.ndarray) -> bool:
        """An error here must neither stop nor crash the solve (where it stops, the returned point
        is judged again, by numpy)."""
        try:
            u = np.clip(w[: T * m].reshape(m, T).T, u_lo, u_hi)
            return float(watch.screen(u, p_screen)) > 0
        except Exception:
            return False

    return is_witness


def _answer(built: _BuiltNLP, phi: Formula, problem: ControlProblem, best_res: dict[str, Any] | None,
            iterations: int, used: int, errors: list[str], elapsed: float) -> OracleResult:
    """The call's result from its best point (None: no solve finished)."""
    watch = built.watch
    diagnostics = NLPDiagnostics(built.build_time_s, structure_key(phi),
                                 watch.screen_build_time_s if watch is not None and watch.screen is not None else None)
    if best_res is None:
        return OracleResult(OracleStatus.UNKNOWN, solve_time_s=elapsed, iterations=iterations, starts=used,
                            solver_status="", reason="; ".join(errors) or "no solve finished", nlp=diagnostics)
    feasible = best_res["robustness"] > 0 and best_res["admitted"]
    if feasible:
        reason = ""
    elif not best_res["admitted"]:
        reason = (f"no witness: every trajectory found leaves the state bounds (by up to "
                  f"{problem.bound_violation(best_res['states']):.3g}) after {used} start(s)")
    else:
        reason = "no witness: best exact robustness " \
            f"{best_res['robustness']:.4g} <= 0 after {used} start(s) (IPOPT: {best_res['solver_status']})"
    if errors and not feasible:
        reason += "; " + "; ".join(errors)
    return OracleResult(
        OracleStatus.FEASIBLE if feasible else OracleStatus.UNKNOWN,
        robustness=best_res["robustness"], smooth_robustness=best_res["smooth_robustness"],
        controls=best_res["controls"], states=best_res["states"], solve_time_s=elapsed,
        iterations=iterations, starts=used, solver_status=best_res["solver_status"],
        reason=reason, nlp=diagnostics, best_start=best_res["start"], beta=best_res["beta"],
        # where the witness came from: the guess, an iterate (stopped there), a solution
        witness_from=best_res["witness"] if feasible else None,
    )
