"""Discrete-time systems, each a single ``step`` written once for numpy, torch and CasADi.

``step`` works on tuples of state and control components and a math namespace
(:data:`NUMPY`, :data:`TORCH`, :data:`CASADI`), so the same code builds the torch
rollout, the numpy re-simulation and the CasADi dynamics constraints.

A system is a plug-in: one frozen dataclass with

* ``kind`` (its name in problem files, :mod:`control.files`), ``state_dim``, ``control_dim``,
  ``x0``, ``u_min`` / ``u_max`` (per control component) and ``to_dict()``;
* ``step(x, u, m)``: the dynamics (above);
* ``state_labels`` / ``control_labels``: what the components are called in output;
* ``feature_dim`` and ``features(x, workspace, m)``: what the controller's decoder reads of
  a state (:class:`neural.model.STLController`);
* ``linear_dynamics()``: ``(A, B)`` with ``x' = A x + B u`` for a linear system, else None.
  The oracle's MILP (:mod:`oracle.relaxation`) encodes a linear system exactly; any other
  system needs its own relaxation registered there (the unicycle's polygon);
* optionally ``steer(x, target, m)`` and ``steer_gain``: a feedback term toward a planar
  target, per control before the controller's tanh bound, and the gains that make
  ``u_max * tanh(gain * steer)`` about the step that reaches it
  (``neural.model.ModelConfig.steer``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any, ClassVar, Sequence

import numpy as np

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

    return SimpleNamespace(sin=ca.sin, cos=ca.cos, sinc=_casadi_sinc, atan2=ca.atan2)


def _torch() -> SimpleNamespace:
    import torch

    return SimpleNamespace(sin=torch.sin, cos=torch.cos, sinc=lambda z: torch.sinc(z / math.pi), atan2=torch.atan2)


#: Math namespaces: sin, cos, the unnormalised sinc(z) = sin(z)/z and atan2(y, x).
NUMPY = SimpleNamespace(sin=np.sin, cos=np.cos, sinc=lambda z: np.sinc(z / np.pi), atan2=np.arctan2)

#: steering: the heading error fades out within about this distance of the target (no spin on it)
STEER_NEAR = 0.05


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

    kind: ClassVar[str] = "unicycle"
    state_labels: ClassVar[tuple[str, ...]] = ("q_x", "q_y", "theta")
    control_labels: ClassVar[tuple[str, ...]] = ("v", "omega")
    feature_dim: ClassVar[int] = 4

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

    def features(self, x: Sequence[Any], workspace: Sequence[float], m: SimpleNamespace = NUMPY) -> tuple[Any, ...]:
        """The paper's ``(q_x / s, q_y / s, sin theta, cos theta)``, s the workspace's x side."""
        s = workspace[1] - workspace[0]
        return (x[0] / s, x[1] / s, m.sin(x[2]), m.cos(x[2]))

    def steer(self, x: Sequence[Any], target: Sequence[Any], m: SimpleNamespace = NUMPY) -> tuple[Any, ...]:
        """Toward the point ``target`` (t_x, t_y): (its distance along the heading, the heading
        error in (-pi, pi], faded out within :data:`STEER_NEAR` of it)."""
        qx, qy, th = x
        dx, dy = target[0] - qx, target[1] - qy
        c, s = m.cos(th), m.sin(th)
        along, across = c * dx + s * dy, c * dy - s * dx
        r2 = dx * dx + dy * dy
        return (along, m.atan2(across, along) * (r2 / (r2 + STEER_NEAR ** 2)))

    @property
    def steer_gain(self) -> tuple[float, ...]:
        """v = along / dt and omega = error / dt, before the bounds."""
        return (1.0 / (self.v_max * self.dt), 1.0 / (self.omega_max * self.dt))

    def linear_dynamics(self) -> None:
        return None

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "v_max": self.v_max, "omega_max": self.omega_max, "dt": self.dt}


def _position_features(x: Sequence[Any], workspace: Sequence[float]) -> tuple[Any, ...]:
    """Positions (components 0, 1) mapped to [0, 1] across the workspace; the rest as they are."""
    x0, x1, y0, y1 = workspace
    return ((x[0] - x0) / (x1 - x0), (x[1] - y0) / (y1 - y0), *x[2:])


@dataclass(frozen=True)
class DoubleIntegrator:
    """State (q_x, q_y, v_x, v_y), control (a_x, a_y), exact zero-order hold; linear."""

    dt: float = 1.0
    a_max: float = 1.0
    x0: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)
    state_dim: int = field(default=4, init=False)
    control_dim: int = field(default=2, init=False)

    kind: ClassVar[str] = "double_integrator"
    state_labels: ClassVar[tuple[str, ...]] = ("q_x", "q_y", "v_x", "v_y")
    control_labels: ClassVar[tuple[str, ...]] = ("a_x", "a_y")
    feature_dim: ClassVar[int] = 4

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

    def features(self, x: Sequence[Any], workspace: Sequence[float], m: SimpleNamespace = NUMPY) -> tuple[Any, ...]:
        """``((q_x - x0) / side_x, (q_y - y0) / side_y, v_x, v_y)``: positions across the workspace."""
        return _position_features(x, workspace)

    def steer(self, x: Sequence[Any], target: Sequence[Any], m: SimpleNamespace = NUMPY) -> tuple[Any, ...]:
        """Toward the point ``target``, per axis: its offset minus twice the step's drift (a
        proportional-derivative pull; ``steer_gain`` makes it an acceleration)."""
        qx, qy, vx, vy = x
        h = self.dt
        return (target[0] - qx - 2 * vx * h, target[1] - qy - 2 * vy * h)

    @property
    def steer_gain(self) -> tuple[float, ...]:
        g = 1.0 / (self.a_max * self.dt * self.dt)
        return (g, g)

    def linear_dynamics(self) -> tuple[tuple[tuple[float, ...], ...], tuple[tuple[float, ...], ...]]:
        """``(A, B)``: the exact discretisation ``step`` computes."""
        h = self.dt
        a = ((1.0, 0.0, h, 0.0), (0.0, 1.0, 0.0, h), (0.0, 0.0, 1.0, 0.0), (0.0, 0.0, 0.0, 1.0))
        b = ((h * h / 2, 0.0), (0.0, h * h / 2), (h, 0.0), (0.0, h))
        return a, b

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "dt": self.dt, "u_max": self.a_max}


@dataclass(frozen=True)
class LinearSystem:
    """A discrete-time linear system ``x' = A x + B u``, ``u_min <= u <= u_max`` per component.

    Shapes: ``A`` (n, n), ``B`` (n, m), as tuples of rows (hashable); ``u_min``, ``u_max`` (m,);
    ``x0`` (n,). :mod:`control.files` checks them; the constructor checks only the shapes.
    """

    A: tuple[tuple[float, ...], ...]
    B: tuple[tuple[float, ...], ...]
    u_min: tuple[float, ...]
    u_max: tuple[float, ...]
    x0: tuple[float, ...]

    kind: ClassVar[str] = "linear"

    def __post_init__(self) -> None:
        n, m = len(self.A), len(self.u_min)
        if not (n and all(len(r) == n for r in self.A) and len(self.B) == n and all(len(r) == m for r in self.B)
                and len(self.u_max) == m and len(self.x0) == n and m):
            raise ValueError("a linear system needs A (n x n), B (n x m), u_min and u_max (m) and x0 (n)")

    @property
    def state_dim(self) -> int:
        return len(self.A)

    @property
    def control_dim(self) -> int:
        return len(self.u_min)

    @property
    def state_labels(self) -> tuple[str, ...]:
        return tuple(f"x{i}" for i in range(self.state_dim))

    @property
    def control_labels(self) -> tuple[str, ...]:
        return tuple(f"u{j}" for j in range(self.control_dim))

    @property
    def feature_dim(self) -> int:
        return self.state_dim

    def step(self, x: Sequence[Any], u: Sequence[Any], m: SimpleNamespace = NUMPY) -> tuple[Any, ...]:
        out = []
        for a_row, b_row in zip(self.A, self.B):
            terms = [c * v for c, v in zip(a_row, x) if c != 0] + [c * v for c, v in zip(b_row, u) if c != 0]
            total = terms[0] if terms else 0.0 * x[0]  # a zero row: zero, of the backend's kind
            for t in terms[1:]:
                total = total + t
            out.append(total)
        return tuple(out)

    def features(self, x: Sequence[Any], workspace: Sequence[float], m: SimpleNamespace = NUMPY) -> tuple[Any, ...]:
        """Positions (components 0, 1) across the workspace, the other components as they are."""
        return _position_features(x, workspace)

    def linear_dynamics(self) -> tuple[tuple[tuple[float, ...], ...], tuple[tuple[float, ...], ...]]:
        return self.A, self.B

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "A": [list(r) for r in self.A], "B": [list(r) for r in self.B],
                "u_min": list(self.u_min), "u_max": list(self.u_max)}


System = Unicycle | DoubleIntegrator | LinearSystem
#: The systems problem files name, by ``kind``.
SYSTEMS: dict[str, type] = {cls.kind: cls for cls in (Unicycle, DoubleIntegrator, LinearSystem)}


# ---------------------------------------------------------- rollout ----


def rollout(system: System, controls: Any, x0: Any = None, noise: Any = None) -> Any:
    """Simulate: controls (B, T, m) -> states (B, T+1, n); also (T, m) -> (T+1, n).

    numpy arrays give numpy, torch tensors give torch (differentiable).
    ``x0`` defaults to ``system.x0``; it may be (n,) or (B, n). ``noise`` (B, T, n) or (T, n):
    a disturbance added after each step, x_{t+1} = f(x_t, u_t) + w_t (default none).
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
        if noise is not None:
            x = tuple(v + noise[..., k, i] for i, v in enumerate(x))
        states.append(x)
    stacked = [xp.stack(s, -1) for s in states]
    return xp.stack(stacked, -2)
