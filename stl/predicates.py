"""What a predicate means, for :mod:`stl.semantics`: its shape (affine terms, or a circle) and its value.

A box or comparison is the min of affine terms ``sign * x[index] + offset``; a circle is the
signed distance ``r - |q - c|`` of the position ``q = (x[0], x[1])``, written as the two terms
``x - cx``, ``y - cy`` with a radius, so that both drivers gather them as they gather a box's.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

from stl.shapes import Circle, Region
from stl.syntax import Compare, Formula, InBox, InCircle, InRegion, Visitor

Signal = Any  # backend array, rows x L


Halfspace = tuple[int, float, float]  # (index, sign, offset): the affine term sign * x[index] + offset


class _Shape(Visitor):
    """A predicate's shape: its affine terms (a box, a comparison) or a :class:`Circle`."""

    def visit_InRegion(self, node: InRegion, regions: Mapping[str, Region]) -> list[Halfspace] | Circle:
        if node.name not in regions:
            known = ", ".join(sorted(regions)) or "none given"
            raise ValueError(f"unknown region {node.name!r} (regions: {known})")
        region = regions[node.name]
        return region if isinstance(region, Circle) else self._box(region)

    def visit_InBox(self, node: InBox, regions: Mapping[str, Region]) -> list[Halfspace]:
        return self._box(node.box)

    def visit_InCircle(self, node: InCircle, regions: Mapping[str, Region]) -> Circle:
        return node.circle

    def visit_Compare(self, node: Compare, regions: Mapping[str, Region]) -> list[Halfspace]:
        if node.op in (">", ">="):
            return [(node.index, 1.0, -node.value)]
        return [(node.index, -1.0, node.value)]

    @staticmethod
    def _box(box: Any) -> list[Halfspace]:
        x0, x1, y0, y1 = box
        return [(0, 1.0, -x0), (0, -1.0, x1), (1, 1.0, -y0), (1, -1.0, y1)]


_SHAPE = _Shape()


def circle_of(node: Formula, regions: Mapping[str, Region]) -> Circle | None:
    """The circle a predicate reads (``in_circle(...)``, ``in(NAME)`` of a circle), None for the others."""
    shape = _SHAPE.visit(node, regions)
    return shape if isinstance(shape, Circle) else None


def halfspaces(node: Formula, regions: Mapping[str, Region]) -> list[Halfspace]:
    """A predicate as affine terms ``sign * x[index] + offset``; its value is their min. A circle
    has none (TypeError: :func:`predicate_terms` and :func:`circle_of` read circles)."""
    shape = _SHAPE.visit(node, regions)
    if isinstance(shape, Circle):
        raise TypeError(f"{node} is a circle: it has no halfspaces (see stl.semantics.circle_of)")
    return shape


def predicate_terms(node: Formula, regions: Mapping[str, Region]) -> tuple[list[Halfspace], Any]:
    """A predicate's affine terms and radius for :func:`predicate_signal`: a box's or comparison's
    halfspaces with radius None, a circle's ``x - cx``, ``y - cy`` with its radius ``r``."""
    shape = _SHAPE.visit(node, regions)
    if isinstance(shape, Circle):
        return [(0, 1.0, -shape.cx), (1, 1.0, -shape.cy)], shape.r
    return shape, None


def predicate_signal(terms: Sequence[Signal], ops: Any, radius: Any = None) -> Signal:
    """A predicate's robustness: the min of its affine terms; with a ``radius`` (a circle, terms
    ``dx``, ``dy``), the signed distance ``radius - sqrt(dx^2 + dy^2)``."""
    if radius is not None:
        return radius - ops.norm2(terms[0], terms[1])
    out = terms[0]
    for term in terms[1:]:
        out = ops.min2(out, term)
    return out
