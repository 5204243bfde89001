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
import re
import time
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

import casadi as ca
import numpy as np

import stl
from control.problem import ControlProblem
from control.systems import Unicycle, math_for, rollout
from oracle.result import OracleResult, OracleStatus
from stl.measures import max_state_index, region_names
from stl.regions import regions_for
from stl.semantics import evaluate_tree
from stl.smooth_casadi import SmoothCasadi
from stl.syntax import Always, And, Box, Eventually, Formula, Not, Or, Until, Visitor

#: F/G bounds at or above this are slot markers of a structure skeleton, not real steps.
SLOT_MARK = 1_000_000
#: Hard state bounds are imposed this far inside (relative to max(1, |bound|)) in the NLP.
STATE_MARGIN = 1e-6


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

    def __post_init__(self) -> None:
        if not self.betas or any(not b > 0 for b in self.betas):
            raise ValueError(f"betas must be positive, got {self.betas!r}")
        if self.restarts < 0 or self.max_iter < 0:
            raise ValueError("restarts and max_iter must be >= 0")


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

    visit_FalseF = visit_InRegion = visit_InBox = visit_Compare = visit_TrueF


def skeleton(phi: Formula) -> tuple[Formula, list[tuple[int, int]]]:
    """The formula with every F/G interval replaced by slot markers, and the bounds by slot.

    Until keeps its literal interval: its rule unrolls over the interval's steps, so it
    belongs to the structure. Region names stay (their boxes are parameters by name).
    """
    rebuild = _Skeleton()
    return rebuild.visit(phi), rebuild.bounds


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


def _build(phi: Formula, problem: ControlProblem, config: NLPConfig, disturbed: bool = False) -> _BuiltNLP:
    """The NLP of ``phi`` on ``problem``. ``disturbed`` (the MPC's, :mod:`oracle.mpc`): x_0 and a
    disturbance W (T, n), x_{k+1} = f(x_k, u_k) + W_k, are parameters too, after the others."""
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
    off = 1 + 2 * len(bounds)
    boxes: dict[str, Box] = {
        name: tuple(P[off + 4 * i + k] for k in range(4)) for i, name in enumerate(names)  # type: ignore[misc]
    }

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
    watch = None
    if config.stop_at_witness:
        watch = _IterateWatch(int(w.shape[0]), int(g.shape[0]), int(P.shape[0]))
        opts["iteration_callback"] = watch
    solver = ca.nlpsol("stl_nlp", "ipopt", {"x": w, "p": P, "f": -rho, "g": g}, opts)
    return _BuiltNLP(solver, config.parametric, len(bounds), names, lbx, ubx, int(g.shape[0]),
                     time.perf_counter() - t0, watch)


def _build_screen(phi: Formula, problem: ControlProblem, parametric: bool) -> ca.Function:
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
    off = 1 + 2 * len(bounds)
    boxes: dict[str, Box] = {
        name: tuple(P[off + 4 * i + k] for k in range(4)) for i, name in enumerate(names)  # type: ignore[misc]
    }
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


# --------------------------------------------------------------- oracle ----


