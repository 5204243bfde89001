"""The paper's specification templates, their structure variants, type keys and a sampler.

Templates (paper Tables IV and V; ``T = 16`` steps, leaves ``X in {F, G}``)::

    T1   ((X1[t1,t1'] in(A)) op1 (X2[t2,t2'] in(B))) op2 (X3[t3,t3'] in(C))
    T2   (X1[t1,t1'] in(A)) op1 ((X2[t2,t2'] in(B)) op2 (X3[t3,t3'] in(C)))
    T3   T1's shape with every leaf F[0,T-tau] G[0,tau] in(R)
    T4   T2's shape with every leaf F[0,T-tau] G[0,tau] in(R)
    T'1  X[t,t'] in(A)
    T'2  (X1[t1,t1'] in(A)) op (X2[t2,t2'] in(B))
    T'3  ((F[0,T-tau] G[0,tau] in(A)) op1 (X1[t1,t1'] in(B))) op2 (X2[t2,t2'] in(C))

with ``(op1, op2) in {(and, or), (or, and), (or, or)}`` (the paper: "if the former is
and, the latter is automatically or") and ``op in {and, or}``.

Variant counts. We implement every *literal* variant: T1 24, T2 24, T3 3, T4 3 (54 in
all), T'1 2, T'2 8, T'3 12. The paper states 50 for T1-T4 and 2, 6, 12 for T'1-T'3.
:func:`equivalence_counts` counts variants under every combination of commutativity and
associativity of ``and``/``or``, per template or across templates. For T1-T4: 54
literal; 45 with associativity of ``or`` across templates (T1 (or,or) is T2 (or,or));
42 / 21 with commutativity of both per template / across; 38 / 19 with commutativity
and associativity per template / across. 50 arises only when ``and`` alone commutes
(per template), and that rule gives 7, not the paper's 6, for T'2 (6 needs ``or`` to
commute too, which takes T1-T4 to 42 or fewer). So no one equivalence gives the paper's
50 and 6 together (``tests/stl/test_templates.py`` checks all 33 counts). Across
templates and up to commutativity and associativity there are exactly 19 types, the 19
rows of the paper's Table VII (:data:`PAPER_TYPES`). Training samples one
specification per literal variant; evaluation groups by the 19 types (:func:`type_key`).
"""

from __future__ import annotations

import itertools
import re
from dataclasses import dataclass
from functools import lru_cache
from typing import Iterable, Mapping, Sequence, Union

import numpy as np

from stl.syntax import (
    Always, And, Box, Compare, Eventually, FalseF, Formula, InRegion, Not, Or, TrueF, Until, Visitor,
    check_depth, node_info, region_names,
)
from stl.systems import HORIZON

LEAF_KINDS = ("F", "G", "FG")
#: ``(op1, op2)`` pairs of the three-leaf templates, in the order we enumerate them.
OP_PAIRS: tuple[tuple[str, str], ...] = (("and", "or"), ("or", "and"), ("or", "or"))
OPS = ("and", "or")

#: Template names (display) and Python-safe aliases.
TEMPLATE_NAMES = ("T1", "T2", "T3", "T4", "T'1", "T'2", "T'3")
TEMPLATE_ALIASES = {"Tp1": "T'1", "Tp2": "T'2", "Tp3": "T'3"}
TRAIN_TEMPLATES = ("T1", "T2", "T3", "T4")
EXTRA_TEMPLATES = ("T'1", "T'2", "T'3")

#: Shapes: ``single`` X, ``pair`` a op b, ``left`` (a op1 b) op2 c, ``right`` a op1 (b op2 c).
_SHAPES = {"T1": "left", "T2": "right", "T3": "left", "T4": "right",
           "T'1": "single", "T'2": "pair", "T'3": "left"}

# Leaf bounds: (tau, tau') for an F/G leaf, tau for an FG leaf (F[0,T-tau] G[0,tau]).
LeafBound = Union[tuple[int, int], int]


def canonical_template(name: str) -> str:
    """``"T'1"`` for ``"T'1"`` or its alias ``"Tp1"``; ValueError for anything else."""
    name = TEMPLATE_ALIASES.get(name, name)
    if name not in TEMPLATE_NAMES:
        raise ValueError(f"unknown template {name!r}; expected one of {TEMPLATE_NAMES} "
                         f"(or the aliases {tuple(TEMPLATE_ALIASES)})")
    return name


# ------------------------------------------------------------ variants ----


