"""stlpy's benchmark scenarios in our grammar (benchmarks/scenarios/): the files are current,
load and parse, fit their horizons; the translation of stlpy's until and outside-rectangle
agrees with a naive loop of stlpy's definitions; the random instances are stlpy's draws; the
exact MILP's witness on the smallest scenario re-simulates to positive robustness.

The slow tier adds the exact MILP's witness, the oracle on the three quicker scenarios at their
default horizon, the benchmark script end to end, and (with an stlpy environment, ``make
stlpy-core-env`` or ``make stlpy-env``) stlpy's own robustness on random and region-visiting trajectories.
"""

from __future__ import annotations

import importlib.util
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import stl
from control.files import load_problem
from control.systems import LinearSystem, rollout
from specs.spec import Spec

REPO = Path(__file__).resolve().parents[2]
SCENARIOS = REPO / "benchmarks" / "scenarios"


def _load(name: str, path: Path):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses look their module up while the class is built
    spec.loader.exec_module(module)
    return module


sc_mod = _load("stlpy_scenarios", SCENARIOS / "stlpy_scenarios.py")
INDEX = json.loads((SCENARIOS / "index.json").read_text())
CASES = [(e["name"], int(T), files) for e in INDEX["scenarios"] for T, files in e["horizons"].items()]
EXPECTED = {"ReachAvoid", "EitherOr", "NarrowPassage", "MultiTarget", "RandomMultitarget", "DoorPuzzle",
            "SteppingStones"}


def _regions(name: str) -> dict[str, tuple[float, ...]]:
    entry = next(e for e in INDEX["scenarios"] if e["name"] == name)
    return {k: tuple(v) for k, v in json.loads((SCENARIOS / entry["regions"]).read_text()).items()}


def test_every_scenario_is_there_and_its_files_are_current() -> None:
    assert {e["name"] for e in INDEX["scenarios"]} == EXPECTED
    assert sc_mod.stale() == [], "run: .venv/bin/python benchmarks/scenarios/stlpy_scenarios.py"
    sweep = {e["name"]: sorted(int(T) for T in e["horizons"]) for e in INDEX["scenarios"]}
    assert sweep["EitherOr"] == [20, 25, 50, 100]
    assert sweep["NarrowPassage"] == sweep["MultiTarget"] == [25, 50, 100]


@pytest.mark.parametrize("name,T,files", CASES, ids=[f"{n}-T{T}" for n, T, _ in CASES])
def test_files_load_parse_and_fit_the_horizon(name: str, T: int, files: dict[str, str]) -> None:
    problem = load_problem(SCENARIOS / files["problem"])
    assert problem.T == T and isinstance(problem.system, LinearSystem)
    # stlpy's DoubleIntegrator(2): p' = p + v, v' = v + u (not the exact zero-order hold)
    assert problem.system.linear_dynamics() == (tuple(map(tuple, sc_mod.STLPY_A)), tuple(map(tuple, sc_mod.STLPY_B)))
    assert problem.admits(np.asarray(problem.system.x0)[None, :])
    text = (SCENARIOS / files["formula"]).read_text()
    assert text.endswith("\n") and "\n" not in text[:-1]
    phi = stl.parse(text)
    assert str(phi) == text.strip()  # canonical
    assert phi.horizon == T  # every scenario's windows end exactly at T, as stlpy builds them
    problem.check_horizon(phi)
    regions = _regions(name)
    assert set(stl.region_names(phi)) == set(regions)
    assert math.isfinite(stl.robustness(phi, np.zeros((T + 1, 4)) + problem.system.x0, regions))


def _stlpy_until(p: np.ndarray, q: np.ndarray, a: int, b: int, t: int = 0) -> float:
    """stlpy 0.3.0's ``p.until(q, a, b)`` at t, as its STLTree builds it: for each t' in [a, b]
    the conjunction of p at t+a .. t+t'-1 and q at t+t', then the disjunction over t'."""
    return max(min([p[t + s] for s in range(a, tp)] + [q[t + tp]]) for tp in range(a, b + 1))


def test_the_until_translation_is_stlpys_until() -> None:
    rng = np.random.default_rng(13)
    formula = stl.parse(sc_mod._stlpy_until("x[0] > 0", "x[1] > 0", 0, 6))
    ours_plain = stl.parse("x[0] > 0 U[0,6] x[1] > 0")
    differ = 0
    for _ in range(150):
        x = rng.normal(size=(9, 2)).round(1)  # ties too
        ref = _stlpy_until(x[:, 0], x[:, 1], 0, 6)
        assert stl.robustness(formula, x) == ref
        differ += stl.robustness(ours_plain, x) != ref
    assert differ > 20  # the plain translation would be wrong: the test can tell them apart
    with pytest.raises(ValueError):
        sc_mod._stlpy_until("x[0] > 0", "x[1] > 0", 1, 6)


