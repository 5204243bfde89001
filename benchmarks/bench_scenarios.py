"""stlpy's benchmark scenarios (benchmarks/scenarios/): our oracle on each, and stlpy's own solvers beside it.

    .venv/bin/python -m benchmarks.bench_scenarios [--scenarios EitherOr,MultiTarget] [--horizons default,25]
        [--out results/scenarios] [--mode best|fast] [--timeout 600] [--milp-time-limit 60] [--stlpy-timeout 120]
        [--no-stlpy | --stlpy PYTHON] [--stlpy-solvers scipy,gurobi,drake_snopt,drake_ipopt,drake_bnb]

Cases: every scenario at its default horizon, and EitherOr, NarrowPassage and MultiTarget at
T = 25, 50 and 100 as well (``--horizons`` picks horizons for the chosen scenarios instead; one
with no file is built by benchmarks/scenarios/stlpy_scenarios.py the way stlpy scales it).

Ours: ``certify(formula, regions, problem, best=True, bound=True)`` (``--mode fast``: best=False,
bound=False, the first witness), one fresh process per case
(after a warm-up solve that loads the libraries), killed after ``--timeout`` s. For these linear
systems the MILP is exact, so its optimum re-simulated is a witness; the NLP runs its first
start to the end of its beta continuation. Recorded: status, exact robustness (re-checked here
by re-simulating the controls), the MILP's upper bound, wall time of the call, which part
answered (``NLP``: the NLP's witness was kept; ``MILP``: the MILP's witness beat it or stood
alone; ``MILP proof``: infeasible), and each part's own status, robustness and time. The parts
are seen through a recording NLPOracle and a recording stand-in for ``relaxation_bound`` in
the worker; ``--milp-time-limit`` reaches HiGHS through ``certify(..., relaxation=RelaxationConfig(time_limit_s=...))``
(per solve: the exact program's witness retry is a second one). A time-limited MILP's bound is
HiGHS's dual bound.

stlpy (``make stlpy-env``, or ``--stlpy PYTHON``; skipped when neither is there): each solver of
benchmarks/scenarios/stlpy_worker.py on the same problem (x0, bounds), one process per run,
killed after ``--stlpy-timeout`` s. Its controls are re-simulated with our dynamics and judged
with our exact semantics and the state bounds (1e-6 slack): ``succeeded`` needs robustness > 0
within the bounds. The scipy solver cannot take bounds, so its trajectories are judged against
bounds it never saw. Times are wall times of set-up plus solve, imports excluded, both sides.

Writes ``scenarios.csv``, ``scenarios.md`` (tables, targets), ``scaling.png`` (our time against T)
and ``run.json`` (arguments, git revision, machine) under ``--out``; the CSV after every case.
``python -m benchmarks.bench_scenarios --render DIR`` writes the tables and the figure again from DIR's CSV.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.scenario_report import SWEPT, _fmt, read_rows, write_outputs
from specs.spec import Spec

REPO = Path(__file__).resolve().parents[1]
SCENARIOS = REPO / "benchmarks" / "scenarios"

#: The scenarios whose horizon the benchmark sweeps, and the sweep.
SWEEP = (25, 50, 100)
STLPY_SOLVERS = ("scipy", "gurobi", "drake_snopt", "drake_ipopt", "drake_bnb")
BOUND_SLACK = 1e-6


@dataclass(frozen=True)
class Case:
    scenario: str
    T: int


# ------------------------------------------------------------ worker ----


def _case_inputs(name: str, T: int) -> tuple[Any, dict, Any]:
    """(formula, regions, problem) from the committed files, or built for a horizon without them."""
    import stl
    from benchmarks.scenarios.stlpy_scenarios import scenarios
    from control.files import load_problem, problem_from_dict

    sc = scenarios()[name]
    problem_file, formula_file = (SCENARIOS / p for p in sc.files(T))
    if problem_file.is_file() and formula_file.is_file():
        return stl.parse(formula_file.read_text()), dict(sc.regions), load_problem(problem_file)
    return stl.parse(sc.formula(T)), dict(sc.regions), problem_from_dict(sc.problem(T))


def _finite(v: Any) -> float | None:
    return None if v is None or not math.isfinite(float(v)) else float(v)


def run_ours(name: str, T: int, milp_time_limit: float, nlp_time_limit: float, mode: str = "best") -> dict[str, Any]:
    """One case in this process: certify with recording parts (see the module docstring).
    ``mode``: ``best`` (best=True, bound=True) or ``fast`` (best=False, bound=False: the first witness,
    the MILP only when the NLP has none)."""
    import functools

    import oracle.certify as certify_module
    import stl
    from control.systems import rollout
    from oracle.nlp import NLPConfig, NLPOracle
    from oracle.relaxation import RelaxationConfig, relaxation_bound

    milp_calls: list[tuple[Any, float]] = []

    def recording_relaxation(*args: Any, **kwargs: Any) -> Any:
        t0 = time.perf_counter()
        res = relaxation_bound(*args, **kwargs)
        milp_calls.append((res, time.perf_counter() - t0))
        return res

    class RecordingNLP(NLPOracle):
        def __init__(self, config: NLPConfig) -> None:
            super().__init__(config)
            self.calls: list[Any] = []

        def solve(self, *args: Any, **kwargs: Any) -> Any:
            res = super().solve(*args, **kwargs)
            self.calls.append(res)
            return res

    config = NLPConfig(time_limit_s=nlp_time_limit, call_time_limit_s=max(30.0, 2 * nlp_time_limit))
    # warm-up: load IPOPT, HiGHS and CasADi's code paths once, outside the timed call
    phi, regions, problem = _case_inputs(name, T)
    warm = stl.parse("F[0,2] x[0] > 0.5")
    from dataclasses import replace

    small = replace(problem, T=2, x_min=None, x_max=None)
    certify_module.certify(Spec(warm, {}), small, nlp=NLPOracle(config), best=True)
    certify_module.relaxation_bound = functools.partial(recording_relaxation)  # sees every MILP call
    nlp = RecordingNLP(config)
    t0 = time.perf_counter()
    best = mode == "best"
    res = certify_module.certify(Spec(phi, regions), problem, nlp=nlp, best=best, bound=best,
                                 relaxation=RelaxationConfig(time_limit_s=milp_time_limit))
    wall = time.perf_counter() - t0

    out: dict[str, Any] = {"status": res.status.value, "robustness": _finite(res.robustness),
                           "upper_bound": _finite(res.upper_bound), "time_s": wall,
                           "oracle_time_s": res.solve_time_s, "reason": res.reason}
    if res.certified:  # re-check the witness here: re-simulated, exact, within the bounds
        states = rollout(problem.system, res.controls)
        rho = float(stl.robustness(phi, states, regions))
        out.update(in_bounds=problem.admits(states), recheck=rho, states=states.tolist(),
                   controls=np.asarray(res.controls).tolist())
        out["answered_by"] = "MILP" if res.extras.get("witness_from") == "milp" else "NLP"
    elif res.status.value == "infeasible":
        out["answered_by"] = "MILP proof"
    else:
        out["answered_by"] = ""
    nlp_rob = [r.robustness for r in nlp.calls if r.robustness is not None]
    out.update(nlp_status="feasible" if any(r.certified for r in nlp.calls) else
               (nlp.calls[-1].status.value if nlp.calls else "not run"),
               nlp_robustness=max(nlp_rob) if nlp_rob else None,
               nlp_time_s=sum(r.solve_time_s for r in nlp.calls), nlp_starts=sum(r.starts for r in nlp.calls))
    if milp_calls:
        relax, seconds = milp_calls[-1]
        out.update(milp_status=relax.status.value, milp_robustness=_finite(relax.robustness),
                   milp_bound=_finite(relax.upper_bound), milp_time_s=sum(s for _, s in milp_calls),
                   milp_solver_time_s=relax.solve_time_s, milp_binaries=relax.n_binaries,
                   milp_reason=relax.reason)
    return out


def _worker() -> None:
    req = json.loads(sys.stdin.read())
    real_stdout = sys.stdout
    sys.stdout = sys.stderr  # HiGHS and IPOPT banners
    try:
        answer = run_ours(req["scenario"], int(req["T"]), float(req["milp_time_limit"]), float(req["nlp_time_limit"]),
                          req.get("mode", "best"))
    except Exception as exc:  # a usage error or a crash is a row, not the end of the benchmark
        answer = {"status": "error", "reason": f"{type(exc).__name__}: {exc}"}
    real_stdout.write(json.dumps(answer) + "\n")


# ------------------------------------------------------------ driver ----


def _subprocess_json(cmd: list[str], req: dict, timeout: float) -> tuple[dict[str, Any], float]:
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, input=json.dumps(req), capture_output=True, text=True, timeout=timeout, cwd=REPO)
    except subprocess.TimeoutExpired:
        return {"status": "timeout", "reason": f"killed after {timeout:g} s"}, time.perf_counter() - t0
    wall = time.perf_counter() - t0
    try:
        return json.loads(proc.stdout.strip().splitlines()[-1]), wall
    except (json.JSONDecodeError, IndexError):
        tail = (proc.stderr or "").strip().splitlines()[-1:] or [f"exit {proc.returncode}"]
        return {"status": "error", "reason": f"no answer (exit {proc.returncode}): {tail[0][:200]}"}, wall


def judge_stlpy(name: str, T: int, answer: dict[str, Any]) -> dict[str, Any]:
    """stlpy's answer judged our way: its controls re-simulated, exact robustness, state bounds."""
    import stl
    from control.systems import rollout

    row: dict[str, Any] = {"status": answer.get("status"), "stlpy_rho": answer.get("rho"),
                           "time_s": answer.get("wall_s"), "reason": answer.get("error", answer.get("reason", ""))}
    if answer.get("u") is None:
        row["succeeded"] = False
        return row
    phi, regions, problem = _case_inputs(name, T)
    u = np.asarray(answer["u"], dtype=float)[:T]  # stlpy has T+1 controls; the last moves nothing
    states = rollout(problem.system, u)
    rho = float(stl.robustness(phi, states, regions))
    lo, hi = np.asarray(problem.system.u_min), np.asarray(problem.system.u_max)
    u_excess = float(max(np.max(lo - u), np.max(u - hi), 0.0))
    x_excess = problem.bound_violation(states)
    drift = float(np.max(np.abs(states - np.asarray(answer["x"], dtype=float))))
    in_bounds = u_excess <= BOUND_SLACK and x_excess <= BOUND_SLACK
    row.update(robustness=rho, in_bounds=in_bounds, succeeded=bool(rho > 0 and in_bounds))
    notes = []
    if not in_bounds:
        notes.append(f"leaves the bounds (controls by {u_excess:.3g}, states by {x_excess:.3g})")
    if drift > 1e-4:
        notes.append(f"its states differ from the re-simulation by {drift:.3g}")
    if not answer.get("bounded", True):
        notes.append("solver takes no bounds")
    row["reason"] = "; ".join(notes) or row["reason"]
    return row


