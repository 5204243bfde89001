"""Dynamics: numpy, torch and CasADi steps agree; the unicycle's chord form is the exact arc.

References: the arc solution of the continuous unicycle under constant controls,
evaluated in 50-digit arithmetic (mpmath) so tiny omega has no cancellation; the
closed form of the double integrator.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from control.problem import ControlProblem
from control.systems import DoubleIntegrator, Unicycle, math_for, rollout
from stl import parse

ca = pytest.importorskip("casadi")
mpmath = pytest.importorskip("mpmath")


def arc_step(x, u, dt: float) -> tuple[float, float, float]:
    """The unicycle's exact solution, straight from the ODE, at 50 digits."""
    with mpmath.workdps(50):
        qx, qy, th = (mpmath.mpf(float(v)) for v in x)
        v, w = (mpmath.mpf(float(c)) for c in u)
        dt = mpmath.mpf(dt)
        if w == 0:
            nx, ny = qx + v * dt * mpmath.cos(th), qy + v * dt * mpmath.sin(th)
        else:
            nx = qx + v / w * (mpmath.sin(th + w * dt) - mpmath.sin(th))
            ny = qy - v / w * (mpmath.cos(th + w * dt) - mpmath.cos(th))
        return float(nx), float(ny), float(th + w * dt)


def casadi_step(system):
    x = ca.SX.sym("x", system.state_dim)
    u = ca.SX.sym("u", system.control_dim)
    nxt = system.step(tuple(x[i] for i in range(system.state_dim)), tuple(u[j] for j in range(system.control_dim)), math_for("casadi"))
    out = ca.vertcat(*nxt)
    return ca.Function("step", [x, u], [out]), ca.Function("step_jacobian", [x, u], [ca.jacobian(out, ca.vertcat(x, u))])


def numpy_step(system, x, u):
    return np.array(system.step(tuple(np.float64(v) for v in x), tuple(np.float64(c) for c in u)), dtype=np.float64)


def torch_step(system, x, u):
    xt = torch.as_tensor(np.asarray(x, dtype=np.float64))
    ut = torch.as_tensor(np.asarray(u, dtype=np.float64))
    out = system.step(tuple(xt[i] for i in range(len(x))), tuple(ut[j] for j in range(len(u))), math_for("torch"))
    return torch.stack(out).numpy()


def random_controls(rng, system, size):
    lo, hi = np.array(system.u_min), np.array(system.u_max)
    return rng.uniform(lo, hi, size=(*size, system.control_dim))


# ------------------------------------------------------------ unicycle ----


