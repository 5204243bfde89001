"""The MILP with circles keeps its promises: its value bounds the exact robustness from above on
every trajectory (in both polarities), an impossible circle spec is proved infeasible, a program
with circles never claims to be exact, and a reachable circle goal is certified with a witness."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import stl
from control.problem import ControlProblem
from control.systems import DoubleIntegrator, Unicycle, rollout
from oracle.relaxation import RelaxationConfig, milp_robustness, relaxation_bound
from oracle.stl_milp import circle_normals
from specs.spec import Spec

REGIONS = {"C": {"circle": [2.0, 2.0, 0.6]}, "D": {"circle": [1.0, 0.5, 0.4]}, "B": [3.0, 4.0, 0.0, 1.0],
           "FAR": {"circle": [40.0, 40.0, 1.0]}, "C1": {"circle": [1.0, 1.0, 0.5]}, "C2": {"circle": [3.0, 3.0, 0.5]}}
MIXED = (  # circles under even and odd polarity, literal and named
    "F[0,8] in(C) & G[0,8] !in(D)",
    "!(F[0,5] in(C)) | in_circle(1, 1, 0.8)",
    "G[0,4] (in(D) | !in(C)) & F[2,9] in(B)",
    "(!in(D) U[0,6] in(C)) | !G[0,3] in_circle(0.5, 0.2, 0.3)",
)


def random_rollouts(n: int, seed: int, T: int = 10) -> np.ndarray:
    system = Unicycle()
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(system.u_min, float), np.asarray(system.u_max, float)
    return np.stack([rollout(system, rng.uniform(lo, hi, size=(T, system.control_dim))) for _ in range(n)])


def test_polygon_bounds_of_the_norm() -> None:
    """The two facts the encoding rests on: max_i n_i.d <= |d| <= max_i n_i.d / cos(pi/N)."""
    d = np.random.default_rng(0).normal(size=(2000, 2)) * 3
    for sides in (3, 4, 7, 16):
        support = (d @ circle_normals(sides).T).max(axis=1)
        norm = np.linalg.norm(d, axis=1)
        assert np.all(support <= norm + 1e-12) and np.all(norm <= support / math.cos(math.pi / sides) + 1e-12)


@pytest.mark.parametrize("encoding", ["monotone", "exact"])
@pytest.mark.parametrize("text", MIXED)
def test_milp_value_bounds_the_exact_robustness(text: str, encoding: str) -> None:
    """With the states fixed to a rollout, the program's optimum is >= its exact robustness, and
    not far above it (each circle's bound is within |q - c| (1/cos(pi/N) - 1) of its value)."""
    spec = Spec(text, REGIONS)
    for states in random_rollouts(4, seed=len(text)):
        exact = stl.robustness(spec.formula, states, spec.regions_dict)
        milp = milp_robustness(spec, states, encoding=encoding)
        assert milp >= exact - 1e-6, (text, milp, exact)
        assert milp <= exact + 8 * (1 / math.cos(math.pi / 16) - 1) + 1e-6, (text, milp, exact)


@pytest.mark.parametrize("text", MIXED[:2])
def test_relaxation_bound_is_above_every_rollout(text: str) -> None:
    spec, problem = Spec(text, REGIONS), ControlProblem(T=10)
    result = relaxation_bound(spec, problem, RelaxationConfig(time_limit_s=30.0))
    assert result.upper_bound is not None and not result.exact
    best = max(stl.robustness(spec.formula, s, spec.regions_dict) for s in random_rollouts(64, seed=7))
    assert result.upper_bound >= best


@pytest.mark.parametrize("text", [
    "F[0,3] in(FAR)",  # beyond reach
    "F[0,10] (in(C1) & in(C2))",  # disjoint: in both at once
    "G[0,16] in(C1) & G[0,16] in(C2)",
    "F[0,16] (in(C) & !in_circle(2, 2, 0.9))",  # inside C, outside a larger disk around it
])
def test_impossible_circle_specs_are_proved_infeasible(text: str) -> None:
    assert relaxation_bound(Spec(text, REGIONS), ControlProblem()).proved_infeasible


def test_a_linear_program_with_circles_claims_no_exactness() -> None:
    problem = ControlProblem(system=DoubleIntegrator(), T=10, workspace=(0.0, 10.0, 0.0, 10.0))
    boxes = relaxation_bound(Spec("F[0,10] in(B)", REGIONS), problem)
    assert boxes.exact
    circles = relaxation_bound(Spec("F[0,10] in(C)", REGIONS), problem)
    assert not circles.exact and "an upper bound" in circles.reason
    if circles.witness is not None:  # a witness is re-simulated and judged exactly all the same
        rho = stl.robustness(stl.parse("F[0,10] in(C)"), circles.states, Spec("in(C)", REGIONS).regions_dict)
        assert rho == pytest.approx(circles.robustness) and rho > 0
        assert circles.upper_bound >= rho


def _study(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "study.cli", *args], capture_output=True, text=True, timeout=300)


def test_study_solve_certifies_a_reachable_circle(tmp_path: Path) -> None:
    path = tmp_path / "regions.json"
    path.write_text(json.dumps(REGIONS))
    done = _study("solve", "F[0,10] in(C) & G[0,10] !in(D)", "--regions", str(path), "--json")
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout.strip().splitlines()[-1])
    assert out["status"] == "feasible"
    states = np.asarray(out["states"])
    np.testing.assert_allclose(states, rollout(Unicycle(), np.asarray(out["controls"])), atol=1e-9)
    rho = stl.robustness(stl.parse("F[0,10] in(C) & G[0,10] !in(D)"), states, Spec("in(C) & in(D)", REGIONS).regions_dict)
    assert rho > 0 and rho == pytest.approx(out["robustness"])


def test_study_refuses_a_bad_circle_with_one_line(tmp_path: Path) -> None:
    path = tmp_path / "regions.json"
    path.write_text(json.dumps({"C": {"circle": [1.0, 2.0, -0.5]}}))
    done = _study("solve", "F[0,10] in(C)", "--regions", str(path), "--json")
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "region 'C'" in lines[0] and "r > 0" in lines[0]


def test_the_nlp_takes_circles_and_its_witness_is_exact() -> None:
    """A circle goal behind a circle obstacle on the straight path (the guess alone fails): the NLP's
    witness, re-simulated, has exact robustness > 0; a box of the same name builds another NLP."""
    from oracle.nlp import NLPOracle

    regions = {"G": {"circle": [3.0, 3.0, 0.5]}, "O": {"circle": [1.5, 1.5, 0.6]}}
    oracle = NLPOracle()
    spec = Spec("F[0,16] in(G) & G[0,16] !in(O)", regions)
    result = oracle.solve(spec)
    assert result.certified
    states = rollout(Unicycle(), result.controls)
    assert stl.robustness(spec.formula, states, spec.regions_dict) > 0
    boxes = Spec("F[0,16] in(G) & G[0,16] !in(O)", {"G": [2.5, 3.5, 2.5, 3.5], "O": [1.0, 2.0, 1.0, 2.0]})
    assert oracle.solve(boxes).certified and oracle.builds == 2