def test_outside_rectangle_is_not_in() -> None:
    """stlpy's outside_rectangle_formula: max(p_x - x1, x0 - p_x, p_y - y1, y0 - p_y)."""
    rng = np.random.default_rng(4)
    box = (3.0, 5.0, 4.0, 6.0)
    phi = stl.parse("!in(3.0, 5.0, 4.0, 6.0)")
    for p in rng.uniform(0, 8, size=(200, 2)):
        ref = max(p[0] - box[1], box[0] - p[0], p[1] - box[3], box[2] - p[1])
        assert stl.robustness(phi, np.array([[p[0], p[1], 0.0, 0.0]])) == ref


def test_random_instances_are_stlpys_draws() -> None:
    """Values printed by stlpy 0.3.0 itself (RandomMultitarget(1, 5, 2, 25, seed) and
    SteppingStones(15, 15, seed=1)) in its environment."""
    assert _regions("MultiTarget")["O1"] == (4.939321535345923, 6.939321535345923, 6.436704297351775,
                                             8.436704297351774)
    assert _regions("MultiTarget")["T1_2"] == (3.8128931940501425, 4.812893194050142, 5.813047017599905,
                                               6.813047017599905)
    assert _regions("RandomMultitarget")["O1"] == (3.753198042323166, 5.753198042323167, 6.482920440979423,
                                                   8.482920440979424)
    stones = _regions("SteppingStones")
    assert stones["S1"] == (3.753198042323166, 4.753198042323167, 6.482920440979423, 7.482920440979423)
    assert stones["S3"] == (1.3208030173540175, 2.3208030173540175, 0.8310473529191802, 1.8310473529191802)


#: A witness of ReachAvoid: the exact MILP's optimal controls (relaxation_bound, rounded to
#: thirds and sixths), which pass below the obstacle and end in the goal's centre.
REACH_AVOID_CONTROLS = [[0.5, 1 / 6], [0.5, 0.5], [0.0, -0.5], [0.0, 1 / 3], [0.0, 0.5], [-0.5, 0.0],
                        [1 / 6, 0.0], [-0.5, 0.0], [0.5, 0.0], [-0.5, -0.5]]


def _reach_avoid() -> tuple[stl.Formula, dict, object]:
    files = next(f for n, T, f in CASES if n == "ReachAvoid")
    return (stl.parse((SCENARIOS / files["formula"]).read_text()), _regions("ReachAvoid"),
            load_problem(SCENARIOS / files["problem"]))


def _simulate(system, controls) -> np.ndarray:
    """The system's own step, in numpy (control.systems.rollout would import torch: seconds)."""
    x = [tuple(system.x0)]
    for u in controls:
        x.append(system.step(x[-1], tuple(u)))
    return np.array(x, dtype=float)


def test_a_known_witness_of_reach_avoid_resimulates_to_positive_robustness() -> None:
    phi, regions, problem = _reach_avoid()
    states = _simulate(problem.system, REACH_AVOID_CONTROLS)
    np.testing.assert_allclose(states[-1], [7.5, 8.5, 1 / 6, 0.5], atol=1e-12)  # p' = p + v, v' = v + u
    assert stl.robustness(phi, states, regions) == pytest.approx(0.5, abs=1e-9) and problem.admits(states)


# ------------------------------------------------------------- slow ----


@pytest.mark.slow
def test_the_exact_milps_witness_on_reach_avoid_resimulates() -> None:
    from oracle.relaxation import relaxation_bound
    from oracle.result import OracleStatus

    phi, regions, problem = _reach_avoid()
    relax = relaxation_bound(Spec(phi, regions), problem)
    assert relax.status is OracleStatus.FEASIBLE and relax.has_witness, relax.reason
    assert (np.abs(relax.controls) <= 0.5).all()
    states = rollout(problem.system, relax.controls)
    rho = stl.robustness(phi, states, regions)
    assert rho > 0 and problem.admits(states)
    # the optimum: 0.5 is the most a 1 x 1 goal allows, and the obstacle can be passed by that much
    # (HiGHS's optimum may sit on a speed bound, and the witness retry's LPs move it inside by up to
    # oracle.relaxation.RelaxationConfig.polish_margins, which costs robustness of that order)
    assert rho == pytest.approx(0.5, abs=1e-4) and relax.upper_bound >= rho
    assert relax.upper_bound == pytest.approx(0.5, abs=1e-4)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["ReachAvoid", "EitherOr", "NarrowPassage"])
