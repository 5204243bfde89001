"""Random formulas, trajectories and a naive reference evaluator, shared by the STL tests.

Two generators of the same formula space:

* :func:`random_formula` — a seeded ``numpy.random.Generator`` walk, for large
  deterministic samples (the rtamt comparison runs hundreds of these);
* :func:`formulas` — a hypothesis strategy, for shrinking counter-examples.

Both cover F/G/U with intervals (often running past the end of a T = 16 trace),
``!``, ``&``, ``|``, comparisons ``x[i] op c``, literal boxes, named regions and,
sparingly, ``true``/``false``. ``->`` exists only in text (the parser turns it into
``!a | b``): :func:`alt_text` writes a formula as text with ``->`` for ``!a | b``,
redundant brackets, random whitespace and other spellings of numbers, sharing no code
with :mod:`stl.printer`.

:func:`naive_signal` is the reference: plain loops over ``t`` written straight from
README, Formulas (windows cut at T, empty windows -inf for F/U, +inf for G). It shares no
code with :mod:`stl.semantics` (only the case-per-node dispatch, :class:`stl.syntax.Visitor`).
"""

from __future__ import annotations

import math
from typing import Mapping, Sequence

import numpy as np
from hypothesis import strategies as st

from control.systems import HORIZON as T
from stl.syntax import (
    Always, And, Compare, Eventually, FalseF, Formula, InBox, InRegion, Not, Or, TrueF, Until, Visitor,
)

STATE_DIM = 3
REGION_NAMES = ("A", "B", "C")
#: Largest lower interval bound drawn; nested windows often run past the end of a T = 16 trace.
MAX_BOUND = 10
COMPARE_OPS = (">", ">=", "<", "<=")


# ------------------------------------------------------------ numpy ----


def random_box(rng: np.random.Generator, lo: float = -0.5, hi: float = 5.5) -> tuple[float, float, float, float]:
    x0, y0 = (round(float(v), 3) for v in rng.uniform(lo, hi - 1.0, size=2))
    w, h = (round(float(v), 3) for v in rng.uniform(0.0, 3.0, size=2))
    return (x0, round(x0 + w, 3), y0, round(y0 + h, 3))


def random_regions(rng: np.random.Generator, names: Sequence[str] = REGION_NAMES) -> dict[str, tuple[float, ...]]:
    return {name: random_box(rng) for name in names}


def random_interval(rng: np.random.Generator, max_bound: int = MAX_BOUND) -> tuple[int, int]:
    a = int(rng.integers(0, max_bound + 1))
    # short windows are the common case; sometimes a long one
    width = int(rng.integers(0, 4)) if rng.random() < 0.6 else int(rng.integers(0, max_bound + 1))
    return a, a + width


def random_atom(
    rng: np.random.Generator,
    n_states: int = STATE_DIM,
    names: Sequence[str] = REGION_NAMES,
    p_const: float = 0.05,
) -> Formula:
    u = rng.random()
    if u < p_const:
        return TrueF() if rng.random() < 0.5 else FalseF()
    u = rng.random()
    if u < 0.45:
        c = round(float(rng.uniform(-1.0, 6.0)), 3)
        return Compare(int(rng.integers(0, n_states)), COMPARE_OPS[int(rng.integers(0, 4))], c)
    if u < 0.75 or not names:
        return InBox(*random_box(rng))
    return InRegion(names[int(rng.integers(0, len(names)))])


def random_formula(
    rng: np.random.Generator,
    depth: int = 4,
    n_states: int = STATE_DIM,
    names: Sequence[str] = REGION_NAMES,
    max_bound: int = MAX_BOUND,
    p_const: float = 0.05,
) -> Formula:
    """A random formula at most ``depth + 1`` levels deep (an atom is one level)."""
    if depth <= 0 or rng.random() < 0.2:
        return random_atom(rng, n_states, names, p_const)
    kind = ("not", "and", "or", "F", "G", "U", "U")[int(rng.integers(0, 7))]
    sub = lambda: random_formula(rng, depth - 1, n_states, names, max_bound, p_const)  # noqa: E731
    if kind == "not":
        return Not(sub())
    if kind == "and":
        return And(sub(), sub())
    if kind == "or":
        return Or(sub(), sub())
    a, b = random_interval(rng, max_bound)
    if kind == "F":
        return Eventually(a, b, sub())
    if kind == "G":
        return Always(a, b, sub())
    return Until(a, b, sub(), sub())


