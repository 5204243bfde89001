"""The Dubins car (TeLoGraF's): its numpy step against a hand-written scalar reference of the facts
sheet's equations, torch and CasADi against numpy, finite gradients through the wrap and the clip,
its problem-file parameters and the two TeLoGraF problem files."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from control.files import load_problem, problem_from_dict, problem_to_dict
from control.systems import SYSTEMS, Dubins, LinearSystem, math_for, rollout
from control.uncertainty import StartBox

ca = pytest.importorskip("casadi")

REPO = Path(__file__).parents[2]
CARS = [Dubins(), Dubins(dt=0.3, omega_max=2.0, a_max=0.5, v_min=-1.0, v_max=1.5)]


def reference_step(x: tuple[float, ...], u: tuple[float, ...], car: Dubins) -> tuple[float, float, float, float]:
    """The facts sheet, one scalar at a time: Euler with the previous heading and speed, the heading
    wrapped into [-pi, pi) by whole turns, the speed clipped after its step."""
    qx, qy, th, v = x
    w, a = u
    nth = th + w * car.dt
    while nth >= math.pi:
        nth -= 2 * math.pi
    while nth < -math.pi:
        nth += 2 * math.pi
    nv = min(max(v + a * car.dt, car.v_min), car.v_max)
    return qx + v * math.cos(th) * car.dt, qy + v * math.sin(th) * car.dt, nth, nv


def random_inputs(rng: np.random.Generator, car: Dubins, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(n, 4) states with headings past +-pi and speeds past the clip, (n, 2) controls within the
    bounds, a quarter of them on a bound."""
    x = np.column_stack([rng.uniform(-5, 5, n), rng.uniform(-5, 5, n), rng.uniform(-3.5, 3.5, n),
                         rng.uniform(car.v_min - 0.5, car.v_max + 0.5, n)])
    u = rng.uniform(car.u_min, car.u_max, (n, 2))
    on_bound = rng.random((n, 2)) < 0.25
    signs = np.where(rng.random(int(on_bound.sum())) < 0.5, -1.0, 1.0)
    u[on_bound] = signs * np.broadcast_to(car.u_max, u.shape)[on_bound]
    return x, u


def casadi_step(car: Dubins) -> ca.Function:
    x, u = ca.SX.sym("x", 4), ca.SX.sym("u", 2)
    out = car.step(tuple(x[i] for i in range(4)), tuple(u[j] for j in range(2)), math_for("casadi"))
    return ca.Function("step", [x, u], [ca.vertcat(*out)])


@pytest.mark.parametrize("car", CARS, ids=["telograf", "other"])
def test_the_numpy_step_is_the_facts_sheets_equations(car: Dubins) -> None:
    x, u = random_inputs(np.random.default_rng(0), car, 400)
    got = np.stack(car.step(tuple(x.T), tuple(u.T)), -1)
    want = np.array([reference_step(tuple(xi), tuple(ui), car) for xi, ui in zip(x, u)])
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    assert (got[:, 2] >= -math.pi).all() and (got[:, 2] < math.pi).all()
    assert (got[:, 3] >= car.v_min).all() and (got[:, 3] <= car.v_max).all()
    assert (got[:, 3] == car.v_max).any() and (got[:, 3] == car.v_min).any()  # the clip was exercised
    assert (np.abs(x[:, 2] + u[:, 0] * car.dt - got[:, 2]) > 1).any()  # and the wrap


