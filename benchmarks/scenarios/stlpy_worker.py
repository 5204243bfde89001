"""Runs stlpy itself on our scenario files: its robustness of given trajectories, or one solver.

Executed by the stlpy environment's interpreter (``make stlpy-env``), never imported by the
project: it needs stlpy, numpy and, per solver, scipy, gurobipy or drake, and nothing of ours.
One JSON request on stdin, one JSON answer on stdout (stlpy's own chatter goes to stderr)::

    {"mode": "robustness", "scenario": "EitherOr", "T": 20, "states": [[[px, py, vx, vy], ...], ...]}
      -> {"robustness": [float, ...]}            stlpy's spec.robustness(y, 0), y = C x + D u (u = 0)
    {"mode": "solve", "scenario": "EitherOr", "T": 20, "solver": "gurobi", "time_limit_s": 60}
      -> {"status": ..., "rho": ..., "solve_time_s": ..., "wall_s": ..., "x": [...], "u": [...], ...}
    {"mode": "instance", "scenario": "MultiTarget", "T": 25} -> the regions stlpy draws

The scenario is built by stlpy's own class with the constructor recorded in ``index.json``, on
the problem our problem file states (x0, control and state bounds). Solvers (``SOLVERS``):
``scipy`` (ScipyGradientSolver: no control or state bounds, it refuses them), ``gurobi``
(GurobiMICPSolver through gurobipy, its pip licence limits the model's size), ``drake_snopt`` /
``drake_ipopt`` (DrakeSmoothSolver, k = 2 as in stlpy's examples) and ``drake_bnb``
(DrakeMICPSolver with Drake's own branch and bound over Clp: no time limit of its own, the
caller kills it). Every MICP maximises robustness (``robustness_cost=True``) with no quadratic
cost, so the robustness is comparable with our oracle's optimum.
"""

from __future__ import annotations

import contextlib
import json
import sys
import time
import types
from pathlib import Path

ROOT = Path(__file__).resolve().parent
SOLVERS = ("scipy", "gurobi", "drake_snopt", "drake_ipopt", "drake_bnb")


def _drake_shims() -> None:
    """stlpy 0.3.0 imports ``pydrake.solvers.branch_and_bound`` and ``pydrake.solvers.all``,
    modules that current Drake wheels no longer have (their names live in ``pydrake.solvers``).
    Without an alias ``import stlpy.solvers`` fails as soon as pydrake is installed."""
    try:
        import pydrake.solvers as solvers
    except ImportError:
        return
    for name in ("branch_and_bound", "all"):
        full = f"pydrake.solvers.{name}"
        if full not in sys.modules:
            try:
                __import__(full)
            except ImportError:
                alias = types.ModuleType(full)
                alias.__dict__.update({k: getattr(solvers, k) for k in dir(solvers) if not k.startswith("__")})
                sys.modules[full] = alias


def _entry(name: str) -> dict:
    index = json.loads((ROOT / "index.json").read_text())
    for e in index["scenarios"]:
        if e["name"] == name:
            return e
    raise SystemExit(f"unknown scenario {name!r}")


def _problem(entry: dict, T: int) -> dict:
    files = entry["horizons"].get(str(T))
    if files is not None:
        return json.loads((ROOT / files["problem"]).read_text())
    problem = json.loads((ROOT / entry["horizons"][str(entry["T"])]["problem"]).read_text())
    problem["T"] = T  # a horizon with no file: the same problem, longer
    return problem


def _scenario(entry: dict, T: int):
    import stlpy.benchmarks as bm

    kwargs = dict(entry["stlpy"]["kwargs"])
    for k, v in kwargs.items():
        if isinstance(v, list):
            kwargs[k] = tuple(v)
    return getattr(bm, entry["stlpy"]["class"])(T=T, **kwargs)


def _spec(entry: dict, scenario):
    spec = scenario.GetSpecification()
    if entry["stlpy"].get("simplify") and hasattr(spec, "simplify"):
        spec.simplify()  # as the example script does (same meaning, flatter tree)
    return spec


def robustness(req: dict) -> dict:
    import numpy as np

    entry = _entry(req["scenario"])
    scenario = _scenario(entry, int(req["T"]))
    spec, system = _spec(entry, scenario), scenario.GetSystem()
    out = []
    for states in req["states"]:
        x = np.asarray(states, dtype=float).T  # (n, T+1)
        u = np.zeros((system.m, x.shape[1]))
        y = system.C @ x + system.D @ u
        out.append(float(np.asarray(spec.robustness(y, 0)).ravel()[0]))
    return {"robustness": out}


