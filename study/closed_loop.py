"""Closed-loop evaluation: four controllers (and an optional fifth) on the same disturbance draws.

Every pair (x0, phi) of a dataset runs ``episodes`` episodes on the plant
x_{t+1} = f(x_t, u_t) + w_t. Episode e of pair i draws its w (T, n) from a Generator seeded by
(seed, i, e) alone, so every controller sees the same draws (common random numbers):

* ``feedback``: the network, its hypothesis chosen at step 0, reading the measured state;
* ``reselect``: the network re-choosing its hypothesis at every step (:mod:`neural.closed_loop`);
* ``open_loop``: the oracle's certified plan (the dataset's ``controls``), replayed blindly;
* ``mpc``: the oracle re-planning from the measured state at every step (:mod:`oracle.mpc`),
  on the study's executor;
* ``hybrid`` (only when asked for): ``reselect``, except that where its best continuation's
  predicted robustness is below ``hybrid_margin`` the MPC re-plans that step from the measured
  state, warm-started from that continuation (in this process); its summary adds
  ``fallback_share``, the share of steps the MPC took.

Success: exact robustness > 0 of the realised trajectory (within the state bounds, where the
problem has them). The network's compute per step is timed at batch 1 on the first
``timing_pairs`` pairs (one episode each); its success comes from all episodes in batches.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np
import pandas as pd

import stl
from control.problem import ControlProblem
from control.systems import rollout
from control.uncertainty import Disturbance
from neural.closed_loop import ClosedLoop, feedback, reselect
from neural.data import SpecSet
from oracle.mpc import MPCConfig, ShrinkingHorizonMPC

CONTROLLERS = ("feedback", "reselect", "open_loop", "mpc")
#: every controller a config may name (the default runs :data:`CONTROLLERS`)
KNOWN = (*CONTROLLERS, "hybrid")


@dataclass(frozen=True)
class ClosedLoopConfig:
    """What a closed-loop evaluation runs."""

    episodes: int = 3
    """episodes per pair"""
    scale: float = 1.0
    """the disturbance's scale: w = scale * the problem's disturbance"""
    seed: int = 0
    """seed of the disturbance draws (common to every controller)"""
    controllers: tuple[str, ...] = CONTROLLERS
    """which controllers run"""
    hypotheses: int | None = None
    """the network's hypotheses (default all)"""
    keep: int | None = None
    """reselect: the hypotheses that stay candidates after step 0 (None: all)"""
    hybrid_margin: float = 0.1
    """hybrid: the MPC re-plans a step where the best predicted robustness is below this"""
    timing_pairs: int = 20
    """pairs whose network episodes are also run (and timed) at batch 1"""
    batch: int = 256
    """pairs per batched network pass"""
    mpc: MPCConfig = field(default_factory=MPCConfig)

    def __post_init__(self) -> None:
        if isinstance(self.episodes, bool) or not isinstance(self.episodes, int) or self.episodes < 1:
            raise ValueError(f"episodes must be a positive integer, got {self.episodes!r}")
        if not (isinstance(self.scale, (int, float)) and 0 <= self.scale < float("inf")):
            raise ValueError(f"the disturbance scale must be a finite number >= 0, got {self.scale!r}")
        if not (isinstance(self.hybrid_margin, (int, float)) and not math.isnan(self.hybrid_margin)):
            raise ValueError(f"the hybrid margin must be a number, got {self.hybrid_margin!r}")
        if self.keep is not None and (isinstance(self.keep, bool) or not isinstance(self.keep, int) or self.keep < 1):
            raise ValueError(f"keep must be a positive integer (hypotheses), got {self.keep!r}")
        unknown = sorted(set(self.controllers) - set(KNOWN))
        if unknown or not self.controllers:
            raise ValueError(f"unknown controllers {unknown}; choose from {', '.join(KNOWN)}")


def draws(disturbance: Disturbance | None, n_pairs: int, T: int, n: int, cfg: ClosedLoopConfig) -> np.ndarray:
    """(P, E, T, n) disturbance draws, pair i's episode e from a Generator seeded by (seed, i, e)."""
    out = np.zeros((n_pairs, cfg.episodes, T, n))
    if disturbance is None or cfg.scale == 0:
        return out
    for i in range(n_pairs):
        for e in range(cfg.episodes):
            out[i, e] = disturbance.sample(np.random.default_rng([cfg.seed, i, e]), (T,), cfg.scale)
    return out