@pytest.mark.parametrize("car", CARS, ids=["telograf", "other"])
def test_torch_and_casadi_steps_equal_numpys(car: Dubins) -> None:
    x, u = random_inputs(np.random.default_rng(1), car, 200)
    want = np.stack(car.step(tuple(x.T), tuple(u.T)), -1)
    xt, ut = torch.as_tensor(x), torch.as_tensor(u)
    got = torch.stack(car.step(tuple(xt.T), tuple(ut.T), math_for("torch")), -1).numpy()
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    step = casadi_step(car)
    got = np.array([np.asarray(step(xi, ui)).ravel() for xi, ui in zip(x, u)])
    np.testing.assert_allclose(got[:, [0, 1, 3]], want[:, [0, 1, 3]], rtol=0, atol=1e-12)
    # CasADi's heading is unwrapped (the NLP reads it through sin and cos only): whole turns apart
    np.testing.assert_allclose(got[:, 2], x[:, 2] + u[:, 0] * car.dt, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.cos(got[:, 2]), np.cos(want[:, 2]), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.sin(got[:, 2]), np.sin(want[:, 2]), rtol=0, atol=1e-12)


def test_the_nlps_unwrapped_rollout_has_the_numpy_positions_and_speeds() -> None:
    car = Dubins(x0=(1.0, -2.0, 3.0, 0.4))
    u = np.random.default_rng(2).uniform(car.u_min, car.u_max, (64, 2))
    u[:, 0] = np.abs(u[:, 0])  # keep turning left: the heading crosses pi many times
    want = rollout(car, u)
    step, x = casadi_step(car), np.asarray(car.x0)
    states = [x]
    for k in range(64):
        x = np.asarray(step(x, u[k])).ravel()
        states.append(x)
    got = np.array(states)
    assert got[-1, 2] > 3 * math.pi and (np.abs(want[:, 2]) <= math.pi).all()
    np.testing.assert_allclose(got[:, [0, 1, 3]], want[:, [0, 1, 3]], rtol=0, atol=1e-9)
    torch_states = rollout(car, torch.as_tensor(u)).numpy()
    np.testing.assert_allclose(torch_states, want, rtol=0, atol=1e-12)


def test_gradients_through_the_wrap_and_the_clip_are_finite() -> None:
    car = Dubins(x0=(0.0, 0.0, 3.0, 1.9))  # near pi and near v_max: the wrap and the clip act
    u = torch.tensor(np.random.default_rng(3).uniform(car.u_min, car.u_max, (3, 40, 2)), requires_grad=True)
    states = rollout(car, u)
    (states[..., :2].sum() + states[..., 2:].pow(2).sum()).backward()
    assert torch.isfinite(u.grad).all() and (u.grad != 0).any()
    # one step: d theta+ / d omega is dt through the wrap, d v+ / d a is 0 where the clip holds
    x = tuple(torch.tensor([v], dtype=torch.float64) for v in (0.0, 0.0, math.pi - 0.1, 1.9))
    w, a = (torch.tensor([1.0], dtype=torch.float64, requires_grad=True) for _ in range(2))
    _, _, th, v = car.step(x, (w, a), math_for("torch"))
    assert th.item() < 0
    assert torch.autograd.grad(th.sum(), w)[0].item() == pytest.approx(car.dt)
    assert torch.autograd.grad(v.sum(), a)[0].item() == 0.0


def test_features_and_steering() -> None:
    car = Dubins()
    ws = (-5.0, 5.0, -5.0, 5.0)
    got = car.features((2.5, -5.0, math.pi / 2, 1.0), ws)
    assert car.feature_dim == len(got) == 5
    np.testing.assert_allclose(got, (0.75, 0.0, 1.0, 0.0, 0.5), atol=1e-15)
    x = torch.tensor([[1.0, 2.0, 0.3, 0.5], [-4.0, 0.0, -3.0, 2.0]], dtype=torch.float64)
    comps = tuple(x[:, i] for i in range(4))
    torch_features = torch.stack(car.features(comps, ws, math_for("torch")), -1).numpy()
    np.testing.assert_allclose(torch_features, np.stack(car.features(tuple(x.numpy().T), ws), -1), atol=1e-15)
    # a target dead ahead: no turn, speed up; one to the left: turn left; one reached: brake
    omega, a = (g * s for g, s in zip(car.steer_gain, car.steer((0.0, 0.0, 0.0, 0.0), (3.0, 0.0))))
    assert omega == 0.0 and a > 0
    assert car.steer((0.0, 0.0, 0.0, 1.0), (0.0, 3.0))[0] == pytest.approx(math.pi / 2, abs=1e-3)
    assert car.steer((1.0, 1.0, 0.5, 1.0), (1.0, 1.0)) == (0.0, -car.dt)
    assert car.linear_dynamics() is None and SYSTEMS["dubins"] is Dubins


