"""What every system shares: the math namespaces its ``step`` runs on and the position features."""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Any, Sequence

import numpy as np

#: steering: the heading error fades out within about this distance of the target (no spin on it)
STEER_NEAR = 0.05


def _wrap(theta: Any, floor: Any) -> Any:
    """An angle into [-pi, pi): ``theta - 2 pi floor((theta + pi) / 2 pi)`` (gradient 1 wherever defined)."""
    return theta - (2 * math.pi) * floor((theta + math.pi) / (2 * math.pi))


def _casadi_sinc(z: Any) -> Any:
    import casadi as ca

    small = ca.fabs(z) < 1e-4
    safe = ca.if_else(small, 1.0, z)  # keeps sin(z)/z finite in the branch not taken
    return ca.if_else(small, 1.0 - z * z / 6.0, ca.sin(safe) / safe)


def _casadi() -> SimpleNamespace:
    import casadi as ca

    # wrap: the identity. Headings enter the NLP only through sin and cos (a wrap would put a jump
    # into its dynamics constraints); the NLP's witness is re-simulated in numpy, whose wrap decides.
    return SimpleNamespace(sin=ca.sin, cos=ca.cos, sinc=_casadi_sinc, atan2=ca.atan2,
                           clip=lambda z, lo, hi: ca.fmin(ca.fmax(z, lo), hi), wrap=lambda z: z)


def _torch() -> SimpleNamespace:
    import torch

    return SimpleNamespace(sin=torch.sin, cos=torch.cos, sinc=lambda z: torch.sinc(z / math.pi), atan2=torch.atan2,
                           clip=torch.clamp, wrap=lambda z: _wrap(z, torch.floor))


#: Math namespaces: sin, cos, the unnormalised sinc(z) = sin(z)/z, atan2(y, x), clip(z, lo, hi) and
#: wrap(theta) (into [-pi, pi); the identity in CasADi's).
NUMPY = SimpleNamespace(sin=np.sin, cos=np.cos, sinc=lambda z: np.sinc(z / np.pi), atan2=np.arctan2,
                        clip=np.clip, wrap=lambda z: _wrap(z, np.floor))


def math_for(backend: str) -> SimpleNamespace:
    """``'numpy'``, ``'torch'`` or ``'casadi'``."""
    if backend == "numpy":
        return NUMPY
    if backend == "torch":
        return _torch()
    if backend == "casadi":
        return _casadi()
    raise ValueError(f"unknown backend {backend!r}")


def position_features(x: Sequence[Any], workspace: Sequence[float]) -> tuple[Any, ...]:
    """Positions (components 0, 1) mapped to [0, 1] across the workspace; the rest as they are."""
    x0, x1, y0, y1 = workspace
    return ((x[0] - x0) / (x1 - x0), (x[1] - y0) / (y1 - y0), *x[2:])
