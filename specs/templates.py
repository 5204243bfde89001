"""The paper's specification templates, their structure variants, and their variants.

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
50 and 6 together (``tests/specs/test_templates.py`` checks all 33 counts). Across
templates and up to commutativity and associativity there are exactly 19 types, the 19
rows of the paper's Table VII (:data:`PAPER_TYPES`). Training samples one
specification per literal variant; evaluation groups by the 19 types (:func:`type_key`).

Type keys: :mod:`specs.type_keys`; the paper's tables: :mod:`specs.paper_tables`; the sampler:
:mod:`specs.sampler`.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Iterable, Sequence, Union

import numpy as np

from control.systems import HORIZON
from stl.syntax import Always, And, Eventually, Formula, InRegion, Or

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
        # F[0,T] G[0,tau] with windows cut at T, written within the horizon T (README, "Formulas": synthesis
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