def random_trajectories(rng: np.random.Generator, B: int, T: int = T, n: int = STATE_DIM) -> np.ndarray:
    """Random walks in roughly [0, 5]^2 (positions) plus free extra components: (B, T+1, n)."""
    start = rng.uniform(0.5, 4.5, size=(B, 1, n))
    steps = rng.normal(0.0, 0.6, size=(B, T, n))
    return np.concatenate([start, start + np.cumsum(steps, axis=1)], axis=1)


# ------------------------------------------------------- hypothesis ----

_finite_const = st.floats(-2.0, 7.0, allow_nan=False, allow_infinity=False).map(lambda v: round(v, 3))


@st.composite
def boxes(draw) -> tuple[float, float, float, float]:
    x0, y0 = draw(_finite_const), draw(_finite_const)
    w, h = draw(st.floats(0.0, 3.0)), draw(st.floats(0.0, 3.0))
    return (x0, x0 + w, y0, y0 + h)


@st.composite
def intervals(draw, max_bound: int = MAX_BOUND) -> tuple[int, int]:
    a = draw(st.integers(0, max_bound))
    return a, a + draw(st.integers(0, 6))


def atoms(n_states: int = STATE_DIM, names: Sequence[str] = REGION_NAMES, consts: bool = True) -> st.SearchStrategy[Formula]:
    preds = [
        st.builds(Compare, st.integers(0, n_states - 1), st.sampled_from(COMPARE_OPS), _finite_const),
        boxes().map(lambda b: InBox(*b)),
    ]
    if names:
        preds.append(st.sampled_from(list(names)).map(InRegion))
    options = [st.one_of(preds)]
    if consts:
        # one draw in ten is a constant
        options = [st.one_of(preds)] * 9 + [st.sampled_from([TrueF(), FalseF()])]
    return st.one_of(options)


def formulas(
    n_states: int = STATE_DIM,
    names: Sequence[str] = REGION_NAMES,
    consts: bool = True,
    max_leaves: int = 8,
    max_bound: int = MAX_BOUND,
) -> st.SearchStrategy[Formula]:
    def extend(children: st.SearchStrategy[Formula]) -> st.SearchStrategy[Formula]:
        iv = intervals(max_bound)
        return st.one_of(
            children.map(Not),
            st.builds(And, children, children),
            st.builds(Or, children, children),
            st.builds(lambda ab, c: Eventually(ab[0], ab[1], c), iv, children),
            st.builds(lambda ab, c: Always(ab[0], ab[1], c), iv, children),
            st.builds(lambda ab, l, r: Until(ab[0], ab[1], l, r), iv, children, children),
        )

    return st.recursive(atoms(n_states, names, consts), extend, max_leaves=max_leaves)


def regions_strategy(names: Sequence[str] = REGION_NAMES) -> st.SearchStrategy[dict]:
    return st.fixed_dictionaries({n: boxes() for n in names})


def trajectories(length: st.SearchStrategy[int] | None = None, n: int = STATE_DIM) -> st.SearchStrategy[np.ndarray]:
    """(L, n) float64 arrays of moderate finite values; L from ``length`` (default 1..T+1)."""
    length = length if length is not None else st.integers(1, T + 1)
    elem = st.floats(-1.0, 6.0, allow_nan=False, allow_infinity=False, width=64)
    return length.flatmap(lambda L: st.lists(st.lists(elem, min_size=n, max_size=n), min_size=L, max_size=L)).map(
        lambda rows: np.array(rows, dtype=np.float64).reshape(len(rows), n)
    )


# ------------------------------------------------- an independent printer ----


def _alt_number(v: float, rng: np.random.Generator) -> str:
    options = [repr(v), f"{v:.17g}", f"{v:.17e}"]
    if math.copysign(1.0, v) > 0:
        options.append("+" + repr(v))
    if v == int(v) and abs(v) < 1e15:
        options.append(str(int(v)))
    text = options[int(rng.integers(0, len(options)))]
    assert float(text) == v
    return text


