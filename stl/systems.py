"""Discrete-time systems, each a single ``step`` written once for numpy, torch and CasADi.

``step`` works on tuples of state and control components and a math namespace
(:data:`NUMPY`, :data:`TORCH`, :data:`CASADI`), so the same code builds the torch
rollout, the numpy re-simulation and the CasADi dynamics constraints.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any, Sequence

import numpy as np

from stl.syntax import Formula

#: The paper's horizon T: 16 controls, 17 states. The one source of T = 16.
HORIZON = 16

# ------------------------------------------------------------- math ----


def _casadi_sinc(z: Any) -> Any:
    import casadi as ca

    small = ca.fabs(z) < 1e-4
    safe = ca.if_else(small, 1.0, z)  # keeps sin(z)/z finite in the branch not taken
    return ca.if_else(small, 1.0 - z * z / 6.0, ca.sin(safe) / safe)


def _casadi() -> SimpleNamespace:
    import casadi as ca

    return SimpleNamespace(sin=ca.sin, cos=ca.cos, sinc=_casadi_sinc)


def _torch() -> SimpleNamespace:
    import torch

    return SimpleNamespace(sin=torch.sin, cos=torch.cos, sinc=lambda z: torch.sinc(z / math.pi))


#: Math namespaces: sin, cos and the unnormalised sinc(z) = sin(z)/z.
NUMPY = SimpleNamespace(sin=np.sin, cos=np.cos, sinc=lambda z: np.sinc(z / np.pi))


def math_for(backend: str) -> SimpleNamespace:
    """``'numpy'``, ``'torch'`` or ``'casadi'``."""
    if backend == "numpy":
        return NUMPY
    if backend == "torch":
        return _torch()
    if backend == "casadi":
        return _casadi()
    raise ValueError(f"unknown backend {backend!r}")


# ---------------------------------------------------------- systems ----


@dataclass(frozen=True)
class Unicycle:
    """State (q_x, q_y, theta), control (v, omega), exact zero-order hold.

    The chord form ``q+ = q + v dt sinc(omega dt / 2) [cos, sin](theta + omega dt / 2)``,
    ``theta+ = theta + omega dt`` is the exact solution of the continuous unicycle
    under constant controls, with no branch at omega = 0.
    """

    dt: float = 1.0
    v_max: float = 1.5
    omega_max: float = math.pi / 2
    x0: tuple[float, ...] = (0.0, 0.0, 0.0)
    state_dim: int = field(default=3, init=False)
    control_dim: int = field(default=2, init=False)

    @property
    def u_max(self) -> tuple[float, ...]:
        return (self.v_max, self.omega_max)

    @property
    def u_min(self) -> tuple[float, ...]:
        return (-self.v_max, -self.omega_max)

    def step(self, x: Sequence[Any], u: Sequence[Any], m: SimpleNamespace = NUMPY) -> tuple[Any, ...]:
        qx, qy, th = x
        v, w = u
        half = w * (self.dt / 2)
        chord = v * self.dt * m.sinc(half)
        return (qx + chord * m.cos(th + half), qy + chord * m.sin(th + half), th + w * self.dt)


@dataclass(frozen=True)
class DoubleIntegrator:
    """State (q_x, q_y, v_x, v_y), control (a_x, a_y), exact zero-order hold; linear."""

    dt: float = 1.0
    a_max: float = 1.0
    x0: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)
    state_dim: int = field(default=4, init=False)
    control_dim: int = field(default=2, init=False)

    @property
    def u_max(self) -> tuple[float, ...]:
        return (self.a_max, self.a_max)

    @property
    def u_min(self) -> tuple[float, ...]:
        return (-self.a_max, -self.a_max)

    def step(self, x: Sequence[Any], u: Sequence[Any], m: SimpleNamespace = NUMPY) -> tuple[Any, ...]:
        qx, qy, vx, vy = x
        ax, ay = u
        h = self.dt
        return (qx + vx * h + ax * (h * h / 2), qy + vy * h + ay * (h * h / 2), vx + ax * h, vy + ay * h)


System = Unicycle | DoubleIntegrator


# ---------------------------------------------------------- rollout ----


def rollout(system: System, controls: Any, x0: Any = None) -> Any:
    """Simulate: controls (B, T, m) -> states (B, T+1, n); also (T, m) -> (T+1, n).

    numpy arrays give numpy, torch tensors give torch (differentiable).
    ``x0`` defaults to ``system.x0``; it may be (n,) or (B, n).
    """
    try:
        import torch

        is_torch = isinstance(controls, torch.Tensor)
    except ImportError:  # pragma: no cover
        is_torch = False
    if is_torch:
        xp, m = torch, math_for("torch")
        u = controls
        start = torch.as_tensor(system.x0 if x0 is None else x0, dtype=u.dtype, device=u.device)
    else:
        xp, m = np, NUMPY
        u = np.asarray(controls, dtype=np.float64)
        start = np.asarray(system.x0 if x0 is None else x0, dtype=np.float64)
    if u.ndim not in (2, 3) or u.shape[-1] != system.control_dim:
        raise ValueError(f"controls must have shape (B, T, {system.control_dim}) or (T, {system.control_dim}), got {tuple(u.shape)}")
    lead = u.shape[:-2]
    start = start.expand(*lead, system.state_dim) if is_torch else np.broadcast_to(start, (*lead, system.state_dim))
    x = tuple(start[..., i] for i in range(system.state_dim))
    states = [x]
    for k in range(u.shape[-2]):
        x = system.step(x, tuple(u[..., k, j] for j in range(system.control_dim)), m)
        states.append(x)
    stacked = [xp.stack(s, -1) for s in states]
    return xp.stack(stacked, -2)


# ---------------------------------------------------------- problem ----


@dataclass(frozen=True)
class ControlProblem:
    """The paper's synthesis problem: a system, a horizon T (T controls, T+1 states)."""

    system: System = field(default_factory=Unicycle)
    T: int = HORIZON
    workspace: tuple[float, float, float, float] = (0.0, 5.0, 0.0, 5.0)

    def check_horizon(self, phi: Formula) -> None:
        """Synthesis needs the whole formula decided within T steps."""
        if phi.horizon > self.T:
            raise ValueError(f"formula horizon {phi.horizon} exceeds the problem horizon T = {self.T}: {phi}")
