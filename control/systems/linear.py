"""The linear systems: the planar double integrator and a general ``x' = A x + B u``."""

from __future__ import annotations

from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any, ClassVar, Sequence

from control.systems.common import NUMPY, position_features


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
        return position_features(x, workspace)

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
        return position_features(x, workspace)

    def linear_dynamics(self) -> tuple[tuple[tuple[float, ...], ...], tuple[tuple[float, ...], ...]]:
        return self.A, self.B

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "A": [list(r) for r in self.A], "B": [list(r) for r in self.B],
                "u_min": list(self.u_min), "u_max": list(self.u_max)}