def test_the_oracle_answers_the_quicker_scenarios_at_their_default_horizon(name: str) -> None:
    """The other four take a minute or two each (the MILP runs to its time limit): the benchmark's."""
    from oracle.certify import certify
    from oracle.result import OracleStatus

    entry = next(e for e in INDEX["scenarios"] if e["name"] == name)
    files = entry["horizons"][str(entry["T"])]
    problem = load_problem(SCENARIOS / files["problem"])
    phi = stl.parse((SCENARIOS / files["formula"]).read_text())
    regions = _regions(name)
    res = certify(Spec(phi, regions), problem, best=True)
    assert res.status is not OracleStatus.UNKNOWN, res.reason
    if res.certified:
        states = rollout(problem.system, res.controls)
        assert stl.robustness(phi, states, regions) == res.robustness > 0 and problem.admits(states)


@pytest.mark.slow
def test_bench_scenarios_runs_end_to_end(tmp_path: Path) -> None:
    out = tmp_path / "bench"
    proc = subprocess.run([sys.executable, "-m", "benchmarks.bench_scenarios", "--scenarios",
                           "ReachAvoid", "--out", str(out), "--no-stlpy"],
                          capture_output=True, text=True, timeout=600, cwd=REPO)
    assert proc.returncode == 0, proc.stderr[-2000:]
    import csv

    rows = list(csv.DictReader((out / "scenarios.csv").open()))
    assert [(r["scenario"], r["T"], r["solver"]) for r in rows] == [("ReachAvoid", "10", "ours")]
    assert rows[0]["status"] == "feasible" and float(rows[0]["robustness"]) > 0
    assert rows[0]["answered_by"] in ("NLP", "MILP")
    assert (out / "scenarios.md").is_file() and (out / "run.json").is_file()


def _stlpy_python() -> str | None:
    """STLPY_PYTHON, else `make stlpy-env`'s interpreter, else `make stlpy-core-env`'s (stlpy alone, as CI builds)."""
    for cand in (os.environ.get("STLPY_PYTHON"), str(REPO / ".venv-stlpy" / "bin" / "python"),
                 str(REPO / ".venv-stlpy-core" / "bin" / "python")):
        if cand and Path(cand).is_file():
            return cand
    return None


@pytest.mark.slow
@pytest.mark.skipif(_stlpy_python() is None, reason="no stlpy environment (make stlpy-core-env or make stlpy-env)")
@pytest.mark.parametrize("name,T,files", [c for c in CASES if c[1] <= 50], ids=[f"{n}-T{T}" for n, T, _ in CASES
                                                                               if T <= 50])
def test_stlpy_gives_the_same_robustness(name: str, T: int, files: dict[str, str]) -> None:
    """stlpy's own scenario class and robustness, on random walks and on trajectories that sit in
    each region in turn, against our files and semantics: equal to the last bit."""
    phi = stl.parse((SCENARIOS / files["formula"]).read_text())
    regions = _regions(name)
    problem = load_problem(SCENARIOS / files["problem"])
    rng = np.random.default_rng(T)
    trajectories = []
    ws = problem.workspace
    for k in range(16):
        p = np.cumsum(rng.normal(0, 0.8, size=(T + 1, 2)), 0) + [rng.uniform(ws[0], ws[1]), rng.uniform(ws[2], ws[3])]
        box = list(regions.values())[k % len(regions)]
        p[rng.integers(0, T + 1, size=T // 2)] = [(box[0] + box[1]) / 2, (box[2] + box[3]) / 2]
        trajectories.append(np.concatenate([p, rng.normal(size=(T + 1, 2))], 1))
    req = {"mode": "robustness", "scenario": name, "T": T, "states": [x.tolist() for x in trajectories]}
    proc = subprocess.run([_stlpy_python(), str(SCENARIOS / "stlpy_worker.py")], input=json.dumps(req),
                          capture_output=True, text=True, timeout=300)
    theirs = json.loads(proc.stdout)["robustness"]
    ours = [float(stl.robustness(phi, x, regions)) for x in trajectories]
    assert ours == theirs
