"""Problem files (README, "Problems"; every field: docs/cli.md, "Problem files in full") and the systems they name: parsing, round trips,
one clear error per bad field; the linear system's step against A x + B u in every backend."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from control.files import load_problem, problem_from_dict, problem_to_dict
from control.problem import ControlProblem
from control.systems import NUMPY, SYSTEMS, DoubleIntegrator, LinearSystem, Unicycle, math_for, rollout
from specs.sampler import sampler_for

ca = pytest.importorskip("casadi")

#: The README's problem-file examples, filled in.
UNICYCLE = {"system": {"kind": "unicycle", "v_max": 1.5, "omega_max": 1.5708, "dt": 1.0},
            "T": 16, "x0": [0, 0, 0], "workspace": [0, 5, 0, 5]}
DOUBLE_INTEGRATOR = {"system": {"kind": "double_integrator", "dt": 1.0, "u_max": 1.0},
                     "T": 20, "x0": [0, 0, 0, 0], "workspace": [0, 10, 0, 10]}
LINEAR = {"system": {"kind": "linear", "A": [[1, 0, 1, 0], [0, 1, 0, 1], [0, 0, 1, 0], [0, 0, 0, 1]],
                     "B": [[0.5, 0], [0, 0.5], [1, 0], [0, 1]], "u_min": [-1, -1], "u_max": [1, 1]},
          "T": 25, "x0": [0, 0, 0, 0], "x_min": [None, None, -1, -1], "x_max": [None, None, 1, 1],
          "workspace": [0, 10, 0, 10]}


def test_the_contract_examples_parse_and_round_trip(tmp_path: Path) -> None:
    for d, kind, system_type in ((UNICYCLE, "unicycle", Unicycle), (DOUBLE_INTEGRATOR, "double_integrator",
                                                                     DoubleIntegrator), (LINEAR, "linear", LinearSystem)):
        path = tmp_path / f"{kind}.json"
        path.write_text(json.dumps(d))
        problem = load_problem(path)
        assert isinstance(problem.system, system_type) and problem.system.kind == kind and SYSTEMS[kind] is system_type
        assert problem.T == d["T"] and problem.workspace == tuple(map(float, d["workspace"]))
        assert problem.system.x0 == tuple(map(float, d["x0"]))
        assert problem_from_dict(json.loads(json.dumps(problem_to_dict(problem)))) == problem
    lin = problem_from_dict(LINEAR)
    assert lin.x_min == (-math.inf, -math.inf, -1.0, -1.0) and lin.x_max == (math.inf, math.inf, 1.0, 1.0)
    assert problem_to_dict(lin)["x_min"] == [None, None, -1.0, -1.0]
    assert problem_from_dict(DOUBLE_INTEGRATOR).system == DoubleIntegrator(dt=1.0, a_max=1.0)


def test_the_paper_problem_is_the_default_and_defaults_fill_in() -> None:
    paper = ControlProblem()
    assert problem_from_dict(problem_to_dict(paper)) == paper
    assert problem_from_dict({"system": {"kind": "unicycle"}}) == paper  # T, x0, workspace, parameters
    assert problem_from_dict({"system": {"kind": "linear", "A": [[1, 0], [0, 1]], "B": [[1], [0]], "u_min": [-1],
                                         "u_max": [1]}, "x_min": [None, None]}).x_min is None  # all null: none
    assert sampler_for(paper) == type(sampler_for(paper))()  # the paper's templates sampled as always


@pytest.mark.parametrize("change, needle", [
    ({"system": {"kind": "car"}}, 'unknown system kind "car"'),
    ({"system": {"kind": "unicycle", "v_max": float("nan")}}, "system.v_max must be finite"),
    ({"system": {"kind": "unicycle", "wheels": 3}}, "unknown field(s) wheels"),
    ({"system": {"kind": "double_integrator", "u_max": -1}}, "system.u_max must be positive"),
    ({"x0": [0, 0]}, "x0 must have 3 entries"),
    ({"x0": [0, 0, float("inf")]}, "x0[2] must be finite"),
    ({"T": 0}, "T must be an integer"),
    ({"T": 16.5}, "T must be an integer"),
    ({"T": True}, "T must be an integer"),
    ({"workspace": [0, 5, 5, 0]}, "workspace must be"),
    ({"colour": "red"}, "unknown field(s) colour"),
    ({"x_min": [0, 0, 0], "x_max": [1, 1, 0]}, "x_min[2] = 0 must be below x_max[2] = 0"),
    ({"x_min": [1, None, None]}, "x0[0] = 0 lies outside the state bounds"),
    ({"system": "unicycle"}, "must be an object"),
])
def test_bad_unicycle_files_name_the_field(change: dict, needle: str) -> None:
    with pytest.raises(ValueError) as err:
        problem_from_dict({**UNICYCLE, **change})
    assert needle in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize("system, needle", [
    ({"A": [[1, 0, 0], [0, 1, 0]]}, "system.A must be square"),
    ({"A": [[1, 0], [0]]}, "row 1 has 1 entries"),
    ({"B": [[1], [0], [0]]}, "system.B must have 2 rows"),
    ({"B": [[1, 0], [0]]}, "row 1 has 1 entries"),
    ({"B": [[float("nan")], [0]]}, "system.B[0][0] must be finite"),
    ({"u_min": [-1, -1]}, "system.u_min must have 1 entries (one per control component)"),
    ({"u_min": [2], "u_max": [1]}, "system.u_min[0] = 2 must be below system.u_max[0] = 1"),
    ({"u_min": [1], "u_max": [1]}, "must be below"),
    ({"A": [[1]], "B": [[1]]}, "2..64 state components"),
    ({"A": "eye"}, "system.A must be a non-empty list of rows"),
    ({"u_max": None}, "system.u_max must be a list of numbers"),
])
def test_bad_linear_systems_name_the_field(system: dict, needle: str) -> None:
    base = {"kind": "linear", "A": [[1, 1], [0, 1]], "B": [[0], [1]], "u_min": [-1], "u_max": [1]}
    with pytest.raises(ValueError) as err:
        problem_from_dict({"system": {**base, **system}, "T": 5, "x0": [0, 0]})
    assert needle in str(err.value)
    with pytest.raises(ValueError, match="needs B"):
        problem_from_dict({"system": {k: v for k, v in base.items() if k != "B"}})


@pytest.mark.parametrize("change, needle", [
    ({"system": {"kind": "linear", "A": [[1e300, 0], [0, 1]], "B": [[1], [0]], "u_min": [-1], "u_max": [1]},
      "x0": [0, 0]}, "system.A[0][0] must be at most 1e+06 in magnitude, got 1e+300"),
    ({"system": {"kind": "unicycle", "v_max": 2e6}}, "system.v_max must be at most 1e+06"),
    ({"workspace": [0, 5, -1e7, 5]}, "workspace[2] must be at most 1e+06"),
    ({"x0": [0, 0, -1e9]}, "x0[2] must be at most 1e+06"),
    # each entry small, but 10^t x0 passes 1e15 at step 15
    ({"system": {"kind": "linear", "A": [[10, 0], [0, 1]], "B": [[1], [0]], "u_min": [-1], "u_max": [1]},
      "x0": [1, 0], "T": 20}, "states can grow to 1.11e+15 in magnitude by step 15 of T = 20"),
    ({"T": 501}, "T must be an integer in 1..500"),
    ({"T": 10_000}, "the oracle's programs grow with T squared"),
])
def test_magnitudes_and_horizons_that_overflow_or_hang_are_refused(change: dict, needle: str) -> None:
    with pytest.raises(ValueError) as err:
        problem_from_dict({**UNICYCLE, **change})
    assert needle in str(err.value) and "\n" not in str(err.value)


def test_the_reach_bound_admits_stable_and_slow_systems_at_the_longest_horizon() -> None:
    from control.files import MAX_REACH, MAX_T, reach_bound

    c, s = math.cos(0.3), math.sin(0.3)  # a rotation: |A| entrywise would grow as 1.25^t, A^t does not
    for system in ({"kind": "linear", "A": [[c, -s], [s, c]], "B": [[1], [0]], "u_min": [-1], "u_max": [1]},
                   {"kind": "double_integrator", "dt": 1.0, "u_max": 1.0}):
        problem = problem_from_dict({"system": system, "T": MAX_T})
        bound, t = reach_bound(problem)
        assert t == MAX_T + 1 and 0 < bound < MAX_REACH
    # the double integrator from rest: ||B|| = 1 and ||A^k|| = 1 + k, so the bound is sum_{k<10} (1 + k)
    assert reach_bound(problem_from_dict({"system": {"kind": "double_integrator"}, "T": 10}))[0] == 55.0
    assert reach_bound(ControlProblem()) == (0.0, 17)  # the unicycle is not linear


def test_unreadable_files_name_the_file(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="cannot read problem file"):
        load_problem(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match=f"problem file {bad} is not JSON"):
        load_problem(bad)
    bad.write_text("[1, 2]")
    with pytest.raises(ValueError, match="holds one JSON object"):
        load_problem(bad)
    bad.write_text('{"system": {"kind": "unicycle"}, "T": NaN}')  # json reads NaN; we refuse it
    with pytest.raises(ValueError, match="T must be an integer"):
        load_problem(bad)


# ---------------------------------------------------------------- systems ----


def _casadi_step(system, x, u):
    xs, us = ca.SX.sym("x", system.state_dim), ca.SX.sym("u", system.control_dim)
    out = ca.vertcat(*system.step(tuple(xs[i] for i in range(system.state_dim)),
                                  tuple(us[j] for j in range(system.control_dim)), math_for("casadi")))
    return np.array(ca.Function("f", [xs, us], [out])(x, u)).ravel()


@pytest.mark.parametrize("n, m", [(2, 1), (3, 2), (5, 3)])
def test_linear_step_is_a_x_plus_b_u_in_every_backend(n: int, m: int) -> None:
    rng = np.random.default_rng(n)
    a, b = rng.normal(size=(n, n)), rng.normal(size=(n, m))
    a[0, 1] = 0.0  # zero coefficients are skipped, not mis-added
    b[-1] = 0.0  # a control-free row
    system = LinearSystem(tuple(map(tuple, a)), tuple(map(tuple, b)), (-1.0,) * m, (1.0,) * m, (0.0,) * n)
    assert (system.state_dim, system.control_dim, system.feature_dim) == (n, m, n)
    assert len(system.control_labels) == m and system.linear_dynamics() == (system.A, system.B)
    x, u = rng.normal(size=n), rng.uniform(-1, 1, size=m)
    want = a @ x + b @ u
    np.testing.assert_allclose(np.array(system.step(tuple(x), tuple(u), NUMPY)), want, rtol=1e-12, atol=1e-12)
    got = system.step(tuple(torch.as_tensor(x)), tuple(torch.as_tensor(u)), math_for("torch"))
    np.testing.assert_allclose(torch.stack(got).numpy(), want, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(_casadi_step(system, x, u), want, rtol=1e-12, atol=1e-12)
    controls = rng.uniform(-1, 1, size=(7, m))
    states = rollout(system, controls, x)
    for k in range(7):
        np.testing.assert_allclose(states[k + 1], a @ states[k] + b @ controls[k], rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="A \\(n x n\\), B \\(n x m\\)"):
        LinearSystem(((1.0,),), ((1.0, 2.0),), (0.0,), (1.0,), (0.0,))


def test_the_double_integrators_matrices_are_its_step() -> None:
    rng = np.random.default_rng(1)
    for h in (1.0, 0.3):
        system = DoubleIntegrator(dt=h)
        a, b = (np.array(m_) for m_ in system.linear_dynamics())
        x, u = rng.normal(size=4), rng.uniform(-1, 1, size=2)
        np.testing.assert_allclose(np.array(system.step(tuple(x), tuple(u))), a @ x + b @ u, rtol=1e-14, atol=1e-14)
    assert Unicycle().linear_dynamics() is None


def test_each_system_has_its_own_features() -> None:
    x = np.array([[1.0, 2.0, 0.3, -0.4]])
    comps = tuple(torch.as_tensor(x[:, i]) for i in range(4))
    uni = Unicycle().features(comps[:3], (0.0, 5.0, 0.0, 5.0), math_for("torch"))
    np.testing.assert_array_equal(torch.stack(uni, -1).numpy(), [[1.0 / 5, 2.0 / 5, math.sin(0.3), math.cos(0.3)]])
    di = DoubleIntegrator().features(comps, (-1.0, 9.0, 0.0, 4.0), math_for("torch"))
    # positions across the workspace, the velocities as they are: nothing is read as a heading
    np.testing.assert_allclose(torch.stack(di, -1).numpy(), [[0.2, 0.5, 0.3, -0.4]])
    assert Unicycle.feature_dim == DoubleIntegrator.feature_dim == 4


def test_state_bounds_admit_and_measure_violations() -> None:
    problem = problem_from_dict(LINEAR)
    inside = np.zeros((3, 4))
    assert problem.admits(inside) and problem.bound_violation(inside) == 0.0
    outside = inside.copy()
    outside[2, 3] = 1.25
    assert not problem.admits(outside) and problem.bound_violation(outside) == pytest.approx(0.25)
    assert ControlProblem().admits(np.full((2, 3), 1e9))  # no bounds: everything
    lo, hi = problem.state_bounds(inside=1e-6)
    assert lo[2] == pytest.approx(-1 + 1e-6) and hi[3] == pytest.approx(1 - 1e-6) and lo[0] == -math.inf


# ---- uncertainty: a start distribution and a disturbance (README, "Problems") ----

BOX = {"uniform": {"low": [0, 0, -0.5], "high": [1, 1, 0.5]}}


def test_a_start_box_and_a_disturbance_parse_and_round_trip() -> None:
    from control.uncertainty import Disturbance, StartBox

    problem = problem_from_dict({**UNICYCLE, "x0": BOX, "disturbance": {"kind": "gaussian", "std": [0.1, 0.1, 0]}})
    assert problem.start == StartBox((0.0, 0.0, -0.5), (1.0, 1.0, 0.5))
    assert problem.system.x0 == (0.5, 0.5, 0.0)  # the box's centre
    assert problem.disturbance == Disturbance("gaussian", (0.1, 0.1, 0.0))
    d = problem_to_dict(problem)
    assert d["x0"] == {"uniform": {"low": [0.0, 0.0, -0.5], "high": [1.0, 1.0, 0.5]}}
    assert d["disturbance"] == {"kind": "gaussian", "std": [0.1, 0.1, 0.0]}
    assert problem_from_dict(json.loads(json.dumps(d))) == problem
    uniform = problem_from_dict({**DOUBLE_INTEGRATOR, "x0": {"uniform": {"low": [1, 1, 0, 0], "high": [1, 2, 0, 0]}},
                                 "disturbance": {"kind": "uniform", "bound": [0.05, 0.05, 0, 0]}})
    assert uniform.disturbance.kind == "uniform" and uniform.system.x0 == (1.0, 1.5, 0.0, 0.0)
    assert problem_from_dict(problem_to_dict(uniform)) == uniform
    # without them: no new keys, the same object as before
    assert set(problem_to_dict(problem_from_dict(UNICYCLE))) == {"system", "T", "x0", "workspace"}
    assert problem_from_dict(UNICYCLE).start is None and problem_from_dict(UNICYCLE).disturbance is None


def test_a_start_box_samples_inside_and_a_problem_moves_its_start() -> None:
    problem = problem_from_dict({**UNICYCLE, "x0": BOX})
    x = problem.start.sample(np.random.default_rng(0), 500)
    assert x.shape == (500, 3) and (x >= [0, 0, -0.5]).all() and (x <= [1, 1, 0.5]).all()
    moved = problem.starting_at(x[0])
    assert moved.system.x0 == tuple(x[0]) and moved.start == problem.start and moved.T == problem.T
    with pytest.raises(ValueError, match="x0 must be 3 finite numbers"):
        problem.starting_at([0, 0])
    with pytest.raises(ValueError, match="x0 must be 3 finite numbers"):
        problem.starting_at([0, 0, float("nan")])


@pytest.mark.parametrize("change, needle", [
    ({"x0": {"uniform": {"low": [0, 0, 0], "high": [1, 1]}}}, "x0.uniform.high must have 3 entries"),
    ({"x0": {"uniform": {"low": [0, float("nan"), 0], "high": [1, 1, 1]}}}, "x0.uniform.low[1] must be finite"),
    ({"x0": {"uniform": {"low": [0, 2, 0], "high": [1, 1, 1]}}}, "x0.uniform.low[1] = 2 must not be above"),
    ({"x0": {"uniform": {"low": [0, 0, 0]}}}, "x0.uniform needs high"),
    ({"x0": {"uniform": {"low": [0, 0, 0], "high": [1, 1, 1], "mode": 0}}}, "x0.uniform has unknown field(s) mode"),
    ({"x0": {"gaussian": {"mean": [0, 0, 0]}}}, "x0 must be a list of numbers or"),
    ({"x0": {"uniform": {"low": [0, 0, 0], "high": [1, 1, 1]}}, "x_max": [0.5, None, None]},
     "the x0 box's component 0, [0, 1], leaves the state bounds"),
    ({"disturbance": {"kind": "gaussian", "std": [0.1, -0.1, 0]}}, "disturbance.std[1] must be >= 0"),
    ({"disturbance": {"kind": "gaussian", "std": [0.1, 0.1]}}, "disturbance.std must have 3 entries"),
    ({"disturbance": {"kind": "gaussian", "std": [0.1, float("nan"), 0]}}, "disturbance.std[1] must be finite"),
    ({"disturbance": {"kind": "gaussian", "bound": [0.1, 0.1, 0]}}, "disturbance gaussian has unknown field(s) bound"),
    ({"disturbance": {"kind": "uniform"}}, "a uniform disturbance needs bound"),
    ({"disturbance": {"kind": "laplace", "scale": [1, 1, 1]}}, 'unknown disturbance kind "laplace"'),
    ({"disturbance": [0.1, 0.1, 0]}, "disturbance must be an object"),
])
def test_bad_uncertainty_names_the_field(change: dict, needle: str) -> None:
    with pytest.raises(ValueError) as err:
        problem_from_dict({**UNICYCLE, **change})
    assert needle in str(err.value) and "\n" not in str(err.value)


def test_the_committed_x0_box_problem_loads() -> None:
    problem = load_problem(Path(__file__).parents[2] / "benchmarks/problems/unicycle_x0box.json")
    assert isinstance(problem.system, Unicycle) and problem.T == 16 and problem.workspace == (0.0, 5.0, 0.0, 5.0)
    assert (problem.system.v_max, problem.system.omega_max, problem.system.dt) == (1.5, 1.5708, 1.0)
    assert problem.start.low == (0.0, 0.0, -math.pi / 4) and problem.start.high == (1.0, 1.0, math.pi / 4)
    assert problem.system.x0 == (0.5, 0.5, 0.0)
    assert problem.disturbance.kind == "gaussian" and problem.disturbance.scale == (0.15, 0.15, 0.0)
    assert problem_from_dict(problem_to_dict(problem)) == problem


def test_an_integer_beyond_a_floats_range_is_refused_naming_the_field() -> None:
    from control.files import problem_from_dict

    for field, value in (("x0", [10 ** 400, 0, 0]), ("workspace", [0, 10 ** 400, 0, 5])):
        with pytest.raises(ValueError, match=rf"{field}\[\d\] must be at most .* an integer of \d+ digits"):
            problem_from_dict({"system": {"kind": "unicycle"}, field: value})


def test_a_disturbance_kind_that_is_not_text_is_refused() -> None:  # found by the fuzz tier
    from control.files import problem_from_dict

    for kind in (["gaussian"], {"a": 1}, 3, None):
        with pytest.raises(ValueError, match="unknown disturbance kind"):
            problem_from_dict({"system": {"kind": "unicycle"}, "disturbance": {"kind": kind, "std": [0, 0, 0]}})