@dataclass(frozen=True)
class Variant:
    """One structure variant of a template: leaf kinds and operators fixed, bounds and regions free.

    ``leaves`` holds ``'F'``, ``'G'`` or ``'FG'`` per leaf (regions A, B, C in order),
    ``ops`` the binary operators (``()`` for T'1, ``(op,)`` for T'2, ``(op1, op2)``).
    """

    template: str
    leaves: tuple[str, ...]
    ops: tuple[str, ...]

    def __post_init__(self) -> None:
        object.__setattr__(self, "template", canonical_template(self.template))
        shape = self.shape
        n_leaves = {"single": 1, "pair": 2, "left": 3, "right": 3}[shape]
        if len(self.leaves) != n_leaves or any(k not in LEAF_KINDS for k in self.leaves):
            raise ValueError(f"{self.template} needs {n_leaves} leaves from {LEAF_KINDS}, got {self.leaves}")
        if len(self.ops) != n_leaves - 1 or any(o not in OPS for o in self.ops):
            raise ValueError(f"{self.template} needs {n_leaves - 1} operators from {OPS}, got {self.ops}")

    @property
    def shape(self) -> str:
        return _SHAPES[self.template]

    @property
    def id(self) -> str:
        """E.g. ``"T1/F,G,F/and,or"``, ``"T'1/G"``."""
        parts = [self.template, ",".join(self.leaves)]
        if self.ops:
            parts.append(",".join(self.ops))
        return "/".join(parts)

    @property
    def template_alias(self) -> str:
        """Python-safe template name: ``"Tp1"`` for ``"T'1"``, else the name itself."""
        return self.template.replace("'", "p")

    @property
    def region_names(self) -> tuple[str, ...]:
        return ("A", "B", "C")[: len(self.leaves)]

    @property
    def type_key(self) -> str:
        return _variant_key(self)

    def instantiate(self, bounds: Sequence[LeafBound], names: Sequence[str] | None = None,
                    horizon: int = HORIZON, fg_window: str = "table") -> Formula:
        """The formula with these leaf bounds (``(tau, tau')`` for F/G, ``tau`` for FG).

        ``names`` defaults to A, B, C; ``horizon`` is the T of ``F[0,T-tau] G[0,tau]``
        (``fg_window="figure"``: ``F[0,T] G[0,tau]``, see :class:`SamplerConfig`).
        """
        names = tuple(names) if names is not None else self.region_names
        if len(bounds) != len(self.leaves) or len(names) != len(self.leaves):
            raise ValueError(f"{self.id} has {len(self.leaves)} leaves; got {len(bounds)} bounds "
                             f"and {len(names)} region names")
        leaves = [_leaf(kind, b, name, horizon, fg_window) for kind, b, name in zip(self.leaves, bounds, names)]
        ops = [And if o == "and" else Or for o in self.ops]
        if self.shape == "single":
            return leaves[0]
        if self.shape == "pair":
            return ops[0](leaves[0], leaves[1])
        if self.shape == "left":
            return ops[1](ops[0](leaves[0], leaves[1]), leaves[2])
        return ops[0](leaves[0], ops[1](leaves[1], leaves[2]))

    def __str__(self) -> str:
        return self.id


FG_WINDOWS = ("table", "figure")
"""How an FG leaf's outer window is read: Table III's ``F[0,T-tau]`` or Figure 3's ``F[0,T]``."""


def check_fg_window(fg_window: str) -> str:
    """``fg_window`` if it is one of :data:`FG_WINDOWS`; ValueError otherwise."""
    if fg_window not in FG_WINDOWS:
        raise ValueError(f"fg_window must be one of {', '.join(FG_WINDOWS)}, got {fg_window!r}")
    return fg_window


def _leaf(kind: str, bound: LeafBound, name: str, horizon: int, fg_window: str = "table") -> Formula:
    region = InRegion(name)
    if kind == "FG":
        check_fg_window(fg_window)
        if not isinstance(bound, (int, np.integer)):
            raise ValueError(f"an FG leaf takes one integer tau, got {bound!r}")
        tau = int(bound)
        if not 0 <= tau <= horizon:
            raise ValueError(f"FG leaf needs 0 <= tau <= {horizon}, got {tau}")
        stay = Eventually(0, horizon - tau, Always(0, tau, region))
        # F[0,T] G[0,tau] with windows cut at T, written within the horizon T (CONTRACT: synthesis
        # refuses horizon > T): a stay that starts after T - tau is cut to [t, T], and the
        # weakest of those, in A at T, is the only one not already covered by the full stay
        return Or(stay, Always(horizon, horizon, region)) if fg_window == "figure" else stay
    if isinstance(bound, (int, np.integer)) or len(bound) != 2:
        raise ValueError(f"an {kind} leaf takes a pair (tau, tau'), got {bound!r}")
    a, b = int(bound[0]), int(bound[1])
    return Eventually(a, b, region) if kind == "F" else Always(a, b, region)


