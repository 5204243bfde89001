"""Formulas as rtamt specification text, for the comparison tests and the speed benchmark.

The text reads variables ``x0 .. x{n-1}`` (one per state component) and is fully
bracketed. rtamt itself is not imported here. Two of our rules are spelled in rtamt's
terms (``tests/stl/test_exact_vs_rtamt.py`` pins the rtamt behaviour they rely on):

* rtamt has no ``true``/``false`` expression: on an ``L``-sample trace
  ``always[L,L](x0 >= 0)`` is ``+inf`` and ``eventually[L,L](x0 >= 0)`` is ``-inf`` at
  every step (empty windows);
* a circle's ``r - |q - c|`` is rtamt arithmetic, ``(r - sqrt(dx * dx + dy * dy)) >= 0.0``,
  not the same floating-point operations as ours (``hypot``): values agree to rounding;
* rtamt's ``p until[a,b] q`` needs ``p`` on ``[t, t1)`` only; ours also at ``t1``, so it
  is rtamt's ``p until[a,b] (p and q)``.
"""

from __future__ import annotations

from typing import Any, Mapping

from stl.shapes import Circle
from stl.syntax import (
    Always, And, Compare, Eventually, FalseF, Formula, InBox, InCircle, InRegion, Not, Or, TrueF, Until, Visitor,
    node_info,
)

#: rtamt's words for the operators whose cases are shared, by kind.
_WORDS = {"and": "and", "or": "or", "F": "eventually", "G": "always"}


def _num(v: float) -> str:
    return repr(float(v))


def _box(x0: float, x1: float, y0: float, y1: float) -> str:
    return (f"((x0 >= {_num(x0)}) and (x0 <= {_num(x1)}) and "
            f"(x1 >= {_num(y0)}) and (x1 <= {_num(y1)}))")


def _circle(circle: Circle) -> str:
    """The signed distance ``r - |q - c|`` in rtamt's arithmetic (it has ``sqrt``), compared with 0."""
    dx, dy = f"(x0 - {_num(circle.cx)})", f"(x1 - {_num(circle.cy)})"
    return f"(({_num(circle.r)} - sqrt(({dx} * {dx}) + ({dy} * {dy}))) >= 0.0)"


class _RtamtText(Visitor):
    def __init__(self, regions: Mapping[str, Any], length: int) -> None:
        self.regions, self.length = regions, length

    def visit_TrueF(self, node: TrueF) -> str:
        return f"(always[{self.length},{self.length}](x0 >= 0.0))"

    def visit_FalseF(self, node: FalseF) -> str:
        return f"(eventually[{self.length},{self.length}](x0 >= 0.0))"

    def visit_InRegion(self, node: InRegion) -> str:
        region = self.regions[node.name]
        return _circle(region) if isinstance(region, Circle) else _box(*region)

    def visit_InCircle(self, node: InCircle) -> str:
        return _circle(node.circle)

    def visit_InBox(self, node: InBox) -> str:
        return _box(*node.box)

    def visit_Compare(self, node: Compare) -> str:
        return f"(x{node.index} {node.op} {_num(node.value)})"

    def visit_Not(self, node: Not) -> str:
        return f"(not {self.visit(node.arg)})"

    def visit_And(self, node: And | Or) -> str:
        return f"({self.visit(node.left)} {_WORDS[node_info(node).kind]} {self.visit(node.right)})"

    visit_Or = visit_And

    def visit_Eventually(self, node: Eventually | Always) -> str:
        return f"({_WORDS[node_info(node).kind]}[{node.a},{node.b}] {self.visit(node.arg)})"

    visit_Always = visit_Eventually

    def visit_Until(self, node: Until) -> str:
        p, q = self.visit(node.left), self.visit(node.right)
        # ours requires p at t1 too; rtamt's until only on [t, t1)
        return f"({p} until[{node.a},{node.b}] ({p} and {q}))"


def to_rtamt(phi: Formula, regions: Mapping[str, Any], length: int) -> str:
    """rtamt specification text of ``phi`` for a trace of ``length`` samples."""
    return _RtamtText(regions, length).visit(phi)
