"""Problem files: one synthesis problem as JSON (README, "Problems"; every field: docs/cli.md, "Problem files in full"), to and from
:class:`control.problem.ControlProblem`.

```json
{"system": {"kind": "unicycle", "v_max": 1.5, "omega_max": 1.5708, "dt": 1.0},
 "T": 16, "x0": [0, 0, 0], "workspace": [0, 5, 0, 5]}
{"system": {"kind": "double_integrator", "dt": 1.0, "u_max": 1.0},
 "T": 20, "x0": [0, 0, 0, 0], "workspace": [0, 10, 0, 10]}
{"system": {"kind": "dubins", "dt": 0.5, "omega_max": 1, "a_max": 1, "v_min": -0.01, "v_max": 2.0},
 "T": 64, "x0": [0, 0, 0, 0], "workspace": [-5, 5, -5, 5]}
{"system": {"kind": "linear", "A": [[...]], "B": [[...]], "u_min": [...], "u_max": [...]},
 "T": 25, "x0": [...], "x_min": [...], "x_max": [...], "workspace": [x0, x1, y0, y1]}
```

``system`` is required; a unicycle's or double integrator's parameters default to the
paper's (``v_max`` 1.5, ``omega_max`` pi/2, ``dt`` 1, ``u_max`` 1), a Dubins car's to TeLoGraF's
(``dt`` 0.5, ``omega_max`` 1, ``a_max`` 1, ``v_min`` -0.01, ``v_max`` 2; ``v_min < v_max``), a
linear system needs all four. ``T`` defaults to 16, ``x0`` to zeros, ``workspace`` to [0, 5, 0, 5]; ``x_min`` /
``x_max`` (per state component, ``null`` for none) are optional. Anything else, a number
that is not finite, a shape that does not fit, ``u_min >= u_max``, an ``x0`` outside the
state bounds: ValueError naming the field (``study`` turns it into one line and exit code 2).

Uncertainty (README, "Problems"): ``x0`` may instead be a start
distribution ``{"uniform": {"low": [...], "high": [...]}}`` (one entry per state component,
``low == high`` allowed) -> ``ControlProblem.start`` (:class:`control.uncertainty.StartBox`), the box
inside the state bounds, and ``system.x0`` its centre. An optional ``disturbance``,
``{"kind": "gaussian", "std": [...]}`` or ``{"kind": "uniform", "bound": [...]}`` (one entry >= 0
per state component) -> ``ControlProblem.disturbance``. Without either the problem is what it
was, and :func:`problem_to_dict` writes neither key.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Mapping, Sequence

from control.problem import ControlProblem
from control.systems import HORIZON, SYSTEMS, DoubleIntegrator, Dubins, LinearSystem, Unicycle
from control.uncertainty import DISTURBANCES, Disturbance, StartBox

#: Horizons a problem file may ask for. The oracle's NLP grows with T squared (its F/G windows have
#: their bounds as parameters, so every window reads every later step: the build takes about 3 s at
#: T = 100, 20 s at T = 200 and minutes beyond 300 for one window), so T is capped here.
MAX_T = 500
#: State and control dimensions a linear system may have.
MAX_DIM = 64
#: Every number of a problem file is at most this in magnitude (larger ones overflow the rollouts).
MAX_MAGNITUDE = 1e6
#: A linear system's states may reach at most this magnitude within T steps (a bound over every
#: control within its bounds): float64 keeps about 0.1 absolute precision there, no more.
MAX_REACH = 1e15

_TOP = ("system", "T", "x0", "workspace", "x_min", "x_max", "disturbance")
_PARAMS = {"unicycle": ("v_max", "omega_max", "dt"), "double_integrator": ("dt", "u_max"),
           "dubins": ("dt", "omega_max", "a_max", "v_min", "v_max"), "linear": ("A", "B", "u_min", "u_max")}


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{where} must be a number, got {json.dumps(value)}")
    if isinstance(value, int) and abs(value) > MAX_MAGNITUDE:  # before isfinite: a huge int overflows a float
        raise ValueError(f"{where} must be at most {MAX_MAGNITUDE:g} in magnitude, got an integer of "
                         f"{len(str(abs(value)))} digits")
    if not math.isfinite(value):
        raise ValueError(f"{where} must be finite, got {value}")
    if abs(value) > MAX_MAGNITUDE:
        raise ValueError(f"{where} must be at most {MAX_MAGNITUDE:g} in magnitude, got {value:g}")
    return float(value)


def _positive(value: Any, where: str) -> float:
    v = _number(value, where)
    if v <= 0:
        raise ValueError(f"{where} must be positive, got {v:g}")
    return v


def _vector(value: Any, where: str, n: int | None = None, nullable: bool = False,
            fill: float = 0.0, per: str = "state") -> tuple[float, ...]:
    if not isinstance(value, list):
        raise ValueError(f"{where} must be a list of numbers, got {json.dumps(value)[:60]}")
    if n is not None and len(value) != n:
        raise ValueError(f"{where} must have {n} entries (one per {per} component), got {len(value)}")
    out = []
    for i, v in enumerate(value):
        out.append(fill if (nullable and v is None) else _number(v, f"{where}[{i}]"))
    return tuple(out)


def _matrix(value: Any, where: str, rows: int | None, cols: int | None) -> tuple[tuple[float, ...], ...]:
    if not isinstance(value, list) or not value or not all(isinstance(r, list) for r in value):
        raise ValueError(f"{where} must be a non-empty list of rows (lists of numbers)")
    if rows is not None and len(value) != rows:
        raise ValueError(f"{where} must have {rows} rows, got {len(value)}")
    width = len(value[0]) if cols is None else cols
    if width < 1:
        raise ValueError(f"{where} must have at least one column")
    for i, r in enumerate(value):
        if len(r) != width:
            raise ValueError(f"{where} must be {len(value)} x {width}: row {i} has {len(r)} entries")
    return tuple(tuple(_number(v, f"{where}[{i}][{j}]") for j, v in enumerate(r)) for i, r in enumerate(value))


def _keys(d: Mapping[str, Any], allowed: Sequence[str], where: str) -> None:
    unknown = sorted(set(d) - set(allowed))
    if unknown:
        raise ValueError(f"{where} has unknown field(s) {', '.join(unknown)}; allowed: {', '.join(allowed)}")


def _system(d: Any, x0: Any) -> Any:
    if not isinstance(d, dict):
        raise ValueError("problem field system must be an object with a kind")
    kind = d.get("kind")
    if not isinstance(kind, str) or kind not in SYSTEMS:  # a list or an object is no kind (and unhashable)
        raise ValueError(f"unknown system kind {json.dumps(kind)}; choose from {', '.join(SYSTEMS)}")
    _keys(d, ("kind", *_PARAMS[kind]), f"system {kind}")
    if kind == "unicycle":
        n = 3
        params = {k: _positive(d[k], f"system.{k}") for k in _PARAMS[kind] if k in d}
        build = lambda x: Unicycle(x0=x, **params)  # noqa: E731
    elif kind == "double_integrator":
        n = 4
        dt = _positive(d.get("dt", 1.0), "system.dt")
        a_max = _positive(d.get("u_max", 1.0), "system.u_max")
        build = lambda x: DoubleIntegrator(dt=dt, a_max=a_max, x0=x)  # noqa: E731
    elif kind == "dubins":
        n = 4
        params = _dubins_params(d)
        build = lambda x: Dubins(x0=x, **params)  # noqa: E731
    else:
        missing = [k for k in _PARAMS[kind] if k not in d]
        if missing:
            raise ValueError(f"a linear system needs {', '.join(missing)}")
        a = _matrix(d["A"], "system.A", None, None)
        n = len(a)
        if len(a[0]) != n:
            raise ValueError(f"system.A must be square (n x n), got {n} x {len(a[0])}")
        if not 2 <= n <= MAX_DIM:
            raise ValueError(f"a linear system needs 2..{MAX_DIM} state components (in() reads components 0 "
                             f"and 1), got {n}")
        b = _matrix(d["B"], "system.B", n, None)
        m = len(b[0])
        if m > MAX_DIM:
            raise ValueError(f"a linear system may have at most {MAX_DIM} controls, got {m}")
        lo = _vector(d["u_min"], "system.u_min", m, per="control")
        hi = _vector(d["u_max"], "system.u_max", m, per="control")
        for j, (a_, b_) in enumerate(zip(lo, hi)):
            if not a_ < b_:
                raise ValueError(f"system.u_min[{j}] = {a_:g} must be below system.u_max[{j}] = {b_:g}")
        build = lambda x: LinearSystem(a, b, lo, hi, x)  # noqa: E731
    start = (0.0,) * n if x0 is None else (_start_box(x0, n).centre if isinstance(x0, dict) else _vector(x0, "x0", n))
    return build(start)


def _dubins_params(d: Mapping[str, Any]) -> dict[str, float]:
    """A Dubins car's parameters given in ``d`` (the rest default): dt, omega_max, a_max positive,
    v_min below v_max (either may be negative)."""
    params = {k: _positive(d[k], f"system.{k}") for k in ("dt", "omega_max", "a_max") if k in d}
    params.update({k: _number(d[k], f"system.{k}") for k in ("v_min", "v_max") if k in d})
    lo, hi = params.get("v_min", Dubins.v_min), params.get("v_max", Dubins.v_max)
    if not lo < hi:
        raise ValueError(f"system.v_min = {lo:g} must be below system.v_max = {hi:g}")
    return params


def _start_box(d: Any, n: int) -> StartBox:
    """``x0`` as a start distribution ``{"uniform": {"low": [...], "high": [...]}}``."""
    if not isinstance(d, dict) or set(d) != {"uniform"} or not isinstance(d["uniform"], dict):
        raise ValueError('x0 must be a list of numbers or {"uniform": {"low": [...], "high": [...]}}, got '
                         f"{json.dumps(d)[:60]}")
    box = d["uniform"]
    _keys(box, ("low", "high"), "x0.uniform")
    missing = [k for k in ("low", "high") if k not in box]
    if missing:
        raise ValueError(f"x0.uniform needs {' and '.join(missing)}")
    low, high = _vector(box["low"], "x0.uniform.low", n), _vector(box["high"], "x0.uniform.high", n)
    for i, (a, b) in enumerate(zip(low, high)):
        if not a <= b:
            raise ValueError(f"x0.uniform.low[{i}] = {a:g} must not be above x0.uniform.high[{i}] = {b:g}")
    return StartBox(low, high)


def _disturbance(d: Any, n: int) -> Disturbance:
    """``{"kind": "gaussian", "std": [...]}`` or ``{"kind": "uniform", "bound": [...]}``."""
    if not isinstance(d, dict):
        raise ValueError('disturbance must be an object such as {"kind": "gaussian", "std": [...]}')
    kind = d.get("kind")
    if not isinstance(kind, str) or kind not in DISTURBANCES:
        raise ValueError(f"unknown disturbance kind {json.dumps(kind)}; choose from {', '.join(DISTURBANCES)}")
    name = DISTURBANCES[kind]
    _keys(d, ("kind", name), f"disturbance {kind}")
    if name not in d:
        raise ValueError(f"a {kind} disturbance needs {name} (one entry per state component)")
    scale = _vector(d[name], f"disturbance.{name}", n)
    for i, v in enumerate(scale):
        if v < 0:
            raise ValueError(f"disturbance.{name}[{i}] must be >= 0, got {v:g}")
    return Disturbance(kind, scale)


def problem_from_dict(d: Any) -> ControlProblem:
    """A ControlProblem from a problem file's object; ValueError naming what is wrong."""
    if not isinstance(d, dict):
        raise ValueError(f"a problem file holds one JSON object, got {type(d).__name__}")
    _keys(d, _TOP, "the problem")
    if "system" not in d:
        raise ValueError("the problem needs a system, e.g. {\"kind\": \"unicycle\"}")
    system = _system(d["system"], d.get("x0"))
    T = d.get("T", HORIZON)
    if isinstance(T, bool) or not isinstance(T, int) or not 1 <= T <= MAX_T:
        raise ValueError(f"T must be an integer in 1..{MAX_T} (the oracle's programs grow with T squared), "
                         f"got {json.dumps(T)}")
    ws = _vector(d.get("workspace", [0.0, 5.0, 0.0, 5.0]), "workspace")
    if len(ws) != 4 or not (ws[0] < ws[1] and ws[2] < ws[3]):
        raise ValueError(f"workspace must be [x0, x1, y0, y1] with x0 < x1 and y0 < y1, got {list(ws)}")
    n = system.state_dim
    x_min = _vector(d["x_min"], "x_min", n, nullable=True, fill=-math.inf) if d.get("x_min") is not None else None
    x_max = _vector(d["x_max"], "x_max", n, nullable=True, fill=math.inf) if d.get("x_max") is not None else None
    if x_min is not None and all(v == -math.inf for v in x_min):  # all null: no bounds
        x_min = None
    if x_max is not None and all(v == math.inf for v in x_max):
        x_max = None
    start = _start_box(d["x0"], n) if isinstance(d.get("x0"), dict) else None
    disturbance = _disturbance(d["disturbance"], n) if d.get("disturbance") is not None else None
    problem = ControlProblem(system=system, T=T, workspace=ws, x_min=x_min, x_max=x_max,  # type: ignore[arg-type]
                             start=start, disturbance=disturbance)
    _check_reach(problem)
    lo, hi = problem.state_bounds()
    for i in range(n):
        if not lo[i] < hi[i]:
            raise ValueError(f"x_min[{i}] = {lo[i]:g} must be below x_max[{i}] = {hi[i]:g}")
        if start is not None and not (lo[i] <= start.low[i] and start.high[i] <= hi[i]):
            raise ValueError(f"the x0 box's component {i}, [{start.low[i]:g}, {start.high[i]:g}], leaves the "
                             f"state bounds [{lo[i]:g}, {hi[i]:g}]")
        if not lo[i] <= system.x0[i] <= hi[i]:
            raise ValueError(f"x0[{i}] = {system.x0[i]:g} lies outside the state bounds [{lo[i]:g}, {hi[i]:g}]")
    return problem