def _template_variants(name: str) -> list[Variant]:
    fg = ("F", "G")
    if name == "T'1":
        return [Variant(name, (x,), ()) for x in fg]
    if name == "T'2":
        return [Variant(name, xs, (op,)) for op in OPS for xs in itertools.product(fg, repeat=2)]
    if name in ("T3", "T4"):
        return [Variant(name, ("FG",) * 3, ops) for ops in OP_PAIRS]
    if name == "T'3":
        return [Variant(name, ("FG",) + xs, ops) for ops in OP_PAIRS for xs in itertools.product(fg, repeat=2)]
    return [Variant(name, xs, ops) for ops in OP_PAIRS for xs in itertools.product(fg, repeat=3)]


def variants(templates: Iterable[str] = TRAIN_TEMPLATES) -> tuple[Variant, ...]:
    """All literal structure variants of these templates, in a fixed order (T1 first, ...)."""
    if isinstance(templates, str):
        templates = (templates,)
    out: list[Variant] = []
    for name in templates:
        out.extend(_template_variants(canonical_template(name)))
    return tuple(out)


def variant_by_id(variant_id: str) -> Variant:
    """Inverse of :attr:`Variant.id`."""
    parts = variant_id.split("/")
    if len(parts) not in (2, 3):
        raise ValueError(f"not a variant id: {variant_id!r} (expected e.g. 'T1/F,G,F/and,or')")
    ops = tuple(parts[2].split(",")) if len(parts) == 3 else ()
    return Variant(parts[0], tuple(parts[1].split(",")), ops)


# ------------------------------------------------------------ type keys ----


class _TypeKey(Visitor):
    def visit_InRegion(self, phi: Formula) -> str:
        return "in"

    visit_InBox = visit_InRegion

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
def _variant_key(v: Variant) -> str:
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


# -------------------------------------------------------- paper tables ----


@dataclass(frozen=True)
class PaperType:
    """One row of the paper's Table VII: a specification type (bounds omitted)."""

    row: int
    label: str
    key: str


_PAPER_LABELS = (
    "F∧(F∨F)", "(F∧F)∨F", "F∨F∨F", "F∧(F∨G)", "(F∧F)∨G", "(F∨F)∧G", "F∨(F∧G)", "F∨F∨G",
    "F∧(G∨G)", "(F∧G)∨G", "(F∨G)∧G", "F∨(G∧G)", "F∨G∨G", "G∧(G∨G)", "(G∧G)∨G", "G∨G∨G",
    "FG∧(FG∨FG)", "(FG∧FG)∨FG", "FG∨FG∨FG",
)


def label_formula(label: str) -> Formula:
    """A formula of a Table VII label (``"F∧(F∨G)"``), with dummy bounds and region A."""
    from stl.parser import parse

    leaf = {"FG": "(F[0,8] G[0,8] in(A))", "F": "(F[0,1] in(A))", "G": "(G[0,1] in(A))"}
    text = re.sub(r"FG|F|G", lambda m: leaf[m.group()], label)
    return parse(text.replace("∧", " & ").replace("∨", " | "))


#: Table VII's rows 1..19 in the paper's order; every T1-T4 variant has exactly one.
PAPER_TYPES: tuple[PaperType, ...] = tuple(
    PaperType(i + 1, lab, type_key(label_formula(lab))) for i, lab in enumerate(_PAPER_LABELS)
)
PAPER_ROW_BY_KEY: dict[str, int] = {t.key: t.row for t in PAPER_TYPES}


def paper_type(key_or_formula: str | Formula) -> PaperType:
    """The Table VII row of a type key or formula; ValueError when it is not one of the 19."""
    key = key_or_formula if isinstance(key_or_formula, str) else type_key(key_or_formula)
    row = PAPER_ROW_BY_KEY.get(key)
    if row is None:
        raise ValueError(f"type {key!r} is not one of the paper's 19 Table VII types")
    return PAPER_TYPES[row - 1]