class NLPOracle:
    """Solves one specification at a time, caching built NLPs per structure."""

    def __init__(self, config: NLPConfig = NLPConfig()) -> None:
        self.config = config
        self._cache: OrderedDict[tuple[str, ControlProblem], _BuiltNLP] = OrderedDict()
        self.builds = 0
        """NLPs built so far (cache misses)."""

    def clear_cache(self) -> None:
        self._cache.clear()

    def _get(self, phi: Formula, problem: ControlProblem) -> _BuiltNLP:
        key = (structure_key(phi) if self.config.parametric else str(phi), _build_key(problem))
        built = self._cache.get(key)
        if built is None:
            built = _build(phi, problem, self.config)
            self.builds += 1
            self._cache[key] = built
            while len(self._cache) > self.config.max_cached:
                self._cache.popitem(last=False)
        else:
            self._cache.move_to_end(key)
        return built

    def default_guess(self, phi: Formula, regions: Mapping[str, Box], problem: ControlProblem) -> np.ndarray:
        """A deterministic (T, m) guess: turn once towards the centroid of the named regions, then
        drive at the speed that reaches it by T/2 (zero controls sit on a saddle: no gradient in omega)."""
        system, T = problem.system, problem.T
        u = np.zeros((T, system.control_dim))
        names = region_names(phi)
        if not isinstance(system, Unicycle):  # no saddle at zero for these: the middle of the bounds
            return np.broadcast_to((np.asarray(system.u_min, float) + np.asarray(system.u_max, float)) / 2,
                                   (T, system.control_dim)).copy()
        if names:
            c = np.mean([[(r[0] + r[1]) / 2, (r[2] + r[3]) / 2] for r in (regions[k] for k in names)], axis=0)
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
        formula: Formula | str,
        regions: Mapping[str, Sequence[float]] | None,
        problem: ControlProblem = ControlProblem(),
        init_controls: np.ndarray | None = None,
        best: bool = False,
        starts: int | None = None,
        rng: np.random.Generator | int | None = None,
    ) -> OracleResult:
        """Search for a witness of ``formula`` (regions by name) on ``problem``.

        ``init_controls`` (T, m): the first guess (default :meth:`default_guess`). Random
        restarts follow while no witness is found. ``best``: run every beta of every start
        and keep the best exact robustness instead of stopping at the first witness (which,
        with ``config.stop_at_witness``, may be the guess itself or an IPOPT iterate).
        ``starts``: the number of starts (default 1 + config.restarts). Usage errors (a
        horizon beyond T, an unknown region, a state component the system lacks, a bad guess
        shape) raise ValueError; solver trouble never raises: it gives ``unknown`` with the reason.
        """
        t0 = time.perf_counter()
        phi = stl.parse(formula) if isinstance(formula, str) else formula
        problem.check_horizon(phi)
        regs = regions_for(phi, regions)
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
            return self._solve(phi, regs, problem, init_controls, best, n_starts, gen, t0)
        except Exception as exc:  # a crash must not kill a batch
            return OracleResult(OracleStatus.UNKNOWN, solve_time_s=time.perf_counter() - t0,
                                reason=f"solver crashed: {type(exc).__name__}: {exc}")

    def _solve(self, phi: Formula, regs: dict[str, Box], problem: ControlProblem,
               init: np.ndarray | None, best: bool, n_starts: int, gen: np.random.Generator,
               t0: float) -> OracleResult:
        cfg = self.config
        system, T = problem.system, problem.T
        m = system.control_dim
        built = self._get(phi, problem)
        _, bounds = skeleton(phi) if built.parametric else (None, [])
        p_tail = [v for ab in bounds for v in ab] + [v for k in built.regions for v in regs[k]]
        if problem.start is not None:  # the start is a parameter of the built NLP
            p_tail += [float(v) for v in system.x0]
        u_lo, u_hi = np.asarray(system.u_min, dtype=float), np.asarray(system.u_max, dtype=float)
        zeros_g = np.zeros(built.n_g)
        watch = built.watch
        stop_early = cfg.stop_at_witness and not best and watch is not None
        if stop_early and watch.screen is None:  # type: ignore[union-attr]
            ts = time.perf_counter()
            watch.screen = _build_screen(phi, problem, built.parametric)  # type: ignore[union-attr]
            watch.screen_build_time_s = time.perf_counter() - ts  # type: ignore[union-attr]
        p_screen = np.array([cfg.betas[0], *p_tail])  # beta is unused by the exact screen

        def is_witness(w: np.ndarray) -> bool:
            """The callback's screen of an iterate; an error here must neither stop nor crash the
            solve (where it stops, the returned point is judged again below, by numpy)."""
            try:
                u = np.clip(w[: T * m].reshape(m, T).T, u_lo, u_hi)
                return float(watch.screen(u, p_screen)) > 0  # type: ignore[union-attr,misc]
            except Exception:
                return False

        best_res: dict[str, Any] | None = None
        iterations, used, errors = 0, 0, []
        for i in range(n_starts):
            if time.perf_counter() - t0 > cfg.call_time_limit_s:
                errors.append(f"time-out: call ran past {cfg.call_time_limit_s} s")
                break
            used += 1
            if i == 0:
                u0 = self.default_guess(phi, regs, problem) if init is None else np.clip(init, u_lo, u_hi)
            else:
                u0 = self.random_guess(problem, gen)
            states0 = rollout(system, u0)
            if stop_early:  # a guess that is already a witness needs no solve
                rob0 = float(stl.robustness(phi, states0, regs))
                if rob0 > 0 and problem.admits(states0):
                    best_res = {"robustness": rob0, "smooth_robustness": None, "controls": u0, "states": states0,
                                "solver_status": "", "beta": None, "start": i, "witness": "guess", "admitted": True}
                    break
            x0 = states0[1:]
            w0 = np.concatenate([u0.T.ravel(), x0.T.ravel()])
            lam_x, lam_g = np.zeros_like(w0), zeros_g
            for beta in cfg.betas:
                if stop_early:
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
            if best_res is not None and best_res["robustness"] > 0 and best_res["admitted"] and not best:
                break

        elapsed = time.perf_counter() - t0
        extras: dict[str, Any] = {"build_time_s": built.build_time_s, "structure": structure_key(phi)}
        if watch is not None and watch.screen is not None:
            extras["screen_build_time_s"] = watch.screen_build_time_s
        if best_res is None:
            return OracleResult(OracleStatus.UNKNOWN, solve_time_s=elapsed, iterations=iterations, starts=used,
                                solver_status="", reason="; ".join(errors) or "no solve finished",
                                extras=extras)
        extras.update(beta=best_res["beta"], best_start=best_res["start"])
        feasible = best_res["robustness"] > 0 and best_res["admitted"]
        if feasible:  # where the witness came from: the guess, an iterate (stopped there), a solution
            extras["witness_from"] = best_res["witness"]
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
            reason=reason, extras=extras,
        )