def reach_bound(problem: ControlProblem) -> tuple[float, int]:
    """A linear system's bound on max |x_t| over t <= T and every control within its bounds,
    ||A^t|| |x0| + ||B|| |u| sum_{k<t} ||A^k|| (infinity norms), and the first t where it passes
    :data:`MAX_REACH` (T + 1 where it never does); (0, T + 1) for a system that is not linear."""
    import numpy as np

    dyn = problem.system.linear_dynamics()
    if dyn is None:
        return 0.0, problem.T + 1
    a, b = np.asarray(dyn[0], dtype=float), np.asarray(dyn[1], dtype=float)
    x0 = float(np.abs(problem.system.x0).max())
    u = float(np.maximum(np.abs(problem.system.u_min), np.abs(problem.system.u_max)).max())
    b_norm = float(np.abs(b).sum(axis=1).max())
    power, powers_sum, bound = np.eye(len(a)), 0.0, x0
    with np.errstate(all="ignore"):  # an overflow is the answer, not a warning
        for t in range(1, problem.T + 1):
            powers_sum += float(np.abs(power).sum(axis=1).max())  # ||A^(t-1)||
            power = a @ power
            bound = max(bound, float(np.abs(power).sum(axis=1).max()) * x0 + b_norm * u * powers_sum)
            if not bound <= MAX_REACH:  # NaN too
                return bound, t
    return bound, problem.T + 1