def _stlpy_python(arg: str | None) -> str | None:
    if arg:
        return arg
    cand = REPO / ".venv-stlpy" / "bin" / "python"
    return str(cand) if cand.is_file() else None


def _git_revision() -> str:
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "benchmarks", "stl", "oracle"], cwd=REPO,
                               capture_output=True, text=True).stdout.strip()
        return rev + ("+dirty" if dirty else "")
    except OSError:
        return "unknown"


def cases(scenario_arg: str | None, horizon_arg: str | None) -> list[Case]:
    from benchmarks.scenarios.stlpy_scenarios import scenarios

    all_sc = scenarios()
    names = list(all_sc) if not scenario_arg else [s.strip() for s in scenario_arg.split(",") if s.strip()]
    unknown = [n for n in names if n not in all_sc]
    if unknown:
        raise SystemExit(f"unknown scenario(s) {', '.join(unknown)}; choose from {', '.join(all_sc)}")
    out = []
    for n in names:
        if horizon_arg:
            hs = [all_sc[n].T if h.strip() == "default" else int(h) for h in horizon_arg.split(",") if h.strip()]
        else:
            hs = [all_sc[n].T, *(SWEEP if n in SWEPT else ())]
        out += [Case(n, T) for T in dict.fromkeys(hs)]
    return out


