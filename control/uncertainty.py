"""Uncertainty in a problem: a start distribution (:class:`StartBox`) and an additive
disturbance after each step (:class:`Disturbance`), x_{t+1} = f(x_t, u_t) + w_t."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np


@dataclass(frozen=True)
class StartBox:
    """A start distribution: x0 uniform in the box [low, high], per state component (low == high
    allowed: that component is fixed)."""

    low: tuple[float, ...]
    high: tuple[float, ...]

    def sample(self, rng: np.random.Generator, count: int | None = None) -> np.ndarray:
        """(n,) one start, or (count, n)."""
        lo, hi = np.asarray(self.low, np.float64), np.asarray(self.high, np.float64)
        u = rng.random(lo.shape if count is None else (count, *lo.shape))
        return lo + u * (hi - lo)

    @property
    def centre(self) -> tuple[float, ...]:
        """(n,) the box's centre (a problem's ``system.x0`` when it has this start distribution)."""
        return tuple((a + b) / 2 for a, b in zip(self.low, self.high))

    def contains(self, x: Sequence[float]) -> bool:
        return len(x) == len(self.low) and all(a <= v <= b for a, v, b in zip(self.low, x, self.high))

    def to_dict(self) -> dict[str, Any]:
        return {"uniform": {"low": list(self.low), "high": list(self.high)}}


#: disturbance kinds and the name of their per-component parameter in problem files
DISTURBANCES = {"gaussian": "std", "uniform": "bound"}


@dataclass(frozen=True)
class Disturbance:
    """An additive disturbance w_t after each step, x_{t+1} = f(x_t, u_t) + w_t: gaussian with
    standard deviation ``scale`` or uniform in [-scale, scale], per state component."""

    kind: str
    scale: tuple[float, ...]

    def __post_init__(self) -> None:
        if self.kind not in DISTURBANCES:
            raise ValueError(f"unknown disturbance kind {self.kind!r}; choose from {', '.join(DISTURBANCES)}")

    def sample(self, rng: np.random.Generator, lead: tuple[int, ...], factor: float = 1.0) -> np.ndarray:
        """(*lead, n) draws, each component times ``factor`` (a disturbance scale)."""
        s = factor * np.asarray(self.scale, np.float64)
        shape = (*lead, len(self.scale))
        if self.kind == "gaussian":
            return rng.standard_normal(shape) * s
        return rng.uniform(-1.0, 1.0, shape) * s

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, DISTURBANCES[self.kind]: list(self.scale)}