def instance(req: dict) -> dict:
    entry = _entry(req["scenario"])
    sc = _scenario(entry, int(req["T"]))
    return {k: v for k, v in vars(sc).items() if isinstance(v, (int, float, list, tuple))}


def _solver_class(name: str):
    if name == "scipy":
        from stlpy.solvers.scipy.gradient_solver import ScipyGradientSolver

        return ScipyGradientSolver
    if name == "gurobi":
        from stlpy.solvers.gurobi.gurobi_micp import GurobiMICPSolver

        return GurobiMICPSolver
    if name in ("drake_snopt", "drake_ipopt"):
        from stlpy.solvers.drake.drake_smooth import DrakeSmoothSolver

        return DrakeSmoothSolver
    if name == "drake_bnb":
        from stlpy.solvers.drake.drake_micp import DrakeMICPSolver

        return DrakeMICPSolver
    raise ValueError(f"unknown solver {name!r}; choose from {', '.join(SOLVERS)}")


def solve(req: dict) -> dict:
    import numpy as np

    entry = _entry(req["scenario"])
    T, name, limit = int(req["T"]), req["solver"], float(req.get("time_limit_s", 60.0))
    problem = _problem(entry, T)
    cls = _solver_class(name)  # imports first: the time below is the set-up and the solve
    import stlpy.benchmarks  # noqa: F401  (matplotlib with it)
    t0 = time.perf_counter()
    scenario = _scenario(entry, T)
    spec, system = _spec(entry, scenario), scenario.GetSystem()
    x0 = np.asarray(problem["x0"], dtype=float)
    u_min, u_max = (np.asarray(problem["system"][k], dtype=float) for k in ("u_min", "u_max"))
    x_min, x_max = (np.asarray([-np.inf if v is None else v for v in problem[k]], dtype=float)
                    for k in ("x_min", "x_max"))
    bounded = name != "scipy"  # ScipyGradientSolver raises NotImplementedError on any bound
    if name == "scipy":
        solver = cls(spec, system, x0, T, verbose=False)
    elif name == "gurobi":
        solver = cls(spec, system, x0, T, robustness_cost=True, verbose=False)
        solver.model.setParam("TimeLimit", limit)
        solver.model.setParam("Threads", 1)
    elif name in ("drake_snopt", "drake_ipopt"):
        solver = cls(spec, system, x0, T, k=2.0, verbose=False)
        if name == "drake_ipopt":
            from pydrake.solvers import IpoptSolver

            solver.solver = IpoptSolver()
    else:
        solver = cls(spec, system, x0, T, robustness_cost=True, solver="bnb", verbose=False)
    if bounded:
        solver.AddControlBounds(u_min, u_max)
        solver.AddStateBounds(x_min, x_max)
    setup = time.perf_counter() - t0
    x, u, rho, solve_time = solver.Solve()
    wall = time.perf_counter() - t0
    out = {"solver": name, "bounded": bounded, "setup_s": setup, "solve_time_s": float(solve_time), "wall_s": wall,
           "rho": None if rho is None or not np.isfinite(rho) else float(rho)}
    if name == "gurobi":
        out["gurobi_status"] = int(solver.model.status)
    if x is None:
        out.update(status="no_solution", x=None, u=None)
    else:
        out.update(status="solution", x=np.asarray(x, dtype=float).T.tolist(), u=np.asarray(u, dtype=float).T.tolist())
    return out


def main() -> None:
    req = json.loads(sys.stdin.read())
    real_stdout = sys.stdout
    with contextlib.redirect_stdout(sys.stderr):  # stlpy and the solvers print freely
        _drake_shims()
        try:
            mode = req.get("mode")
            if mode == "robustness":
                answer = robustness(req)
            elif mode == "solve":
                answer = solve(req)
            elif mode == "instance":
                answer = instance(req)
            else:
                raise SystemExit(f"unknown mode {mode!r}")
        except Exception as exc:  # a solver's refusal (licence size, missing solver) is an answer
            answer = {"status": "error", "error": f"{type(exc).__name__}: {exc}"}
    real_stdout.write(json.dumps(answer) + "\n")


if __name__ == "__main__":
    main()