def test_a_problem_file_round_trips_and_defaults_to_telografs_car() -> None:
    d = {"system": {"kind": "dubins", "dt": 0.25, "omega_max": 2, "a_max": 0.5, "v_min": -1, "v_max": 3},
         "T": 30, "x0": [1, 2, 0.5, 0], "workspace": [-5, 5, -5, 5]}
    problem = problem_from_dict(d)
    assert problem.system == Dubins(dt=0.25, omega_max=2.0, a_max=0.5, v_min=-1.0, v_max=3.0, x0=(1.0, 2.0, 0.5, 0.0))
    assert problem_from_dict(problem_to_dict(problem)) == problem
    assert problem_to_dict(problem)["system"] == {"kind": "dubins", "dt": 0.25, "omega_max": 2.0, "a_max": 0.5,
                                                  "v_min": -1.0, "v_max": 3.0}
    assert problem_from_dict({"system": {"kind": "dubins"}}).system == Dubins()
    assert (Dubins().dt, Dubins().u_max, Dubins().v_min, Dubins().v_max) == (0.5, (1.0, 1.0), -0.01, 2.0)


@pytest.mark.parametrize("system, needle", [
    ({"dt": float("nan")}, "system.dt must be finite"),
    ({"dt": -0.5}, "system.dt must be positive"),
    ({"omega_max": 0}, "system.omega_max must be positive"),
    ({"a_max": "fast"}, "system.a_max must be a number"),
    ({"v_min": 3}, "system.v_min = 3 must be below system.v_max = 2"),
    ({"v_min": 1, "v_max": 1}, "system.v_min = 1 must be below system.v_max = 1"),
    ({"v_max": float("inf")}, "system.v_max must be finite"),
    ({"wheelbase": 2}, "unknown field(s) wheelbase"),
])
def test_bad_parameters_name_the_field(system: dict, needle: str) -> None:
    with pytest.raises(ValueError) as err:
        problem_from_dict({"system": {"kind": "dubins", **system}})
    assert needle in str(err.value)
    with pytest.raises(ValueError, match="x0 must have 4 entries"):
        problem_from_dict({"system": {"kind": "dubins"}, "x0": [0, 0, 0]})


def test_the_telograf_problem_files_load() -> None:
    dubins = load_problem(REPO / "benchmarks/problems/telograf_dubins.json")
    linear = load_problem(REPO / "benchmarks/problems/telograf_linear.json")
    for problem in (dubins, linear):
        assert problem.T == 64 and problem.workspace == (-5.0, 5.0, -5.0, 5.0) and problem.disturbance is None
        assert problem.start.low[:2] == (-4.5, -4.5) and problem.start.high[:2] == (4.5, 4.5)
        assert problem_from_dict(problem_to_dict(problem)) == problem
    assert dubins.system == Dubins(x0=(0.0, 0.0, 0.0, 0.5))
    assert dubins.start == StartBox((-4.5, -4.5, -math.pi, 0.0), (4.5, 4.5, math.pi, 1.0))
    assert linear.system == LinearSystem(((1.0, 0.0), (0.0, 1.0)), ((0.5, 0.0), (0.0, 0.5)), (-1.0, -1.0), (1.0, 1.0),
                                         (0.0, 0.0))
    # the Linear env: each step adds u dt to the position
    u = np.random.default_rng(5).uniform(-1, 1, (64, 2))
    np.testing.assert_allclose(rollout(linear.system, u, x0=[1.0, -2.0])[1:],
                               np.array([1.0, -2.0]) + 0.5 * np.cumsum(u, 0), atol=1e-12)
