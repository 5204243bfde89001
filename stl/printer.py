"""Canonical text of a formula: parses back to an equal formula."""

from __future__ import annotations

from stl.syntax import (
    Always, And, Compare, Eventually, FalseF, Formula, InBox, InRegion, Not, Or, TrueF, Until,
)


def format_number(v: float) -> str:
    """Shortest text that reads back as the same float."""
    return repr(float(v))


def _atom(phi: Formula) -> str | None:
    if isinstance(phi, TrueF):
        return "true"
    if isinstance(phi, FalseF):
        return "false"
    if isinstance(phi, InRegion):
        return f"in({phi.name})"
    if isinstance(phi, InBox):
        return "in(" + ", ".join(format_number(v) for v in phi.box) + ")"
    if isinstance(phi, Compare):
        return f"x[{phi.index}] {phi.op} {format_number(phi.value)}"
    return None


def _bare(phi: Formula) -> bool:
    """Atoms that never need brackets (comparisons get them, for readability)."""
    return isinstance(phi, (TrueF, FalseF, InRegion, InBox))


def _unary_operand(phi: Formula) -> str:
    if _bare(phi) or isinstance(phi, (Not, Eventually, Always)):
        return to_text(phi)
    return f"({to_text(phi)})"


def _binary_operand(phi: Formula) -> str:
    return to_text(phi) if _bare(phi) else f"({to_text(phi)})"


def to_text(phi: Formula) -> str:
    """Canonical text: operands of binary operators are bracketed unless they are atoms."""
    atom = _atom(phi)
    if atom is not None:
        return atom
    if isinstance(phi, Not):
        return "!" + _unary_operand(phi.arg)
    if isinstance(phi, Eventually):
        return f"F[{phi.a},{phi.b}] " + _unary_operand(phi.arg)
    if isinstance(phi, Always):
        return f"G[{phi.a},{phi.b}] " + _unary_operand(phi.arg)
    if isinstance(phi, And):
        return f"{_binary_operand(phi.left)} & {_binary_operand(phi.right)}"
    if isinstance(phi, Or):
        return f"{_binary_operand(phi.left)} | {_binary_operand(phi.right)}"
    if isinstance(phi, Until):
        return f"{_binary_operand(phi.left)} U[{phi.a},{phi.b}] {_binary_operand(phi.right)}"
    raise TypeError(f"not an STL formula node: {type(phi).__name__}")
