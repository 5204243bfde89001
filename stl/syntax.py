"""The STL abstract syntax: frozen, hashable nodes that are pure data.

Semantics live in :mod:`stl.semantics`; this module only knows how a formula is
built, printed and measured (``horizon``, ``depth``).

What the code elsewhere needs to know about an operator is said once, here: each node
class carries a :class:`NodeInfo` (``info``: arity, symbol, bracket rule, temporal or
not, the semantics' kind), and code with a case per node class subclasses
:class:`Visitor`, which raises for a class it has no case for. A new node class
therefore fails loudly in every place not yet taught about it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, ClassVar, Iterator, Union

from stl.shapes import Box, Circle, check_box, check_circle  # noqa: F401  (Box, check_box: importable from here too)

#: Deepest nesting any entry point accepts; keeps every recursive walk far from
#: Python's recursion limit (the parser reports deeper input as a ParseError).
MAX_DEPTH = 100

#: the canonical printer, ``[stl.printer.to_text]``: registered by :mod:`stl.printer` (which the
#: package imports), so that the syntax never imports the printer that reads it
PRINTER: list[Callable[["Formula"], str]] = []


class Formula:
    """Base of every STL node. Subclasses are frozen dataclasses."""

    __slots__ = ()

    @property
    def children(self) -> tuple["Formula", ...]:
        return ()

    @property
    def horizon(self) -> int:
        """Steps after ``t`` the formula needs to be decided."""
        raise NotImplementedError(type(self).__name__)

    def __str__(self) -> str:
        return PRINTER[0](self)

    def walk(self) -> Iterator["Formula"]:
        """Pre-order traversal, iterative (safe for deep formulas)."""
        stack: list[Formula] = [self]
        while stack:
            node = stack.pop()
            yield node
            stack.extend(reversed(node.children))

    # Python's dataclass-generated __eq__/__hash__ recurse; keep them but make
    # sure no formula deeper than MAX_DEPTH is ever built by our own code paths.


# ------------------------------------------------------------ metadata ----

#: How tightly a node's text binds, for the bracket rule (:func:`bare_operand`):
#: ``TIGHT`` is never bracketed as an operand, ``PREFIX`` only as an operand of an
#: infix operator, ``LOOSE`` always.
LOOSE, PREFIX, TIGHT = 0, 1, 2


@dataclass(frozen=True)
class NodeInfo:
    """What the printer, the semantics and the encoders read about a node class.

    ``kind``: the name of its rule in :data:`stl.semantics.KINDS`; ``arity``: its number of
    operands (0 for atoms), in the order of ``children``; ``symbol``: the operator's text
    (None for atoms, which print themselves); ``temporal``: it has an interval ``a``, ``b``
    (printed right after the symbol); ``binding``: ``TIGHT``, ``PREFIX`` or ``LOOSE``.
    An operator of arity 1 is written prefix, one of arity 2 infix.
    """

    kind: str
    arity: int
    symbol: str | None = None
    temporal: bool = False
    binding: int = LOOSE


def node_info(node: Formula) -> NodeInfo:
    """The metadata of ``node``'s own class (not inherited: a subclass is a new node class)."""
    cls = type(node)
    info = _INFO.get(cls)
    if info is None:
        info = cls.__dict__.get("info")
        if not isinstance(info, NodeInfo):
            raise TypeError(f"not an STL formula node: {cls.__name__} "
                            f"(a node class declares its NodeInfo as `info`)")
        _INFO[cls] = info
    return info


_INFO: dict[type, NodeInfo] = {}  # node_info's lookups, by class (encoders call it per node)


def bare_operand(child: Formula, parent: Formula) -> bool:
    """The bracket rule: ``child`` is written without brackets as an operand of ``parent``.

    A prefix operator (arity 1) takes ``TIGHT`` and ``PREFIX`` operands bare, an infix
    operator only ``TIGHT`` ones.
    """
    need = PREFIX if node_info(parent).arity == 1 else TIGHT
    return node_info(child).binding >= need