#: Model ids used for the paper's numbers, and the paper's names for them.
PAPER_MODELS = ("seq", "gnn", "tree", "seq_attn", "gnn_attn", "tree_attn")
PAPER_MODEL_LABELS = {
    "seq": "(I) LSTM", "gnn": "(II) GNN", "tree": "(III) Tree LSTM",
    "seq_attn": "(I) Attention LSTM", "gnn_attn": "(II) Attention GNN",
    "tree_attn": "(III) Attention Tree LSTM",
}


@dataclass(frozen=True)
class PaperCell:
    """One Table VII entry as printed (negated robustness) and its sign-flipped robustness."""

    negative_robustness: float
    success: float

    @property
    def robustness(self) -> float:
        return -self.negative_robustness


# Table VII ("Negative averaged robustness and success rate ..."): the robustness column is
# the NEGATIVE of the mean robustness, stored exactly as printed; use PaperCell.robustness
# for the sign-flipped value. Columns: LSTM, GNN, Tree LSTM, then the attention versions.
_TABLE_VII_ROWS = (
    (0.327976, 0.04, -0.301471, 0.84, -0.423321, 0.96, -0.541322, 0.975, -0.227308, 0.86, -0.474158, 0.94),
    (-0.696736, 1.0, -0.626746, 1.0, -0.70485, 1.0, -0.713727, 0.995, -0.6754, 1.0, -0.694092, 1.0),
    (-0.690055, 0.995098, -0.63336, 1.0, -0.702956, 1.0, -0.710401, 1.0, -0.669008, 1.0, -0.689601, 1.0),
    (0.381445, 0.03, -0.284011, 0.84, -0.417159, 0.92, -0.448311, 0.925, -0.167249, 0.8, -0.465502, 0.92),
    (-0.103956, 0.45, -0.254708, 0.86, -0.364633, 0.92, -0.347309, 0.815, -0.144392, 0.76, -0.249271, 0.82),
    (0.656914, 0.065, 0.100892, 0.5, -0.155257, 0.64, -0.103916, 0.67, 0.591498, 0.08, -0.213135, 0.76),
    (-0.701816, 1.0, -0.617034, 1.0, -0.700855, 1.0, -0.721272, 1.0, -0.680011, 1.0, -0.693411, 1.0),
    (-0.692943, 1.0, -0.583235, 1.0, -0.652931, 1.0, -0.706845, 1.0, -0.652286, 1.0, -0.654281, 1.0),
    (0.683614, 0.0, 0.31907, 0.2, -0.162956, 0.6, -0.166623, 0.71, 0.587816, 0.02, -0.015224, 0.56),
    (-0.402167, 0.78, -0.491718, 0.86, -0.454669, 0.82, -0.375936, 0.785, -0.474956, 0.84, -0.517188, 0.86),
    (0.606332, 0.02, 0.050534, 0.54, -0.21149, 0.78, -0.180167, 0.705, 0.569004, 0.04, -0.22129, 0.8),
    (-0.705601, 1.0, -0.628041, 1.0, -0.701515, 1.0, -0.7172, 1.0, -0.683054, 1.0, -0.694087, 1.0),
    (-0.67938, 1.0, -0.59546, 1.0, -0.635411, 1.0, -0.700237, 1.0, -0.634373, 1.0, -0.661482, 1.0),
    (0.397373, 0.0, -0.10246, 0.62, -0.27755, 0.76, -0.173673, 0.725, 0.283947, 0.2, -0.278279, 0.8),
    (-0.49999, 0.855, -0.487519, 0.94, -0.564431, 0.92, -0.478985, 0.9, -0.472312, 0.88, -0.527234, 0.94),
    (-0.603754, 0.97549, -0.42549, 0.882353, -0.400755, 0.931373, -0.60662, 0.955882, -0.471917, 0.95098,
     -0.474357, 0.941176),
    (0.388273, 0.0, -0.47417, 1.0, -0.483941, 0.96, -0.553777, 0.99, 0.043371, 0.46, -0.505987, 0.98),
    (-0.678117, 1.0, -0.623349, 1.0, -0.703507, 1.0, -0.69522, 1.0, -0.653996, 1.0, -0.68987, 1.0),
    (-0.631755, 0.985294, -0.621294, 1.0, -0.696392, 1.0, -0.606398, 0.97549, -0.641196, 1.0, -0.676629, 1.0),
)