@pytest.mark.parametrize("dt", [1.0, 0.5])
def test_unicycle_backends_agree_step_by_step(dt):
    system = Unicycle(dt=dt)
    f_ca, _ = casadi_step(system)
    rng = np.random.default_rng(0)
    x = np.array(system.x0, dtype=np.float64)
    for u in random_controls(rng, system, (60,)):
        xn = numpy_step(system, x, u)
        np.testing.assert_allclose(torch_step(system, x, u), xn, rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(np.array(f_ca(x, u)).ravel(), xn, rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(xn, arc_step(x, u, dt), rtol=1e-12, atol=1e-12)
        x = xn


def test_unicycle_rollouts_agree_with_casadi_steps():
    system = Unicycle()
    f_ca, _ = casadi_step(system)
    rng = np.random.default_rng(1)
    U = random_controls(rng, system, (5, 16))
    x0 = rng.uniform(0, 5, size=(5, 3))
    xs_np = rollout(system, U, x0)
    xs_t = rollout(system, torch.as_tensor(U), torch.as_tensor(x0))
    assert xs_np.shape == (5, 17, 3) and tuple(xs_t.shape) == (5, 17, 3)
    np.testing.assert_allclose(xs_t.numpy(), xs_np, rtol=1e-12, atol=1e-12)
    for b in range(5):
        x = x0[b]
        np.testing.assert_array_equal(xs_np[b, 0], x)
        for k in range(16):
            x = np.array(f_ca(x, U[b, k])).ravel()
            np.testing.assert_allclose(xs_np[b, k + 1], x, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(x, arc_step(xs_np[b, k], U[b, k], 1.0), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("omega", [0.0, -0.0, 1e-12, 1e-9, -1e-9, 1e-6, 1e-5, 9.99e-5, 1e-4, 1.001e-4, -1e-4, 1e-3, 0.1, math.pi / 2])
@pytest.mark.parametrize("backend", ["numpy", "torch", "casadi"])
def test_chord_form_equals_arc_near_zero_turn_rate(omega, backend):
    system = Unicycle()
    f_ca, _ = casadi_step(system)
    step = {
        "numpy": lambda x, u: numpy_step(system, x, u),
        "torch": lambda x, u: torch_step(system, x, u),
        "casadi": lambda x, u: np.array(f_ca(x, u)).ravel(),
    }[backend]
    for x, v in [((0.0, 0.0, 0.0), 1.5), ((1.0, -2.0, 0.7), -0.9), ((3.0, 4.0, -2.5), 1.2)]:
        got = step(x, (v, omega))
        np.testing.assert_allclose(got, arc_step(x, (v, omega), 1.0), rtol=1e-14, atol=1e-14)
        # continuity: within O(omega) of the straight-line step (position by |v| omega / 2,
        # heading by omega)
        straight = arc_step(x, (v, 0.0), 1.0)
        assert np.abs(got - straight).max() <= max(abs(v) / 2, 1.0) * abs(omega) * (1 + 1e-6) + 1e-15


def test_torch_gradient_at_zero_turn_rate_is_finite_and_exact():
    system = Unicycle()
    _, jac_ca = casadi_step(system)
    m = math_for("torch")
    for th0, v0 in [(0.0, 1.0), (0.7, -1.3), (2.0, 0.4)]:
        x = torch.tensor([0.5, -1.0, th0], dtype=torch.float64, requires_grad=True)
        u = torch.tensor([v0, 0.0], dtype=torch.float64, requires_grad=True)
        out = system.step(tuple(x), tuple(u), m)
        rows = [torch.cat(torch.autograd.grad(o, (x, u), retain_graph=True)) for o in out]
        J = torch.stack(rows).numpy()
        assert np.isfinite(J).all()
        # d/d omega of the arc solution at omega = 0 (dt = 1): (-v sin th / 2, v cos th / 2, 1)
        np.testing.assert_allclose(J[:, 4], [-v0 * math.sin(th0) / 2, v0 * math.cos(th0) / 2, 1.0], atol=1e-12)
        # d/d v and d/d theta: straight line
        np.testing.assert_allclose(J[:, 3], [math.cos(th0), math.sin(th0), 0.0], atol=1e-12)
        np.testing.assert_allclose(J[:, 2], [-v0 * math.sin(th0), v0 * math.cos(th0), 1.0], atol=1e-12)
        Jc = np.array(jac_ca(x.detach().numpy(), u.detach().numpy()))
        np.testing.assert_allclose(Jc, J, atol=1e-12)


def test_torch_rollout_gradient_finite_with_zero_controls():
    U = torch.zeros(2, 16, 2, dtype=torch.float64, requires_grad=True)
    xs = rollout(Unicycle(), U)
    (g,) = torch.autograd.grad(xs.sum(), U)
    assert torch.isfinite(g).all() and g.abs().sum() > 0


# --------------------------------------------------------- rollout API ----


@pytest.mark.parametrize("system", [Unicycle(), DoubleIntegrator()], ids=["unicycle", "double_integrator"])
def test_rollout_shapes(system):
    rng = np.random.default_rng(2)
    n, mdim = system.state_dim, system.control_dim
    U = random_controls(rng, system, (4, 7))
    assert rollout(system, U).shape == (4, 8, n)
    assert rollout(system, U[0]).shape == (8, n)
    assert tuple(rollout(system, torch.as_tensor(U)).shape) == (4, 8, n)
    assert tuple(rollout(system, torch.as_tensor(U[0])).shape) == (8, n)
    assert rollout(system, np.zeros((0, mdim))).shape == (1, n)
    # a batched rollout is the single rollouts stacked; x0 defaults to system.x0
    np.testing.assert_allclose(rollout(system, U)[2], rollout(system, U[2]), rtol=0, atol=0)
    np.testing.assert_array_equal(rollout(system, U)[:, 0], np.broadcast_to(system.x0, (4, n)))
    x0 = rng.uniform(0, 1, size=n)
    np.testing.assert_array_equal(rollout(system, U, x0)[:, 0], np.broadcast_to(x0, (4, n)))


@pytest.mark.parametrize("shape", [(16,), (16, 3), (16, 1), (2, 16, 3), (2, 2, 16, 2), ()])
@pytest.mark.parametrize("kind", ["numpy", "torch"])
def test_bad_control_shapes_raise_value_error(shape, kind):
    U = np.zeros(shape)
    with pytest.raises(ValueError):
        rollout(Unicycle(), U if kind == "numpy" else torch.as_tensor(U))


# -------------------------------------------------- double integrator ----


def test_double_integrator_matches_closed_form():
    rng = np.random.default_rng(3)
    for h in (1.0, 0.3):
        system = DoubleIntegrator(dt=h)
        U = random_controls(rng, system, (16,))
        x0 = rng.uniform(-1, 1, size=4)
        xs = rollout(system, U, x0)
        xs_t = rollout(system, torch.as_tensor(U), torch.as_tensor(x0)).numpy()
        np.testing.assert_allclose(xs_t, xs, rtol=1e-13, atol=1e-13)
        f_ca, _ = casadi_step(system)
        for N in range(17):
            a = U[:N]
            weights = (N - np.arange(N) - 0.5)[:, None]
            q = x0[:2] + N * h * x0[2:] + h * h * (weights * a).sum(axis=0)
            v = x0[2:] + h * a.sum(axis=0)
            np.testing.assert_allclose(xs[N], np.concatenate([q, v]), rtol=1e-12, atol=1e-12)
            if N:
                np.testing.assert_allclose(np.array(f_ca(xs[N - 1], U[N - 1])).ravel(), xs[N], rtol=1e-13, atol=1e-13)
    # constant acceleration from rest: q = a t^2 / 2
    xs = rollout(DoubleIntegrator(), np.tile([0.5, -0.25], (6, 1)))
    t = np.arange(7.0)
    np.testing.assert_allclose(xs[:, 0], 0.25 * t**2)
    np.testing.assert_allclose(xs[:, 1], -0.125 * t**2)


# -------------------------------------------------------------- problem ----


def test_control_problem_defaults_and_horizon_check():
    problem = ControlProblem()
    assert problem.T == 16 and isinstance(problem.system, Unicycle)
    assert problem.system.dt == 1.0 and problem.system.v_max == 1.5
    assert problem.system.omega_max == pytest.approx(math.pi / 2)
    problem.check_horizon(parse("F[0,10] G[0,6] in(A)"))  # horizon 16: fine
    with pytest.raises(ValueError, match="horizon"):
        problem.check_horizon(parse("F[0,10] G[0,7] in(A)"))