class Visitor:
    """One case per node class: ``visit(node, *args)`` calls ``visit_<ClassName>(node, *args)``.

    There is no default case: a node class without a method raises TypeError (rtamt's
    visitor returns a child's value instead, so a missing case gives a wrong number).
    Dispatch is on the name of the node's own class (a subclass of a node class has no
    case until it gets one); a visitor shares one case between classes by aliasing it,
    ``visit_InBox = visit_InRegion``.
    """

    def visit(self, node: Formula, *args: Any) -> Any:
        method = getattr(self, "visit_" + type(node).__name__, None)
        if method is None:
            if not isinstance(node, Formula):
                raise TypeError(f"not an STL formula node: {type(node).__name__}")
            raise TypeError(f"no case for {type(node).__name__} nodes in "
                            f"{type(self).__module__}.{type(self).__qualname__}")
        return method(node, *args)


# ---------------------------------------------------------------- atoms ----


@dataclass(frozen=True, slots=True)
class TrueF(Formula):
    """The constant ``true`` (robustness +inf)."""

    info: ClassVar[NodeInfo] = NodeInfo("true", 0, binding=TIGHT)

    @property
    def horizon(self) -> int:
        return 0


@dataclass(frozen=True, slots=True)
class FalseF(Formula):
    """The constant ``false`` (robustness -inf)."""

    info: ClassVar[NodeInfo] = NodeInfo("false", 0, binding=TIGHT)

    @property
    def horizon(self) -> int:
        return 0


@dataclass(frozen=True, slots=True)
class InRegion(Formula):
    """``in(NAME)``: the position (state 0, 1) lies in the named region (a box or a circle)."""

    info: ClassVar[NodeInfo] = NodeInfo("box", 0, binding=TIGHT)

    name: str

    @property
    def horizon(self) -> int:
        return 0


@dataclass(frozen=True, slots=True)
class InBox(Formula):
    """``in(x0, x1, y0, y1)``: the position lies in this literal box."""

    info: ClassVar[NodeInfo] = NodeInfo("box", 0, binding=TIGHT)

    x0: float
    x1: float
    y0: float
    y1: float

    def __post_init__(self) -> None:
        check_box(self.box, "box")

    @property
    def box(self) -> Box:
        return (self.x0, self.x1, self.y0, self.y1)

    @property
    def horizon(self) -> int:
        return 0


@dataclass(frozen=True, slots=True)
class InCircle(Formula):
    """``in_circle(cx, cy, r)``: the position lies in this literal disk (signed distance ``r - |q - c|``)."""

    info: ClassVar[NodeInfo] = NodeInfo("circle", 0, binding=TIGHT)

    cx: float
    cy: float
    r: float

    def __post_init__(self) -> None:
        check_circle(self.circle.params, "circle")

    @property
    def circle(self) -> Circle:
        return Circle(self.cx, self.cy, self.r)

    @property
    def horizon(self) -> int:
        return 0


COMPARISONS = (">", ">=", "<", "<=")


@dataclass(frozen=True, slots=True)
class Compare(Formula):
    """``x[index] op value``; ``>``/``>=`` give ``x_i - c``, ``<``/``<=`` give ``c - x_i``."""

    info: ClassVar[NodeInfo] = NodeInfo("cmp", 0)  # bracketed as an operand, for readability

    index: int
    op: str
    value: float

    def __post_init__(self) -> None:
        if self.op not in COMPARISONS:
            raise ValueError(f"unknown comparison {self.op!r}; expected one of {COMPARISONS}")
        if not isinstance(self.index, int) or self.index < 0:
            raise ValueError(f"state index must be a non-negative integer, got {self.index!r}")
        if not math.isfinite(self.value):
            raise ValueError(f"comparison constant must be finite, got {self.value!r}")

    @property
    def horizon(self) -> int:
        return 0


