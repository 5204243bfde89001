"""Type keys: a formula's structure up to bounds and region names, and the counts of variants
under the equivalences the paper could have meant (:func:`equivalence_counts`; see
:mod:`specs.templates`)."""

from __future__ import annotations

from functools import lru_cache
from typing import Iterable, Sequence

from specs.templates import LeafBound, Variant, variants
from stl.measures import check_depth
from stl.syntax import Always, And, Compare, Eventually, FalseF, Formula, Not, Or, TrueF, Until, Visitor, node_info


class _TypeKey(Visitor):
    def visit_InRegion(self, phi: Formula) -> str:
        return "in"

    visit_InBox = visit_InCircle = visit_InRegion

    def visit_TrueF(self, phi: TrueF) -> str:
        return "true"

    def visit_FalseF(self, phi: FalseF) -> str:
        return "false"

    def visit_Compare(self, phi: Compare) -> str:
        return f"x[{phi.index}]{phi.op}"

    def visit_Not(self, phi: Not) -> str:
        return f"!({self.visit(phi.arg)})"

    def visit_Eventually(self, phi: Eventually) -> str:
        if isinstance(phi.arg, Always):  # the paper's "FG" leaf (stay tau steps within [0, T])
            return f"FG({self.visit(phi.arg.arg)})"
        return f"F({self.visit(phi.arg)})"

    def visit_Always(self, phi: Always) -> str:
        return f"G({self.visit(phi.arg)})"

    def visit_Until(self, phi: Until) -> str:
        return f"U({self.visit(phi.left)},{self.visit(phi.right)})"

    def visit_And(self, phi: And | Or) -> str:
        op = type(phi)
        parts: list[str] = []
        stack: list[Formula] = [phi]
        while stack:  # flatten a chain of the same operator (associativity)
            node = stack.pop()
            if type(node) is op:
                stack.extend((node.right, node.left))  # type: ignore[attr-defined]
            else:
                parts.append(self.visit(node))
        return f"{node_info(phi).symbol}({','.join(sorted(parts))})"  # sorted: commutativity

    visit_Or = visit_And


_TYPE_KEY = _TypeKey()


def type_key(phi: Formula) -> str:
    """The formula up to commutativity and associativity of ``&``/``|``.

    Region names (and literal boxes) become ``in``, interval bounds and comparison
    constants are dropped, and ``F`` directly over ``G`` becomes the paper's ``FG``.
    E.g. ``(F[0,2] in(A)) & ((G[1,5] in(B)) | (F[3,9] in(C)))`` ->
    ``&(F(in),|(F(in),G(in)))``. Recursion is bounded by ``MAX_DEPTH``.
    """
    check_depth(phi)
    return _TYPE_KEY.visit(phi)


@lru_cache(maxsize=None)
def variant_key(v: Variant) -> str:
    bounds: list[LeafBound] = [1 if k == "FG" else (0, 1) for k in v.leaves]
    return type_key(v.instantiate(bounds))


def _skeleton(v: Variant) -> tuple | str:
    """Nested ``(op, left, right)`` tuples over leaf kinds."""
    lv, ops = v.leaves, v.ops
    if v.shape == "single":
        return lv[0]
    if v.shape == "pair":
        return (ops[0], lv[0], lv[1])
    if v.shape == "left":
        return (ops[1], (ops[0], lv[0], lv[1]), lv[2])
    return (ops[0], lv[0], (ops[1], lv[1], lv[2]))


def _normal(node: tuple | str, comm: frozenset[str], assoc: frozenset[str]) -> tuple | str:
    if isinstance(node, str):
        return node
    op = node[0]
    kids: list = []
    for child in node[1:]:
        c = _normal(child, comm, assoc)
        if op in assoc and isinstance(c, tuple) and c[0] == op:
            kids.extend(c[1:])
        else:
            kids.append(c)
    if op in comm:
        kids.sort(key=repr)
    return (op, *kids)


def count_classes(vs: Sequence[Variant], commutative: Iterable[str] = (), associative: Iterable[str] = (),
                  across_templates: bool = True) -> int:
    """Number of classes of ``vs`` when the named operators (``'and'``, ``'or'``) may be
    reordered (commutative) or re-bracketed (associative); per template or across templates."""
    comm, assoc = frozenset(commutative), frozenset(associative)
    keys = {(None if across_templates else v.template, _normal(_skeleton(v), comm, assoc)) for v in vs}
    return len(keys)


def equivalence_counts(vs: Sequence[Variant] | None = None) -> dict[str, int]:
    """Class counts of ``vs`` (default: T1-T4) under every combination of commutativity and
    associativity of ``and``/``or``, per template and across templates.

    Keys look like ``"comm={and,or} assoc={or} across"``; ``"literal"`` is ``len(vs)``.
    """
    vs = variants() if vs is None else tuple(vs)
    subsets = [(), ("and",), ("or",), ("and", "or")]
    out = {"literal": len(vs)}
    for across in (False, True):
        for comm in subsets:
            for assoc in subsets:
                name = (f"comm={{{','.join(comm)}}} assoc={{{','.join(assoc)}}} "
                        f"{'across' if across else 'per-template'}")
                out[name] = count_classes(vs, comm, assoc, across)
    return out
