"""The planar cars: the unicycle (the paper's, exact zero-order hold) and the Dubins car with a speed
state (TeLoGraF's, explicit Euler)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any, ClassVar, Sequence

from control.systems.common import NUMPY, STEER_NEAR, position_features


def _toward(qx: Any, qy: Any, th: Any, target: Sequence[Any], m: SimpleNamespace) -> tuple[Any, Any]:
    """From (q_x, q_y) heading theta toward the point ``target`` (t_x, t_y): (its distance along the
    heading, the heading error in (-pi, pi], faded out within :data:`STEER_NEAR` of it)."""
    dx, dy = target[0] - qx, target[1] - qy
    c, s = m.cos(th), m.sin(th)
    along, across = c * dx + s * dy, c * dy - s * dx
    r2 = dx * dx + dy * dy
    return along, m.atan2(across, along) * (r2 / (r2 + STEER_NEAR ** 2))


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
        return _toward(*x, target, m)

    @property
    def steer_gain(self) -> tuple[float, ...]:
        """v = along / dt and omega = error / dt, before the bounds."""
        return (1.0 / (self.v_max * self.dt), 1.0 / (self.omega_max * self.dt))

    def linear_dynamics(self) -> None:
        return None

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "v_max": self.v_max, "omega_max": self.omega_max, "dt": self.dt}


@dataclass(frozen=True)
class Dubins:
    """State (q_x, q_y, theta, v), control (omega, a), explicit Euler from the previous heading and
    speed (TeLoGraF's Dubins car)::

        q_x+ = q_x + v cos(theta) dt,  q_y+ = q_y + v sin(theta) dt,
        theta+ = wrap(theta + omega dt) in [-pi, pi),  v+ = clip(v + a dt, v_min, v_max)

    with |omega| <= omega_max, |a| <= a_max. The start's speed may lie outside [v_min, v_max]
    (the clip applies from the first step on). :mod:`control.files` checks the parameters.
    """

    dt: float = 0.5
    omega_max: float = 1.0
    a_max: float = 1.0
    v_min: float = -0.01
    v_max: float = 2.0
    x0: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)
    state_dim: int = field(default=4, init=False)
    control_dim: int = field(default=2, init=False)

    kind: ClassVar[str] = "dubins"
    state_labels: ClassVar[tuple[str, ...]] = ("q_x", "q_y", "theta", "v")
    control_labels: ClassVar[tuple[str, ...]] = ("omega", "a")
    feature_dim: ClassVar[int] = 5

    @property
    def u_max(self) -> tuple[float, ...]:
        return (self.omega_max, self.a_max)

    @property
    def u_min(self) -> tuple[float, ...]:
        return (-self.omega_max, -self.a_max)

    def step(self, x: Sequence[Any], u: Sequence[Any], m: SimpleNamespace = NUMPY) -> tuple[Any, ...]:
        qx, qy, th, v = x
        w, a = u
        h = self.dt
        return (qx + v * h * m.cos(th), qy + v * h * m.sin(th), m.wrap(th + w * h),
                m.clip(v + a * h, self.v_min, self.v_max))

    def features(self, x: Sequence[Any], workspace: Sequence[float], m: SimpleNamespace = NUMPY) -> tuple[Any, ...]:
        """``((q_x - x0) / side_x, (q_y - y0) / side_y, sin theta, cos theta, v / max(|v_min|, |v_max|))``:
        positions across the workspace, the heading as its sine and cosine (the wrap does not show)."""
        px, py = position_features(x[:2], workspace)
        return (px, py, m.sin(x[2]), m.cos(x[2]), x[3] / max(abs(self.v_min), abs(self.v_max)))

    def steer(self, x: Sequence[Any], target: Sequence[Any], m: SimpleNamespace = NUMPY) -> tuple[Any, ...]:
        """Toward the point ``target`` (t_x, t_y): (the heading error in (-pi, pi], faded out within
        :data:`STEER_NEAR` of it; the target's distance along the heading less this step's drift
        v dt): turn to face it, and pick the speed that covers that distance in one step."""
        qx, qy, th, v = x
        along, error = _toward(qx, qy, th, target, m)
        return (error, along - v * self.dt)

    @property
    def steer_gain(self) -> tuple[float, ...]:
        """omega = error / dt and a = (along / dt - v) / dt, before the bounds."""
        return (1.0 / (self.omega_max * self.dt), 1.0 / (self.a_max * self.dt * self.dt))

    def linear_dynamics(self) -> None:
        return None

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "dt": self.dt, "omega_max": self.omega_max, "a_max": self.a_max,
                "v_min": self.v_min, "v_max": self.v_max}
