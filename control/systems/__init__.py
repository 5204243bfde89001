"""Discrete-time systems, each a single ``step`` written once for numpy, torch and CasADi.

One module per family: :mod:`control.systems.cars` (the unicycle, the Dubins car),
:mod:`control.systems.linear` (the double integrator, a general linear system);
:mod:`control.systems.common` holds the math namespaces. Everything is importable from here.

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
  system needs its own relaxation registered there (the unicycle's and the Dubins car's polygons);
* optionally ``steer(x, target, m)`` and ``steer_gain``: a feedback term toward a planar
  target, per control before the controller's tanh bound, and the gains that make
  ``u_max * tanh(gain * steer)`` about the step that reaches it
  (``neural.model.ModelConfig.steer``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from control.systems.cars import Dubins, Unicycle
from control.systems.common import NUMPY, STEER_NEAR, math_for, position_features
from control.systems.linear import DoubleIntegrator, LinearSystem

__all__ = ["HORIZON", "NUMPY", "STEER_NEAR", "SYSTEMS", "DoubleIntegrator", "Dubins", "LinearSystem", "System",
           "Unicycle", "math_for", "position_features", "rollout"]

#: The paper's horizon T: 16 controls, 17 states. The one source of T = 16.
HORIZON = 16

System = Unicycle | Dubins | DoubleIntegrator | LinearSystem
#: The systems problem files name, by ``kind``.
SYSTEMS: dict[str, type] = {cls.kind: cls for cls in (Unicycle, Dubins, DoubleIntegrator, LinearSystem)}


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