def main() -> None:
    if "--worker" in sys.argv:
        _worker()
        return
    if len(sys.argv) == 3 and sys.argv[1] == "--render":  # tables and figure again from a run's CSV
        out = Path(sys.argv[2])
        write_outputs(out, read_rows(out / "scenarios.csv"), json.loads((out / "run.json").read_text()))
        return
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", help="comma-separated names (default: all seven)")
    ap.add_argument("--horizons", help="comma-separated horizons, 'default' for each scenario's own "
                                       "(default: its own, and 25,50,100 for EitherOr, NarrowPassage, MultiTarget)")
    ap.add_argument("--out", type=Path, default=REPO / "results" / "scenarios")
    ap.add_argument("--timeout", type=float, default=600.0, help="kill our oracle's case after this many s")
    ap.add_argument("--milp-time-limit", type=float, default=60.0, help="HiGHS's limit per MILP solve (s)")
    ap.add_argument("--nlp-time-limit", type=float, default=20.0, help="IPOPT's limit per solve (s)")
    ap.add_argument("--mode", choices=("best", "fast"), default="best",
                    help="best: certify(best=True, bound=True), the optimum; fast: certify(best=False, "
                         "bound=False), the first witness (the MILP only without one)")
    ap.add_argument("--stlpy", metavar="PYTHON", help="stlpy environment's interpreter (default .venv-stlpy)")
    ap.add_argument("--no-stlpy", action="store_true", help="run our oracle only")
    ap.add_argument("--stlpy-solvers", default=",".join(STLPY_SOLVERS))
    ap.add_argument("--stlpy-timeout", type=float, default=120.0, help="kill a stlpy solver after this many s")
    args = ap.parse_args()
    todo = cases(args.scenarios, args.horizons)
    stlpy_python = None if args.no_stlpy else _stlpy_python(args.stlpy)
    solvers = [s for s in args.stlpy_solvers.split(",") if s] if stlpy_python else []
    bad = [s for s in solvers if s not in STLPY_SOLVERS]
    if bad:
        raise SystemExit(f"unknown stlpy solver(s) {', '.join(bad)}; choose from {', '.join(STLPY_SOLVERS)}")
    meta = {"command": "benchmarks/bench_scenarios.py " + " ".join(sys.argv[1:]), "args": {k: str(v) for k, v in vars(args).items()},
            "git": _git_revision(), "machine": f"{platform.node()} {platform.machine()}, {os.cpu_count()} cores, "
            f"Python {platform.python_version()}", "date": time.strftime("%Y-%m-%d %H:%M:%S"),
            "stlpy_python": stlpy_python, "stlpy_solvers": solvers, "mode": args.mode,
            "cases": [f"{c.scenario} T={c.T}" for c in todo]}
    if not args.no_stlpy and stlpy_python is None:
        print("no stlpy environment (make stlpy-env, or --stlpy PYTHON): our oracle only", file=sys.stderr)
    rows: list[dict[str, Any]] = []
    for case in todo:
        req = {"scenario": case.scenario, "T": case.T, "milp_time_limit": args.milp_time_limit,
               "nlp_time_limit": args.nlp_time_limit, "mode": args.mode}
        ans, _ = _subprocess_json([sys.executable, "-m", "benchmarks.bench_scenarios", "--worker"], req, args.timeout)
        row = {"scenario": case.scenario, "T": case.T, "solver": "ours", **ans}
        row["succeeded"] = bool(ans.get("status") == "feasible" and ans.get("in_bounds")
                                and (ans.get("recheck") or 0) > 0) if ans.get("status") == "feasible" else \
            ans.get("status") == "infeasible"
        if stlpy_python and ans.get("states") is not None:  # stlpy's robustness of our witness
            check, _ = _subprocess_json([stlpy_python, str(SCENARIOS / "stlpy_worker.py")],
                                        {"mode": "robustness", "scenario": case.scenario, "T": case.T,
                                         "states": [ans["states"]]}, 300)
            row["stlpy_rho"] = (check.get("robustness") or [None])[0]
        row.pop("states", None)
        row.pop("controls", None)
        rows.append(row)
        print(f"{case.scenario:18s} T={case.T:<4d} ours          {row['status']:10s} rob {_fmt(row.get('robustness'))} "
              f"{_fmt(row.get('time_s'), 1)} s  {row.get('answered_by') or row.get('reason', '')}", flush=True)
        for s in solvers:
            sreq = {"mode": "solve", "scenario": case.scenario, "T": case.T, "solver": s,
                    "time_limit_s": args.stlpy_timeout}
            sans, wall = _subprocess_json([stlpy_python, str(SCENARIOS / "stlpy_worker.py")], sreq,
                                          args.stlpy_timeout + 30)
            srow = {"scenario": case.scenario, "T": case.T, "solver": f"stlpy:{s}",
                    **judge_stlpy(case.scenario, case.T, sans)}
            if sans.get("status") == "timeout":
                srow["time_s"] = wall
            rows.append(srow)
            print(f"{'':18s} {'':6s} stlpy:{s:12s} {str(srow['status']):10s} rob {_fmt(srow.get('robustness'))} "
                  f"{_fmt(srow.get('time_s'), 1)} s  {'ok' if srow.get('succeeded') else srow.get('reason', '')}",
                  flush=True)
        write_outputs(args.out, rows, meta)
    print(f"wrote {args.out}/scenarios.csv, scenarios.md, run.json")


if __name__ == "__main__":
    main()
