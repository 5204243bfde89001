"""Canonical text of a formula: parses back to an equal formula.

Operators are written from their :class:`stl.syntax.NodeInfo` (prefix for arity 1, infix
for arity 2, the interval right after the symbol, brackets by :func:`stl.syntax.bare_operand`);
atoms each have their own case.
"""

from __future__ import annotations

from stl.syntax import PRINTER, Compare, FalseF, Formula, InBox, InCircle, InRegion, TrueF, Visitor, bare_operand, node_info


def format_number(v: float) -> str:
    """Shortest text that reads back as the same float."""
    return repr(float(v))


class _AtomText(Visitor):
    def visit_TrueF(self, phi: TrueF) -> str:
        return "true"

    def visit_FalseF(self, phi: FalseF) -> str:
        return "false"

    def visit_InRegion(self, phi: InRegion) -> str:
        return f"in({phi.name})"

    def visit_InBox(self, phi: InBox) -> str:
        return "in(" + ", ".join(format_number(v) for v in phi.box) + ")"

    def visit_InCircle(self, phi: InCircle) -> str:
        return "in_circle(" + ", ".join(format_number(v) for v in phi.circle.params) + ")"

    def visit_Compare(self, phi: Compare) -> str:
        return f"x[{phi.index}] {phi.op} {format_number(phi.value)}"


_ATOM_TEXT = _AtomText()


def _operand(child: Formula, parent: Formula) -> str:
    text = to_text(child)
    return text if bare_operand(child, parent) else f"({text})"


def to_text(phi: Formula) -> str:
    """Canonical text: operands of binary operators are bracketed unless they are atoms."""
    info = node_info(phi)
    if info.arity == 0:
        return _ATOM_TEXT.visit(phi)
    interval = f"[{phi.a},{phi.b}]" if info.temporal else ""  # type: ignore[attr-defined]
    if info.arity == 1:
        (arg,) = phi.children
        return f"{info.symbol}{interval}{' ' if interval else ''}{_operand(arg, phi)}"
    if info.arity == 2:
        left, right = phi.children
        return f"{_operand(left, phi)} {info.symbol}{interval} {_operand(right, phi)}"
    raise TypeError(f"no text form for {type(phi).__name__} (arity {info.arity})")


PRINTER.append(to_text)  # str(phi) (stl.syntax.Formula.__str__)