#: model id -> 19 cells, row 1 first (row i is ``PAPER_TYPES[i-1]``).
PAPER_TABLE_VII: dict[str, tuple[PaperCell, ...]] = {
    m: tuple(PaperCell(r[2 * j], r[2 * j + 1]) for r in _TABLE_VII_ROWS) for j, m in enumerate(PAPER_MODELS)
}

#: Table II: model id -> (mean robustness, success rate) over the T1-T4 test set.
PAPER_TABLE_II: dict[str, tuple[float, float]] = {
    "seq": (0.23, 0.62), "gnn": (0.46, 0.89), "tree": (0.50, 0.92),
    "seq_attn": (0.51, 0.91), "gnn_attn": (0.27, 0.70), "tree_attn": (0.52, 0.93),
}

#: Table VI: model id -> template -> (mean robustness, success rate) on T'1-T'3
#: (models trained on T1-T4 only).
PAPER_TABLE_VI: dict[str, dict[str, tuple[float, float]]] = {
    "seq_attn": {"T'1": (0.59, 1.00), "T'2": (0.42, 0.85), "T'3": (0.37, 0.81)},
    "tree_attn": {"T'1": (-0.35, 0.32), "T'2": (-0.18, 0.56), "T'3": (0.44, 0.89)},
}


# -------------------------------------------------------------- sampler ----


@dataclass(frozen=True)
class SamplerConfig:
    """How bounds and regions are drawn (defaults: the paper's experiment)."""

    horizon: int = HORIZON
    """T: F/G leaves draw integers 0 <= tau < tau' <= T; FG leaves F[0,T-tau] G[0,tau]."""
    fg_tau_min: int = 1
    """Smallest tau of an FG leaf."""
    fg_tau_max: int | None = None
    """Largest tau of an FG leaf; None means T // 2 (the paper's 8 for T = 16)."""
    workspace: tuple[float, float] = (0.0, 5.0)
    """Regions lie inside [lo, hi]^2."""
    side: float = 1.5
    """Side of the square regions."""
    max_tries: int = 10_000
    """Region configurations drawn before giving up (rejection sampling)."""
    fg_window: str = "table"
    """FG leaves: ``table`` is Table III's ``F[0,T-tau] G[0,tau]`` (the stay ends by T);
    ``figure`` is ``F[0,T] G[0,tau]``, the form of the paper's Figure 3 caption (e.g.
    ``F[0,16] G[0,2]`` at T = 16), whose stay may be cut short by the end of the trajectory
    when windows are cut at T (as here, :func:`stl.semantics.window_steps`, and as stlcg's
    last-value padding does). That formula's horizon is T + tau, which synthesis refuses, so
    the leaf is written as its equal at t = 0 within the horizon, robustness included:
    ``(F[0,T-tau] G[0,tau] in(A)) | (G[T,T] in(A))``."""

    def __post_init__(self) -> None:
        if self.horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {self.horizon}")
        if not 0 <= self.fg_tau_min <= self.fg_tau_hi <= self.horizon:
            raise ValueError(f"need 0 <= fg_tau_min <= fg_tau_max <= horizon, got "
                             f"{self.fg_tau_min}, {self.fg_tau_hi}, {self.horizon}")
        check_fg_window(self.fg_window)
        lo, hi = self.workspace
        if not (self.side > 0 and hi - lo >= self.side):
            raise ValueError(f"a square of side {self.side} does not fit in [{lo}, {hi}]")

    @property
    def fg_tau_hi(self) -> int:
        return self.horizon // 2 if self.fg_tau_max is None else self.fg_tau_max


@dataclass(frozen=True)
class Specification:
    """A sampled specification: the formula (regions by name) and the regions it names."""

    formula: Formula
    regions: tuple[tuple[str, Box], ...]
    template: str
    variant: str
    type: str

    @property
    def regions_dict(self) -> dict[str, Box]:
        return dict(self.regions)

    @property
    def text(self) -> str:
        """Canonical text of the formula (README, Formulas)."""
        return str(self.formula)

    def to_record(self) -> dict[str, str]:
        """Dataset columns: formula, regions (JSON text), template, variant, type."""
        import json

        return {"formula": self.text, "regions": json.dumps({k: list(v) for k, v in self.regions}),
                "template": self.template, "variant": self.variant, "type": self.type}

    def __str__(self) -> str:
        return self.text