def _summary(rho: np.ndarray, step_s: np.ndarray) -> dict[str, Any]:
    steps = np.asarray(step_s, np.float64).ravel()
    return {"success_rate": float(np.mean(rho > 0)), "mean_robustness": float(np.mean(rho)),
            "step_ms_median": float(np.median(steps) * 1e3) if steps.size else 0.0,
            "step_ms_p99": float(np.percentile(steps, 99) * 1e3) if steps.size else 0.0,
            "step_ms_mean": float(np.mean(steps) * 1e3) if steps.size else 0.0,
            "episodes": int(rho.size)}


def _network(run: Callable[..., ClosedLoop], model: Any, specs: SpecSet, x0: np.ndarray, noise: np.ndarray,
             cfg: ClosedLoopConfig, bounds: Callable[[np.ndarray], np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(P, E) robustness of every episode, batched; (timed episodes, T) step times at batch 1."""
    P, E = noise.shape[:2]
    fs = [f for f in specs.formulas for _ in range(E)]
    rs = [r for r in specs.regions for _ in range(E)]
    x0s, ws = np.repeat(x0, E, axis=0), noise.reshape(P * E, *noise.shape[2:])
    rho = np.empty(P * E)
    for a in range(0, P * E, cfg.batch):
        res = run(model, fs[a:a + cfg.batch], rs[a:a + cfg.batch], x0s[a:a + cfg.batch], ws[a:a + cfg.batch],
                  cfg.hypotheses)
        rho[a:a + cfg.batch] = np.minimum(res.robustness, bounds(res.states))
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):  # batch 1 on one core: a second BLAS thread only waits
        timed = [run(model, [specs.formulas[i]], [specs.regions[i]], x0[i:i + 1], noise[i, :1], cfg.hypotheses).step_s
                 for i in range(min(cfg.timing_pairs, P))]
    return rho.reshape(P, E), np.array(timed)


def _hybrid(model: Any, formulas: Sequence[Any], regions: Sequence[dict], x0: np.ndarray, noise: np.ndarray,
            hypotheses: int | None, *, mpc: ShrinkingHorizonMPC, problem: ControlProblem, cfg: ClosedLoopConfig,
            shares: list[float]) -> ClosedLoop:
    """Re-selection with the MPC as its fallback (one re-planner per episode, made at its first
    fallback from the network's plan); appends each call's share of MPC steps to ``shares``."""
    replanners: dict[int, Any] = {}

    def fallback(b: int, t: int, states: np.ndarray, applied: np.ndarray, plan: np.ndarray) -> np.ndarray:
        if b not in replanners:
            replanners[b] = mpc.replanner(formulas[b], regions[b], problem, x0[b], plan)
        return replanners[b].replan(states, list(applied), guess=plan)[t]

    res = reselect(model, formulas, regions, x0, noise, hypotheses, keep=cfg.keep, fallback=fallback,
                   margin=cfg.hybrid_margin)
    shares.extend(res.fell_back.mean(axis=1).tolist())
    return res


_MPC: ShrinkingHorizonMPC | None = None


def _mpc_pair(task: tuple[str, dict, ControlProblem, np.ndarray, np.ndarray, np.ndarray, MPCConfig]) -> list[tuple[float, np.ndarray, np.ndarray]]:
    """One pair's MPC episodes (in a worker: one MPC, its NLPs kept, per process)."""
    global _MPC
    formula, regions, problem, x0, plan, noise, config = task
    if _MPC is None or _MPC.config != config:
        _MPC = ShrinkingHorizonMPC(config)
    out = []
    for w in noise:
        ep = _MPC.episode(formula, regions, problem, x0, w, plan)
        out.append((ep.robustness, ep.states, ep.step_s))
    return out


def evaluate_closed_loop(model: Any, specs: SpecSet, problem: ControlProblem, cfg: ClosedLoopConfig,
                         x0: np.ndarray | None = None, plans: Sequence[np.ndarray | None] | None = None,
                         mapper: Callable[[Callable[[Any], Any], list], list] | None = None,
                         progress: Callable[[str], None] | None = None) -> dict[str, dict[str, Any]]:
    """Run the configured controllers on every pair; one summary per controller (JSON-able).

    ``x0`` (P, n): each pair's start (default the system's); ``plans``: each pair's certified
    controls (T, m), which ``open_loop`` and ``mpc`` need (pairs without one are refused).
    ``problem``: the plant (its disturbance, times ``cfg.scale``). ``mapper(fn, tasks)``: where the
    MPC's pairs run (the study's executor; default here, one after another)."""
    P, T, n = len(specs), problem.T, problem.system.state_dim
    if P == 0:
        raise ValueError("closed loop: the dataset has no pairs")
    if problem.disturbance is None and cfg.scale > 0:
        raise ValueError("closed loop: the problem has no disturbance to scale; give a problem file with one "
                         "(--problem FILE, \"disturbance\": {...}) or --disturbance-scale 0")
    x0 = np.broadcast_to(np.asarray(problem.system.x0, np.float64), (P, n)).copy() if x0 is None else np.asarray(x0)
    noise = draws(problem.disturbance, P, T, n, cfg)

    def bounds(states: np.ndarray) -> np.ndarray:  # leaving the state bounds is a failure
        return problem.bound_margins(states) if problem.has_state_bounds else np.full(len(states), np.inf)

    say = progress or (lambda _: None)
    out: dict[str, dict[str, Any]] = {}
    hybrid = functools.partial(_hybrid, mpc=ShrinkingHorizonMPC(cfg.mpc), problem=problem, cfg=cfg)
    for name, run in (("feedback", feedback), ("reselect", functools.partial(reselect, keep=cfg.keep)),
                      ("hybrid", hybrid)):
        if name in cfg.controllers:
            say(f"closed loop: {name}, {P} pairs x {cfg.episodes} episodes")
            shares: list[float] = []
            rho, steps = _network(run if name != "hybrid" else functools.partial(run, shares=shares),
                                  model, specs, x0, noise, cfg, bounds)
            out[name] = _summary(rho, steps)
            if name == "hybrid":
                out[name]["fallback_share"] = float(np.mean(shares[:len(shares) - min(cfg.timing_pairs, P)]))
    oracle = [c for c in ("open_loop", "mpc") if c in cfg.controllers]
    if oracle:
        if plans is None or any(p is None for p in plans):
            raise ValueError("closed loop: the oracle's controllers need each pair's certified controls "
                             "(a dataset made by study dataset has them)")
        plans = [np.asarray(p, np.float64) for p in plans]
    if "open_loop" in cfg.controllers:
        states = rollout(problem.system, np.repeat(np.stack(plans), cfg.episodes, axis=0),
                         np.repeat(x0, cfg.episodes, axis=0), noise.reshape(P * cfg.episodes, T, n))
        fs = [f for f in specs.formulas for _ in range(cfg.episodes)]
        rs = [r for r in specs.regions for _ in range(cfg.episodes)]
        rho = np.minimum(stl.robustness_batch(fs, states, rs), bounds(states))
        out["open_loop"] = _summary(rho, np.zeros(0))
    if "mpc" in cfg.controllers:
        say(f"closed loop: mpc, {P} pairs x {cfg.episodes} episodes ({P * cfg.episodes * T} re-plans)")
        tasks = [(str(f), r, problem, x0[i], plans[i], noise[i], cfg.mpc)
                 for i, (f, r) in enumerate(zip(specs.formulas, specs.regions))]
        results = mapper(_mpc_pair, tasks) if mapper is not None else [_mpc_pair(t) for t in tasks]
        rho = np.array([[r for r, _, _ in eps] for eps in results])
        states = np.array([[s for _, s, _ in eps] for eps in results]).reshape(P * cfg.episodes, T + 1, n)
        rho = np.minimum(rho.ravel(), bounds(states))
        out["mpc"] = _summary(rho, np.concatenate([st for eps in results for _, _, st in eps]))
    return out


def plans_of(frame: pd.DataFrame) -> list[np.ndarray | None] | None:
    """Each row's certified controls (T, m), from a dataset frame's ``controls`` column, or None."""
    if "controls" not in frame:
        return None

    def one(v: Any) -> np.ndarray | None:
        if v is None or (isinstance(v, float) and np.isnan(v)):
            return None
        return np.asarray(json.loads(v) if isinstance(v, str) else np.stack(v), np.float64)

    return [one(v) for v in frame["controls"]]



# ------------------------------------------------------------ the study's stage ----


def plant_disturbance(problem: ControlProblem) -> Disturbance:
    """The problem's disturbance, or where it has none unit gaussian noise on the position (state
    components 0 and 1), so that a scale is the noise's standard deviation."""
    if problem.disturbance is not None:
        return problem.disturbance
    n = problem.system.state_dim
    return Disturbance("gaussian", tuple(1.0 if i < 2 else 0.0 for i in range(n)))


def open_loop_success(problem: ControlProblem, specs: SpecSet, plans: Sequence[np.ndarray], x0: np.ndarray,
                      unit: np.ndarray, scale: float) -> float:
    """Success of the replayed plans under ``scale`` times the unit draws ``unit`` (P, E, T, n)."""
    P, E, T, n = unit.shape
    states = rollout(problem.system, np.repeat(np.stack(plans), E, axis=0), np.repeat(x0, E, axis=0),
                     scale * unit.reshape(P * E, T, n))
    fs = [f for f in specs.formulas for _ in range(E)]
    rs = [r for r in specs.regions for _ in range(E)]
    rho = stl.robustness_batch(fs, states, rs)
    if problem.has_state_bounds:
        rho = np.minimum(rho, problem.bound_margins(states))
    return float(np.mean(rho > 0))


def calibrate_scales(problem: ControlProblem, specs: SpecSet, plans: Sequence[np.ndarray], x0: np.ndarray,
                     cfg: ClosedLoopConfig, drops: Sequence[float], steps: int = 20) -> list[float]:
    """For each drop d, the disturbance scale at which the oracle's replayed plans lose about d of
    their success without disturbance, on the evaluation's own draws (bisection; the draws scale
    linearly, so one set of unit draws serves every scale)."""
    P, T, n = len(specs), problem.T, problem.system.state_dim
    unit = draws(plant_disturbance(problem), P, T, n, ClosedLoopConfig(episodes=cfg.episodes, scale=1.0, seed=cfg.seed))
    base = open_loop_success(problem, specs, plans, x0, unit, 0.0)
    hi = 1.0
    while open_loop_success(problem, specs, plans, x0, unit, hi) > base - max(drops) and hi < 1e3:
        hi *= 2
    out = []
    for d in drops:
        lo_s, hi_s = 0.0, hi
        for _ in range(steps):
            mid = (lo_s + hi_s) / 2
            lo_s, hi_s = (mid, hi_s) if open_loop_success(problem, specs, plans, x0, unit, mid) > base - d else (lo_s, mid)
        out.append(round(hi_s, 4))
    return out


def closed_loop_table(model: Any, specs: SpecSet, problem: ControlProblem, cfg: ClosedLoopConfig,
                      drops: Sequence[float], x0: np.ndarray | None = None,
                      plans: Sequence[np.ndarray] | None = None,
                      mapper: Callable[[Callable[[Any], Any], list], list] | None = None, progress: Callable[[str], None] | None = None) -> pd.DataFrame:
    """One row per (scale, controller): scale 0 and the scales where the replayed plans lose each
    of ``drops``; success, mean robustness and per-step compute."""
    P, n = len(specs), problem.system.state_dim
    x0 = np.broadcast_to(np.asarray(problem.system.x0, np.float64), (P, n)).copy() if x0 is None else np.asarray(x0)
    if plans is None or any(p is None for p in plans):
        raise ValueError("closed loop: every pair needs its certified controls")
    plant = dataclasses.replace(problem, disturbance=plant_disturbance(problem))
    scales = [0.0, *calibrate_scales(plant, specs, plans, x0, cfg, drops)]
    rows = []
    for scale, drop in zip(scales, [0.0, *drops]):
        if progress:
            progress(f"  closed loop at disturbance scale {scale:g} (open loop loses about {drop:g})")
        res = evaluate_closed_loop(model, specs, plant, dataclasses.replace(cfg, scale=scale), x0=x0, plans=plans,
                                   mapper=mapper)
        rows += [{"scale": scale, "target_drop": drop, "controller": name, **v} for name, v in res.items()]
    return pd.DataFrame(rows)
