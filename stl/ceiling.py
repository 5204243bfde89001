"""An upper bound on the robustness of every trajectory, from the regions' sizes alone.

``in(A)`` is at most A's inradius wherever the position is (a box's half side, a circle's
radius), and a formula's robustness is a monotone function of its predicates' (max, min and
windows are monotone, negation reverses). :func:`robustness_ceiling` runs the one operator table
of :mod:`stl.semantics` on intervals ``[lo, hi]`` per time step: a signal is a ``(2, L)`` array of
its lower and upper row, every monotone rule applies row by row as in the exact backend, and
negation swaps the rows. The upper row of the root at step 0 is the ceiling.

The oracle uses it as a proof of near-optimality that costs microseconds: a witness within
:data:`oracle.certify.OPTIMALITY_GAP` of the ceiling needs no relaxation for its bound.
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import numpy as np

from stl.exact import ExactNumpy
from stl.regions import regions_for
from stl.semantics import Halfspace, evaluate_tree
from stl.syntax import Formula


class _Intervals(ExactNumpy):
    """The exact backend on ``(2, L)`` signals ``[lo; hi]``: max, min, windows and until act on
    each row (they are monotone); negation maps ``[lo, hi]`` to ``[-hi, -lo]``."""

    def neg(self, x: np.ndarray) -> np.ndarray:
        return -x[::-1]

    def length(self, states: np.ndarray) -> int:
        return int(states.shape[-1])

    def component(self, states: np.ndarray, index: int) -> np.ndarray:
        return states  # read only for its shape (``true``, ``false``): predicates come from their terms


_INTERVALS = _Intervals()


def predicate_ceiling(halfs: Sequence[Halfspace], radius: Any = None) -> float:
    """The largest value a predicate takes anywhere: a circle's radius; for the min of affine terms
    ``sign * x[i] + offset`` (unit signs), the least over components of ``(o+ + o-) / 2`` (the best
    point between the lowest term of each sign); ``inf`` where a component is bounded on one side."""
    if radius is not None:
        return float(radius)
    best = math.inf
    for index in {i for i, _, _ in halfs}:
        terms = [(s, o) for i, s, o in halfs if i == index]
        if any(abs(s) != 1 for s, _ in terms):
            continue  # a scaled term: no bound from this component (inf is always an upper bound)
        up = [o for s, o in terms if s > 0]
        down = [o for s, o in terms if s < 0]
        if up and down:
            best = min(best, (min(up) + min(down)) / 2)
    return best


def robustness_ceiling(phi: Formula, regions: Mapping[str, Any] | None = None, horizon: int = 0) -> float:
    """An upper bound on ``robustness(phi, x, 0)`` over every trajectory ``x`` of ``horizon + 1``
    steps (``inf`` where none follows from the regions, e.g. a formula of avoidances alone)."""
    if not isinstance(phi, Formula):
        raise ValueError(f"expected an stl.Formula, got {type(phi).__name__}")
    regs = regions_for(phi, regions)
    length = int(horizon) + 1
    if length < 1:
        raise ValueError(f"horizon must be >= 0, got {horizon}")

    def leaf(halfs: list[Halfspace], radius: Any) -> np.ndarray:
        return np.stack([np.full(length, -np.inf), np.full(length, predicate_ceiling(halfs, radius))])

    rows = evaluate_tree(phi, np.zeros((2, length)), _INTERVALS, regs, predicate=leaf)
    return float(rows[1, 0])