class _AltText(Visitor):
    """Text that shares no code with stl.printer: every operand bracketed."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng

    def sp(self) -> str:
        return " " * int(self.rng.integers(0, 3))

    def par(self, node: Formula) -> str:
        inner = self.visit(node)  # before the brackets' spaces (the draws' order)
        return f"({self.sp()}{inner}{self.sp()})"

    def visit_TrueF(self, node: TrueF) -> str:
        return "true"

    def visit_FalseF(self, node: FalseF) -> str:
        return "false"

    def visit_InRegion(self, node: InRegion) -> str:
        sp = self.sp
        return f"in({sp()}{node.name}{sp()})"

    def visit_InBox(self, node: InBox) -> str:
        sp = self.sp
        return "in(" + ",".join(sp() + _alt_number(v, self.rng) + sp() for v in node.box) + ")"

    def visit_Compare(self, node: Compare) -> str:
        sp = self.sp
        return f"x{sp()}[{sp()}{node.index}{sp()}]{sp()}{node.op}{sp()}{_alt_number(node.value, self.rng)}"

    def visit_Not(self, node: Not) -> str:
        return "!" + self.sp() + self.par(node.arg)

    def visit_Eventually(self, node: Eventually | Always) -> str:
        sp = self.sp
        op = "F" if isinstance(node, Eventually) else "G"
        return f"{op}{sp()}[{sp()}{node.a}{sp()},{sp()}{node.b}{sp()}]{sp()}{self.par(node.arg)}"

    visit_Always = visit_Eventually

    def visit_And(self, node: And) -> str:
        return self.par(node.left) + self.sp() + "&" + self.sp() + self.par(node.right)

    def visit_Or(self, node: Or) -> str:
        if isinstance(node.left, Not) and self.rng.random() < 0.5:
            return self.par(node.left.arg) + self.sp() + "->" + self.sp() + self.par(node.right)
        return self.par(node.left) + self.sp() + "|" + self.sp() + self.par(node.right)

    def visit_Until(self, node: Until) -> str:
        sp = self.sp
        return f"{self.par(node.left)}{sp()}U{sp()}[{node.a},{sp()}{node.b}]{sp()}{self.par(node.right)}"


def alt_text(phi: Formula, rng: np.random.Generator) -> str:
    """Text for ``phi`` that shares no code with stl.printer: every operand bracketed."""
    text = _AltText(rng)
    return text.sp() + text.visit(phi) + text.sp()


# -------------------------------------------------- naive reference ----


class _Naive(Visitor):
    """Robustness of a node at step t by plain loops (README, Formulas), memoised per (node, t)."""

    def __init__(self, states: np.ndarray, regions: Mapping[str, Sequence[float]]) -> None:
        self.rows = [[float(v) for v in row] for row in np.asarray(states)]
        self.last = len(self.rows) - 1
        self.regions = regions
        self.memo: dict[tuple[int, int], float] = {}

    def at(self, node: Formula, t: int) -> float:
        key = (id(node), t)
        if key not in self.memo:
            self.memo[key] = self.visit(node, t)
        return self.memo[key]

    def box(self, b: Sequence[float], t: int) -> float:
        x0, x1, y0, y1 = b
        qx, qy = self.rows[t][0], self.rows[t][1]
        return min(qx - x0, x1 - qx, qy - y0, y1 - qy)

    def visit_TrueF(self, node: TrueF, t: int) -> float:
        return math.inf

    def visit_FalseF(self, node: FalseF, t: int) -> float:
        return -math.inf

    def visit_InRegion(self, node: InRegion, t: int) -> float:
        return self.box(self.regions[node.name], t)

    def visit_InBox(self, node: InBox, t: int) -> float:
        return self.box((node.x0, node.x1, node.y0, node.y1), t)

    def visit_Compare(self, node: Compare, t: int) -> float:
        x = self.rows[t][node.index]
        return x - node.value if node.op in (">", ">=") else node.value - x

    def visit_Not(self, node: Not, t: int) -> float:
        return -self.at(node.arg, t)

    def visit_And(self, node: And, t: int) -> float:
        return min(self.at(node.left, t), self.at(node.right, t))

    def visit_Or(self, node: Or, t: int) -> float:
        return max(self.at(node.left, t), self.at(node.right, t))

    def visit_Eventually(self, node: Eventually, t: int) -> float:
        val = -math.inf
        for s in range(t + node.a, min(t + node.b, self.last) + 1):
            val = max(val, self.at(node.arg, s))
        return val

    def visit_Always(self, node: Always, t: int) -> float:
        val = math.inf
        for s in range(t + node.a, min(t + node.b, self.last) + 1):
            val = min(val, self.at(node.arg, s))
        return val

    def visit_Until(self, node: Until, t: int) -> float:
        val = -math.inf
        for t1 in range(t + node.a, min(t + node.b, self.last) + 1):
            term = self.at(node.right, t1)
            for t2 in range(t, t1 + 1):
                term = min(term, self.at(node.left, t2))
            val = max(val, term)
        return val


def naive_signal(phi: Formula, states: np.ndarray, regions: Mapping[str, Sequence[float]] | None = None) -> list[float]:
    """Exact robustness at every t = 0..T of one (T+1, n) trajectory, by plain loops."""
    naive = _Naive(states, regions or {})
    return [naive.at(phi, t) for t in range(naive.last + 1)]


def node_count(phi: Formula) -> int:
    return sum(1 for _ in phi.walk())