def as_generator(rng: np.random.Generator | int) -> np.random.Generator:
    """An explicit Generator, or a fresh one from an integer seed; never global state."""
    if isinstance(rng, np.random.Generator):
        return rng
    if isinstance(rng, (int, np.integer)) and not isinstance(rng, bool):
        return np.random.default_rng(int(rng))
    raise ValueError(f"pass a numpy.random.Generator or an integer seed, got {rng!r}")


def interval_pairs(horizon: int = HORIZON) -> np.ndarray:
    """All integer pairs 0 <= tau < tau' <= horizon, shape (P, 2) (P = 136 for T = 16)."""
    return np.array([(a, b) for a in range(horizon + 1) for b in range(a + 1, horizon + 1)], dtype=np.int64)


def sample_regions(names: Sequence[str], rng: np.random.Generator | int,
                   config: SamplerConfig = SamplerConfig()) -> tuple[tuple[str, Box], ...]:
    """Pairwise non-overlapping ``side x side`` squares inside the workspace.

    Lower-left corners are uniform, and whole configurations are redrawn until no two
    squares overlap (touching edges allowed), i.e. uniform over valid configurations.
    """
    rng = as_generator(rng)
    lo, hi = config.workspace
    s, n = config.side, len(names)
    chunk = 64
    for _ in range(0, config.max_tries, chunk):
        # the first configuration of the chunk without an overlap, checked in Python: the first
        # one usually is, and numpy's broadcast check of all 64 cost 5x the draw
        corners = rng.uniform(lo, hi - s, size=(chunk, n, 2))
        for k in range(chunk):
            c = corners[k].tolist()
            if not any(abs(c[i][0] - c[j][0]) < s and abs(c[i][1] - c[j][1]) < s
                       for i in range(n) for j in range(i + 1, n)):
                return tuple((name, (x, x + s, y, y + s)) for name, (x, y) in zip(names, c))
    raise RuntimeError(f"could not place {n} non-overlapping {s}x{s} squares in [{lo}, {hi}]^2 "
                       f"after {config.max_tries} tries")


def sample_bounds(v: Variant, rng: np.random.Generator | int,
                  config: SamplerConfig = SamplerConfig()) -> tuple[LeafBound, ...]:
    """Leaf bounds of a variant: (tau, tau') uniform over valid pairs, or tau for FG leaves."""
    rng = as_generator(rng)
    pairs = _pairs(config.horizon)
    out: list[LeafBound] = []
    for kind in v.leaves:
        if kind == "FG":
            out.append(int(rng.integers(config.fg_tau_min, config.fg_tau_hi + 1)))
        else:
            a, b = pairs[rng.integers(len(pairs))]
            out.append((int(a), int(b)))
    return tuple(out)


@lru_cache(maxsize=8)
def _pairs(horizon: int) -> np.ndarray:
    return interval_pairs(horizon)


def sample_spec(v: Variant | str, rng: np.random.Generator | int,
                config: SamplerConfig = SamplerConfig()) -> Specification:
    """One specification of a variant (or variant id): random bounds and regions."""
    v = variant_by_id(v) if isinstance(v, str) else v
    rng = as_generator(rng)
    bounds = sample_bounds(v, rng, config)
    phi = v.instantiate(bounds, horizon=config.horizon, fg_window=config.fg_window)
    regions = sample_regions(v.region_names, rng, config)
    return Specification(phi, regions, v.template, v.id, v.type_key)


def sample_batch(vs: Sequence[Variant] | None, rng: np.random.Generator | int,
                 config: SamplerConfig = SamplerConfig()) -> list[Specification]:
    """One specification per variant (default: the 54 of T1-T4), as in each training iteration."""
    vs = variants() if vs is None else vs
    rng = as_generator(rng)
    return [sample_spec(v, rng, config) for v in vs]


def specification(formula: Formula | str, regions: Mapping[str, Sequence[float]],
                  template: str = "", variant: str = "") -> Specification:
    """Wrap any formula and regions map (e.g. a dataset row) as a Specification."""
    from stl.parser import parse
    from stl.syntax import check_regions

    phi = parse(formula) if isinstance(formula, str) else formula
    regs = check_regions(regions)
    missing = [n for n in region_names(phi) if n not in regs]
    if missing:
        raise ValueError(f"formula names regions {missing} that the regions map lacks")
    return Specification(phi, tuple(sorted(regs.items())), template, variant, type_key(phi))