def _check_reach(problem: ControlProblem) -> None:
    bound, t = reach_bound(problem)
    if t <= problem.T:
        raise ValueError(f"system: its states can grow to {bound:.3g} in magnitude by step {t} of T = {problem.T} "
                         f"(from x0, with controls within their bounds; a bound by the norms of A^t and B); "
                         f"at most {MAX_REACH:g}: rescale A, B, x0 or shorten T")


def problem_to_dict(problem: ControlProblem) -> dict[str, Any]:
    """The problem file's object (JSON-able; ``null`` for a missing state bound); round-trips."""
    out: dict[str, Any] = {"system": problem.system.to_dict(), "T": problem.T, "x0": list(problem.system.x0),
                           "workspace": list(problem.workspace)}
    for name in ("x_min", "x_max"):
        bound = getattr(problem, name)
        if bound is not None:
            out[name] = [v if math.isfinite(v) else None for v in bound]
    if problem.start is not None:  # the keys only where set: a problem without them writes what it did
        out["x0"] = problem.start.to_dict()
    if problem.disturbance is not None:
        out["disturbance"] = problem.disturbance.to_dict()
    return out


def load_problem(path: str | Path) -> ControlProblem:
    """Read a problem file; ValueError (naming the file) when it is unreadable or invalid."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise ValueError(f"cannot read problem file {p}: {e}") from None
    try:
        d = json.loads(text)
    except json.JSONDecodeError as e:
        raise ValueError(f"problem file {p} is not JSON: {e}") from None
    try:
        return problem_from_dict(d)
    except ValueError as e:
        raise ValueError(f"problem file {p}: {e}") from None


def describe(problem: ControlProblem) -> str:
    """One line: kind, T, x0 (for messages)."""
    if problem.start is not None:
        start = f"x0 uniform in [{list(problem.start.low)}, {list(problem.start.high)}]"
        return f"{problem.system.kind} (T = {problem.T}, {start})"
    return f"{problem.system.kind} (T = {problem.T}, x0 = {list(problem.system.x0)})"