Predicate = Union[InRegion, InBox, InCircle, Compare]

# ------------------------------------------------------------ operators ----


@dataclass(frozen=True, slots=True)
class Not(Formula):
    """``!arg``: the negation."""

    info: ClassVar[NodeInfo] = NodeInfo("not", 1, "!", binding=PREFIX)

    arg: Formula

    @property
    def children(self) -> tuple[Formula, ...]:
        return (self.arg,)

    @property
    def horizon(self) -> int:
        return self.arg.horizon


@dataclass(frozen=True, slots=True)
class And(Formula):
    """``left & right``: min."""

    info: ClassVar[NodeInfo] = NodeInfo("and", 2, "&")

    left: Formula
    right: Formula

    @property
    def children(self) -> tuple[Formula, ...]:
        return (self.left, self.right)

    @property
    def horizon(self) -> int:
        return max(self.left.horizon, self.right.horizon)


@dataclass(frozen=True, slots=True)
class Or(Formula):
    """``left | right``: max."""

    info: ClassVar[NodeInfo] = NodeInfo("or", 2, "|")

    left: Formula
    right: Formula

    @property
    def children(self) -> tuple[Formula, ...]:
        return (self.left, self.right)

    @property
    def horizon(self) -> int:
        return max(self.left.horizon, self.right.horizon)


def _check_interval(a: int, b: int) -> None:
    if not (isinstance(a, int) and isinstance(b, int)) or isinstance(a, bool) or isinstance(b, bool):
        raise ValueError(f"interval bounds must be integers, got [{a!r}, {b!r}]")
    if a < 0 or b < a:
        raise ValueError(f"interval [{a}, {b}] must satisfy 0 <= a <= b")


@dataclass(frozen=True, slots=True)
class Eventually(Formula):
    """``F[a,b] arg``: max over t+a..t+b."""

    info: ClassVar[NodeInfo] = NodeInfo("F", 1, "F", temporal=True, binding=PREFIX)

    a: int
    b: int
    arg: Formula

    def __post_init__(self) -> None:
        _check_interval(self.a, self.b)

    @property
    def children(self) -> tuple[Formula, ...]:
        return (self.arg,)

    @property
    def horizon(self) -> int:
        return self.b + self.arg.horizon


@dataclass(frozen=True, slots=True)
class Always(Formula):
    """``G[a,b] arg``: min over t+a..t+b."""

    info: ClassVar[NodeInfo] = NodeInfo("G", 1, "G", temporal=True, binding=PREFIX)

    a: int
    b: int
    arg: Formula

    def __post_init__(self) -> None:
        _check_interval(self.a, self.b)

    @property
    def children(self) -> tuple[Formula, ...]:
        return (self.arg,)

    @property
    def horizon(self) -> int:
        return self.b + self.arg.horizon


@dataclass(frozen=True, slots=True)
class Until(Formula):
    """``left U[a,b] right``: max over t1 in t+[a,b] of min(right(t1), min over [t, t1] of left).

    The left operand must hold at t1 too (the paper's and stlcg's inclusive until).
    """

    info: ClassVar[NodeInfo] = NodeInfo("U", 2, "U", temporal=True)

    a: int
    b: int
    left: Formula
    right: Formula

    def __post_init__(self) -> None:
        _check_interval(self.a, self.b)

    @property
    def children(self) -> tuple[Formula, ...]:
        return (self.left, self.right)

    @property
    def horizon(self) -> int:
        return self.b + max(self.left.horizon, self.right.horizon)


#: Every node class, atoms first; each declares its :class:`NodeInfo`.
NODE_CLASSES = (TrueF, FalseF, InRegion, InBox, InCircle, Compare, Not, And, Or, Eventually, Always, Until)
ATOMS = tuple(c for c in NODE_CLASSES if c.info.arity == 0)
TEMPORAL = tuple(c for c in NODE_CLASSES if c.info.temporal)
