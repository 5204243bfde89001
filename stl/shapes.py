"""The shapes a region can have: a box ``(x0, x1, y0, y1)`` or a :class:`Circle`, and their checks.

A regions map (:mod:`stl.regions`) holds either; ``in(NAME)`` of a box is the min of its four
sides' margins, of a circle the signed distance ``r - |q - c|`` (:mod:`stl.semantics`).
"""

from __future__ import annotations

import math
import numbers
from collections import abc
from dataclasses import dataclass
from typing import Any, Sequence, Union

Box = tuple[float, float, float, float]


@dataclass(frozen=True, slots=True)
class Circle:
    """A disk of centre ``(cx, cy)`` and radius ``r``; unchecked here (:func:`check_circle` checks),
    so that the NLP can hold symbolic parameters in one."""

    cx: Any
    cy: Any
    r: Any

    @property
    def params(self) -> tuple[Any, Any, Any]:
        return (self.cx, self.cy, self.r)

    @property
    def bounding_box(self) -> Box:
        """``(cx - r, cx + r, cy - r, cy + r)``: the smallest box holding the disk."""
        return (self.cx - self.r, self.cx + self.r, self.cy - self.r, self.cy + self.r)

    def to_json(self) -> dict[str, list[float]]:
        """The regions-file form ``{"circle": [cx, cy, r]}``."""
        return {"circle": [float(v) for v in self.params]}


Region = Union[Box, Circle]


def _to_float(v: float) -> float:
    """``float(v)``, with an int too large for a float (e.g. 10**400 from JSON) as infinity."""
    try:
        return float(v)
    except OverflowError:
        return math.inf if v > 0 else -math.inf


def _numbers(value: Any, what: str, shape: str) -> tuple[float, ...]:
    """``value`` as a tuple of floats, or ValueError naming ``what``: text, booleans and mappings are
    refused rather than converted (``"1234"`` is no list of numbers)."""
    try:
        items = None if isinstance(value, (str, bytes, abc.Mapping)) else list(value)
    except TypeError:
        items = None
    if items is None or not all(isinstance(v, numbers.Real) and not isinstance(v, bool) for v in items):
        shown = repr(value)
        shown = shown if len(shown) <= 80 else shown[:77] + "..."
        raise ValueError(f"{what} must be {shape}, got {shown}")
    return tuple(_to_float(v) for v in items)


def check_box(box: Sequence[float], what: str) -> Box:
    """Validate a box ``(x0, x1, y0, y1)``: four finite numbers with x0 <= x1, y0 <= y1.

    Text, booleans and mappings are refused rather than converted (``"1234"`` is not a box).
    """
    if type(box) is tuple and len(box) == 4 and all(type(v) is float for v in box):
        # an already checked box (what this function returns): the same checks, no conversion
        x0, x1, y0, y1 = box
        if math.isfinite(x0 + x1 + y0 + y1) and x0 <= x1 and y0 <= y1:
            return box  # type: ignore[return-value]
    shape = "four numbers [x0, x1, y0, y1]"
    vals = _numbers(box, what, shape)
    if len(vals) != 4:
        raise ValueError(f"{what} must be {shape}, got {len(vals)}")
    if not all(math.isfinite(v) for v in vals):
        raise ValueError(f"{what} has a non-finite bound: {list(vals)}")
    x0, x1, y0, y1 = vals
    if x0 > x1 or y0 > y1:
        raise ValueError(f"{what} {list(vals)} is empty: need x0 <= x1 and y0 <= y1")
    return vals  # type: ignore[return-value]


def check_circle(params: Sequence[float], what: str) -> Circle:
    """Validate a circle ``(cx, cy, r)``: three finite numbers with r > 0."""
    shape = "three numbers [cx, cy, r]"
    vals = _numbers(params, what, shape)
    if len(vals) != 3:
        raise ValueError(f"{what} must be {shape}, got {len(vals)}")
    if not all(math.isfinite(v) for v in vals):
        raise ValueError(f"{what} has a non-finite number: {list(vals)}")
    if not vals[2] > 0:
        raise ValueError(f"{what} has radius {vals[2]}: need r > 0")
    return Circle(*vals)


def check_region(value: Any, what: str) -> Region:
    """A box ``[x0, x1, y0, y1]``, or a circle ``{"circle": [cx, cy, r]}`` (or a :class:`Circle`)."""
    if isinstance(value, Circle):
        return check_circle(value.params, what)
    if isinstance(value, abc.Mapping):
        if set(value) != {"circle"}:
            raise ValueError(f'{what} must be a box [x0, x1, y0, y1] or {{"circle": [cx, cy, r]}}, '
                             f"got keys {sorted(map(str, value))}")
        return check_circle(value["circle"], what)
    return check_box(value, what)


def region_centre(region: Region) -> tuple[float, float]:
    """The centre of a box or circle: where the NLP's guess and the steer aim."""
    if isinstance(region, Circle):
        return (region.cx, region.cy)
    x0, x1, y0, y1 = region
    return ((x0 + x1) / 2, (y0 + y1) / 2)


def region_inradius(region: Region) -> float:
    """The radius of the largest disk inside a box or circle (about its centre)."""
    if isinstance(region, Circle):
        return float(region.r)
    x0, x1, y0, y1 = region
    return float(min(x1 - x0, y1 - y0)) / 2


def region_json(region: Region) -> Any:
    """A region in the regions-file form: ``[x0, x1, y0, y1]`` or ``{"circle": [cx, cy, r]}``."""
    return region.to_json() if isinstance(region, Circle) else [float(v) for v in region]
