"""STL robustness as mixed-integer linear constraints over given state variables.

The exact semantics of README, Formulas, written as MILP constraints (the systems' steps and
the solve are :mod:`oracle.relaxation`'s):

* every value is either a constant (``+-inf`` from ``true``/``false`` and empty windows,
  folded away exactly: ``max(-inf, a) = a``, ``max(+inf, a) = +inf``, ...) or an affine
  expression with a known finite interval ``[lo, hi]``; so no variable ever holds an
  infinity and no ``+-M`` stands in for one;
* ``r = max_i a_i``: ``r >= a_i`` (lower side) and, with binaries ``z_i``, ``sum z_i = 1``,
  ``r <= a_i + M_i (1 - z_i)`` (upper side); ``min`` is ``-max(-a)``; ``!`` negates;
  predicates are the min of their affine terms (:func:`stl.semantics.halfspaces`);
  ``F``/``G`` are window max/min cut at ``T``; ``p U[a,b] q`` is the max over ``t1`` of
  ``min(q(t1), min over [t, t1] of p)`` (inclusive), the inner min built as a running chain.
* ``encoding="exact"`` writes both sides everywhere, pinning every variable to the exact
  robustness of the trajectory. ``encoding="monotone"`` (the default) writes only the side
  the objective pushes against: maximising the root, a node under an even number of
  negations needs only ``r <= max/min(...)``, one under an odd number only ``r >= ...``.
  The optimum is the same (the exact values stay feasible and nothing above them is), but
  ``min`` under even polarity and ``max`` under odd polarity need no binaries.
* nested operators of one kind are one operator: ``F (a | b)`` is the max of every ``a(s)``
  and ``b(s)`` in the window, ``a & !(b | c)`` the min of ``a``, ``-b`` and ``-c``, with one
  binary per operand instead of one per operand and per level, and with a tighter linear
  relaxation (a nested big-M weakens at every level). A node is merged into its parent only
  where the parent is its one use (a value shared by several parents, such as an operand of
  overlapping windows, is built once and its binaries shared).
* a predicate whose terms include a pair on one component with opposite signs (a box's
  ``x - a`` and ``b - x``) is at most half their constant sum (the box's half-width); its
  value's enclosure is cut there (:func:`pair_cap`). That is a bound every trajectory obeys,
  so nothing feasible is lost, and it tightens every big-M above the predicate and the
  program's linear relaxation (the root's bound starts at most at the largest half-width).

Circles. A circle's value ``r - |q - c|`` is not linear; it is written as the min of ``N`` affine
terms (``circle_sides``), one per unit normal ``n_i`` of the regular N-gon (:func:`circle_normals`),
which bounds it from the side its polarity needs (so the root stays an upper bound on every
trajectory's robustness, a proof stays a proof, and the program is no longer exact):

* even polarity (the objective pushes the value up; the value enters the root monotonically
  increasing): ``|d| >= n_i . d`` for every unit ``n_i``, so ``r - |d| <= min_i (r - n_i . d)``, an
  over-estimate: the N-gon circumscribing the disk, whose set of points at >= 0 holds the disk;
* odd polarity (under a negation: the root decreases in it): ``|d| <= max_i n_i . d / cos(pi/N)``
  (``d`` is within ``pi/N`` of some normal), so ``r - |d| >= min_i (r - n_i . d / cos(pi/N))``, an
  under-estimate: the N-gon inscribed in the disk, whose negation over-estimates ``|d| - r``.

Both are at most ``r`` (the normals sum to zero, so their max over ``d`` is >= 0): the value's cap.
With ``encoding="exact"`` every variable is pinned to these bounds, not to the exact values.

Big-M. Every expression carries an interval enclosure computed by interval arithmetic
from the variable bounds (the states' bounds are the caller's: :mod:`oracle.relaxation`).
A predicate term ``sign * x_i + c`` lies in ``[sign * lo_i + c, sign * hi_i + c]`` (sorted),
``max`` has ``[max lo_i, max hi_i]``, negation flips. For ``r <= a_i + M_i (1 - z_i)`` to be
slack when ``z_i = 0`` we need ``M_i >= hi(r) - lo(a_i)``; we use exactly that, per
constraint. Each ``M_i`` is thus the width of a true enclosure of the values involved, never a
magic constant, and it is small (tens of units for the paper's problem), which keeps HiGHS's
integrality tolerance harmless.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from oracle.milp import Expr, Model, Value, neg
from specs.spec import Spec
from stl.measures import check_depth
from stl.semantics import circle_of, halfspaces, window_steps
from stl.shapes import Circle, Region
from stl.syntax import (
    Always, And, Compare, Eventually, FalseF, Formula, InBox, InCircle, InRegion, Not, Or, TrueF, Until, Visitor,
)

_Key = tuple[Formula, int, int]  # (node, step, polarity)
_PREDICATES = (InRegion, InBox, InCircle, Compare)
#: N of the N-gons that bound a circle's value (``RelaxationConfig.circle_sides`` passes its own)
CIRCLE_SIDES = 16


@dataclass(frozen=True)
class Encoded:
    """A formula's robustness at step 0 over a model's state variables."""

    model: Model
    root: Value
    state_vars: np.ndarray
    """(T+1, n) variable ids"""


def check_formula(spec: Spec, state_dim: int = 3, kind: str = "unicycle") -> dict[str, Region]:
    """The spec's regions; ValueError for a bad spec, a formula nested too deep or a
    predicate on a state component the system (``state_dim`` components, ``kind``) lacks."""
    if not isinstance(spec, Spec):
        raise ValueError(f"expected a specs.Spec, got {type(spec).__name__}")
    phi = spec.formula
    check_depth(phi)
    regs = spec.regions_dict
    for node in phi.walk():
        if isinstance(node, Compare) and node.index >= state_dim:
            raise ValueError(f"predicate {node} reads state component {node.index}; "
                             f"the {kind} has components {', '.join(map(str, range(state_dim)))} only")
    return regs


def pair_cap(halfs: Sequence[tuple[int, float, float]]) -> float:
    """An upper bound on a predicate's value from its terms ``(index, sign, offset)`` alone: two
    terms on one state component with opposite signs (``x - a`` and ``b - x``) sum to a constant,
    so their min is at most half of it (a box's half-width). ``+inf`` when no such pair exists."""
    cap = math.inf
    for k, (i, s, c) in enumerate(halfs):
        for j, s2, c2 in halfs[k + 1:]:
            if j == i and s2 == -s:
                cap = min(cap, (c + c2) / 2.0)
    return cap


def reads_circles(phi: Formula, regs: Mapping[str, Region]) -> bool:
    """Whether the formula reads a circle: then its program bounds the robustness, never pins it."""
    return any(isinstance(n, _PREDICATES) and circle_of(n, regs) is not None for n in phi.walk())


def circle_normals(sides: int) -> np.ndarray:
    """(N, 2) the unit normals of the regular N-gon, N >= 3."""
    angles = 2 * math.pi * np.arange(sides) / sides
    return np.stack([np.cos(angles), np.sin(angles)], axis=1)


def _operands(node: Formula, t: int, last: int) -> tuple[str, list[tuple[Formula, int]]] | None:
    """``("max" | "min", [(operand, step)])`` for the n-ary max/min nodes, None for the others."""
    if isinstance(node, (Or, And)):
        return ("max" if isinstance(node, Or) else "min"), [(node.left, t), (node.right, t)]
    if isinstance(node, (Eventually, Always)):
        window = window_steps(t, node.a, node.b, last)
        return ("max" if isinstance(node, Eventually) else "min"), [(node.arg, s) for s in window]
    return None


class _Reads(Visitor):
    """The values a node's value at step ``t`` under polarity ``pol`` reads: ``[(child, step, polarity)]``
    (one case per node class, so a node class without one raises instead of reading nothing)."""

    def __init__(self, last: int) -> None:
        self.last = last

    def _none(self, node: Formula, t: int, pol: int) -> list[_Key]:
        return []

    visit_TrueF = visit_FalseF = visit_InRegion = visit_InBox = visit_InCircle = visit_Compare = _none

    def visit_Not(self, node: Not, t: int, pol: int) -> list[_Key]:
        return [(node.arg, t, -pol)]

    def _nary(self, node: Formula, t: int, pol: int) -> list[_Key]:
        _, operands = _operands(node, t, self.last)  # type: ignore[misc]
        return [(child, s, pol) for child, s in operands]

    visit_And = visit_Or = visit_Eventually = visit_Always = _nary

    def visit_Until(self, node: Until, t: int, pol: int) -> list[_Key]:
        window = window_steps(t, 0, node.b, self.last)
        return [(node.left, t1, pol) for t1 in window] + \
            [(node.right, t1, pol) for t1 in window if t1 >= t + node.a]


class Encoder(Visitor):
    """The robustness of a node at step ``t`` under polarity ``pol``, as a MILP value.

    This restates the operator rules of :func:`stl.semantics.apply_operator` rather than
    running them as a backend, because the MILP needs another form of them: a value is
    built only at the steps the root reads (not a whole signal), each with the polarity
    that decides which side of max/min is written, nested max/min nodes are merged, and
    until's inner min over ``[t, t1]`` is one running chain shared by every ``t1``. Driving
    ``apply_operator`` would give a signal at every step and a fresh min per ``t1``: more
    binaries for the same optimum. The windows are the semantics' (:func:`stl.semantics.window_steps`).
    """

    def __init__(self, model: Model, regs: Mapping[str, Region], svars: np.ndarray,
                 circle_sides: int = CIRCLE_SIDES) -> None:
        self.model, self.regs, self.svars = model, regs, svars
        self.last = svars.shape[0] - 1
        self.memo: dict[_Key, Value] = {}
        self.uses: Counter[_Key] = Counter()
        # predicate: (halfspaces or its circle, cap)
        self.terms: dict[Formula, tuple[list[tuple[int, float, float]] | Circle, float]] = {}
        self.normals = circle_normals(circle_sides)
        self.cos = math.cos(math.pi / circle_sides)

    def root(self, phi: Formula) -> Value:
        """The formula's value at step 0 (polarity +1: the objective maximises it)."""
        self._count(phi, 0, 1)
        return self.value(phi, 0, 1)

    # ---- how often each value is read, so that a node read once can be merged into its reader ----
    def _count(self, node: Formula, t: int, pol: int) -> None:
        reads = _Reads(self.last)
        stack = [(node, t, pol)]
        while stack:
            key = stack.pop()
            self.uses[key] += 1
            if self.uses[key] == 1:
                stack.extend(reads.visit(*key))

    def _merged(self, node: Formula, t: int, pol: int, kind: str) -> list[tuple[Value, int]]:
        """Values (with the steps they are read at) whose ``kind`` (max or min) is the node's value:
        its operands' where it is a ``kind`` node (or the negation of the other kind) read only by
        the caller, else itself."""
        if self.uses[(node, t, pol)] == 1:
            ops = _operands(node, t, self.last)
            if ops is not None and ops[0] == kind:
                return [vs for child, s in ops[1] for vs in self._merged(child, s, pol, kind)]
            if isinstance(node, Not) and self.uses[(node.arg, t, -pol)] == 1:
                inner = _operands(node.arg, t, self.last)
                if inner is not None and inner[0] != kind:
                    return [(neg(v), s2) for child, s in inner[1] for v, s2 in self._merged(child, s, -pol, inner[0])]
        return [(self.value(node, t, pol), t)]

    def value(self, node: Formula, t: int, pol: int) -> Value:
        key = (node, t, pol)
        if key not in self.memo:
            self.memo[key] = self.visit(node, t, pol)
        return self.memo[key]

    def visit_TrueF(self, node: TrueF, t: int, pol: int) -> Value:
        return math.inf

    def visit_FalseF(self, node: FalseF, t: int, pol: int) -> Value:
        return -math.inf

    def _predicate(self, node: Formula, t: int, pol: int) -> Value:
        if node not in self.terms:  # the same at every step
            circle = circle_of(node, self.regs)
            if circle is not None:
                self.terms[node] = (circle, float(circle.r))
            else:
                halfs = halfspaces(node, self.regs)
                self.terms[node] = (halfs, pair_cap(halfs))
        shape, cap = self.terms[node]
        if isinstance(shape, Circle):
            terms = self._circle_terms(shape, t, pol)
        else:
            terms = []
            for i, sign, off in shape:
                e = self.model.expr_of(int(self.svars[t, i]))
                lo, hi = sorted((sign * e.lo + off, sign * e.hi + off))
                terms.append(Expr({int(self.svars[t, i]): sign}, off, lo, hi))
        return self.model.capped(self.model.min_of(terms, pol, [t] * len(terms), (node, pol)), cap)

    visit_InRegion = visit_InBox = visit_InCircle = visit_Compare = _predicate

    def _circle_terms(self, circle: Circle, t: int, pol: int) -> list[Expr]:
        """``r - s n_i . (q_t - c)`` for the N normals, ``s`` 1 at even polarity (an over-estimate of
        ``r - |q - c|``), ``1 / cos(pi/N)`` at odd (an under-estimate): the module docstring, Circles."""
        s = 1.0 if pol > 0 else 1.0 / self.cos
        (xi, ex), (yi, ey) = ((int(self.svars[t, i]), self.model.expr_of(int(self.svars[t, i]))) for i in (0, 1))
        terms = []
        for nx, ny in self.normals:
            a, b = -s * float(nx), -s * float(ny)
            const = float(circle.r) + s * (float(nx) * float(circle.cx) + float(ny) * float(circle.cy))
            lo = const + min(a * ex.lo, a * ex.hi) + min(b * ey.lo, b * ey.hi)
            hi = const + max(a * ex.lo, a * ex.hi) + max(b * ey.lo, b * ey.hi)
            terms.append(Expr({xi: a, yi: b}, const, lo, hi))
        return terms

    def visit_Not(self, node: Not, t: int, pol: int) -> Value:
        return neg(self.value(node.arg, t, -pol))

    def _nary(self, node: Formula, t: int, pol: int) -> Value:
        kind, operands = _operands(node, t, self.last)  # type: ignore[misc]
        items = [vs for child, s in operands for vs in self._merged(child, s, pol, kind)]
        values, steps = [v for v, _ in items], [s for _, s in items]
        of = self.model.max_of if kind == "max" else self.model.min_of
        return of(values, pol, steps, (node, pol))  # empty: -+inf

    visit_And = visit_Or = visit_Eventually = visit_Always = _nary

    def visit_Until(self, node: Until, t: int, pol: int) -> Value:
        terms, steps = [], []
        running: Value = math.inf  # min over [t, t1] of left, as a chain
        for t1 in window_steps(t, 0, node.b, self.last):
            running = self.model.min_of([running, self.value(node.left, t1, pol)], pol)
            if t1 >= t + node.a:
                terms.append(self.model.min_of([self.value(node.right, t1, pol), running], pol))
                steps.append(t1)
        return self.model.max_of(terms, pol, steps, (node, pol))


def encode(phi: Formula, regs: Mapping[str, Region], state_lo: np.ndarray, state_hi: np.ndarray,
           encoding: str, circle_sides: int = CIRCLE_SIDES) -> Encoded:
    """Variables for the states (bounds given, shape (T+1, n)) and the formula's robustness (a
    circle's bounded by ``circle_sides``-gons)."""
    model = Model(encoding)
    svars = np.array([[model.var(float(state_lo[t, i]), float(state_hi[t, i])) for i in range(state_lo.shape[1])]
                      for t in range(state_lo.shape[0])], dtype=np.int64)
    return Encoded(model, Encoder(model, regs, svars, circle_sides).root(phi), svars)


def coarsened(model: Model, every: int) -> Model | None:
    """A restriction of an encoded program to a coarser time grid, or None where nothing changes.

    Each window ``max`` (its operands read at several steps, as in ``F``) keeps only the operands
    read at multiples of ``every`` and at its last step; each ``max`` read at one step (a box's
    sides under ``G !in(...)``) makes, at the steps between two multiples of ``every``, the choice
    it makes at the multiple before (the same operand's binaries are equal). Every point of the
    result is a point of ``model`` with the same root value, so a point it finds is one of the
    program's; it may have none that the program has (it is a heuristic's search space, never a
    bound)."""
    if every < 2:
        return None
    zero: list[int] = []
    at: dict[tuple[object, int], dict[int, int]] = {}  # (key, step) -> operand -> binary
    for c in model.choices:
        steps = {s for s in c.steps if s is not None}
        if len(steps) > 1:
            last = max(steps)
            zero.extend(z for z, s in zip(c.binaries, c.steps) if s is not None and s % every and s != last)
        elif len(steps) == 1:
            at[(c.key, steps.pop())] = dict(zip(c.operands, c.binaries))
    rows: list[tuple[dict[int, float], float, bool]] = []
    for (key, s), binaries in at.items():
        base = at.get((key, s - s % every))
        if s % every and base is not None:
            rows.extend(({z: 1.0, base[i]: -1.0}, 0.0, True) for i, z in binaries.items() if i in base)
    if not zero and not rows:
        return None
    return model.restricted(rows, zero)
