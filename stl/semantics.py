"""STL quantitative semantics, written once and run by every backend.

A backend is an :class:`Ops` instance: exact numpy (:mod:`stl.exact`), smooth
torch (:mod:`stl.smooth_torch`) and smooth CasADi (:mod:`stl.smooth_casadi`).
The operator rules below (:func:`apply_operator`, :func:`predicate_signal`,
:func:`window_recursion`, :func:`until_recursion`) are the only place that says what each STL operator means to a backend (the MILP
relaxation in :mod:`oracle.relaxation` writes them as constraints, step by step, with
the same :func:`window_steps`; it says there why); two drivers apply them:

* :func:`evaluate_tree` walks one formula recursively; a *signal* is whatever the
  backend uses for "robustness at every time step" (numpy/torch ``(B, L)`` for B
  trajectories, CasADi a ``1 x L`` row).
* :func:`compile_plan` + :func:`evaluate_plan` evaluate many *different* formulas
  at once, level by level: nodes of the same kind at the same height are stacked
  as the rows of one ``(R, L)`` array, with per-row interval bounds.

``L = T + 1`` is the number of time steps. All windows are cut at ``T``
(:func:`window_steps`); an empty window gives ``ops.neg_inf`` for F and U and
``ops.pos_inf`` for G.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Mapping, Protocol, Sequence

import numpy as np

from stl.measures import check_depth
from stl.predicates import Halfspace, circle_of, halfspaces, predicate_signal, predicate_terms  # noqa: F401  (re-exported)
from stl.shapes import Circle, Region
from stl.syntax import MAX_DEPTH, Formula, InRegion, node_info

Signal = Any  # backend array, rows x L


class Ops(Protocol):
    """What a backend provides. ``a``/``b`` are ints or per-row integer arrays."""

    neg_inf: float
    pos_inf: float

    def const(self, like: Signal, value: float) -> Signal: ...
    def neg(self, x: Signal) -> Signal: ...
    def max2(self, x: Signal, y: Signal) -> Signal: ...
    def min2(self, x: Signal, y: Signal) -> Signal: ...
    def norm2(self, dx: Signal, dy: Signal) -> Signal:
        """``sqrt(dx^2 + dy^2)`` elementwise (a circle's distance; backends with gradients guard 0)."""
    def window(self, x: Signal, a: Any, b: Any, mode: str) -> Signal:
        """``y[t] = max|min of x[s]`` over :func:`window_steps`; empty -> neg_inf|pos_inf:
        :func:`window_recursion` on this backend, or a faster form of it. ``a == b``: the shift."""
    def keep_rows(self, x: Signal, keep: Any, fill: float) -> Signal:
        """Rows where ``keep`` is false become ``fill`` (``keep`` bool or per-row bools)."""
    def until(self, p: Signal, q: Signal, a: Any, b: Any, length: int) -> Signal:
        """``p U[a,b] q``: :func:`until_recursion` on this backend, or a fused form of it."""


# ------------------------------------------------------------ the rules ----

#: Kinds of node, as the drivers name them.
KINDS = ("true", "false", "box", "circle", "cmp", "not", "and", "or", "F", "G", "U")


def kind_of(node: Formula) -> str:
    """The rule a node follows, from its class's :class:`stl.syntax.NodeInfo`."""
    kind = node_info(node).kind
    if kind not in KINDS:
        raise TypeError(f"no semantic rule for {type(node).__name__} nodes (kind {kind!r})")
    return kind


#: The kinds whose value is a predicate's (:func:`predicate_signal`).
PREDICATE_KINDS = ("box", "circle", "cmp")


def window_steps(t: int, a: int, b: int, last: int) -> range:
    """The window of ``F``/``G``/``U`` at step ``t``: ``s in [t + a, t + b]`` cut at ``last`` (= T)."""
    return range(t + a, min(t + b, last) + 1)


def predicate_kind(node: Formula, regions: Mapping[str, Region]) -> str:
    """:func:`kind_of`, with ``in(NAME)`` of a circle as ``"circle"`` (its rule depends on the region)."""
    kind = kind_of(node)
    if kind == "box" and isinstance(node, InRegion) and isinstance(regions.get(node.name), Circle):
        return "circle"
    return kind


def apply_operator(kind: str, kids: Sequence[Signal], a: Any, b: Any, ops: Ops, length: int) -> Signal:
    """The meaning of each operator, given its operands' signals."""
    if kind == "not":
        return ops.neg(kids[0])
    if kind == "and":
        return ops.min2(kids[0], kids[1])
    if kind == "or":
        return ops.max2(kids[0], kids[1])
    if kind == "F":
        return ops.window(kids[0], a, b, "max")
    if kind == "G":
        return ops.window(kids[0], a, b, "min")
    if kind == "U":
        return ops.until(kids[0], kids[1], a, b, length)
    raise TypeError(f"no rule for operator kind {kind!r}")


def last_offset(b: Any, length: int) -> int:
    """The largest window offset ``k = t1 - t`` that a bound ``b`` (int or per-row array) reaches
    on a signal of ``length`` steps: ``min(max(b), length - 1)``."""
    return min(int(b if isinstance(b, int) else b.max()), length - 1)


def _kept(a: Any, b: Any, k: int) -> Any:
    """Whether offset ``k`` is in ``[a, b]`` (a bool, or per-row bools); ``None`` for no row."""
    keep = (a <= k) & (k <= b)
    return None if keep is False or (isinstance(keep, np.bool_) and not keep) else keep


def window_recursion(x: Signal, a: Any, b: Any, mode: str, ops: Ops, length: int) -> Signal:
    """``F[a,b]`` (``mode`` "max") / ``G[a,b]`` ("min"): max|min over ``k in [a, b]`` of ``x(t + k)``,
    a recursion over ``k`` as :func:`until_recursion` (max, min, log-sum-exp are associative);
    an empty window gives the stand-in (``neg_inf`` | ``pos_inf``). Signals (rows, L)."""
    fill, combine = (ops.neg_inf, ops.max2) if mode == "max" else (ops.pos_inf, ops.min2)
    acc = ops.const(x, fill)
    for k in range(last_offset(b, length) + 1):
        keep = _kept(a, b, k)
        if keep is not None:
            acc = combine(acc, ops.keep_rows(ops.window(x, k, k, mode), keep, fill))
    return acc


def until_recursion(p: Signal, q: Signal, a: Any, b: Any, ops: Ops, length: int) -> Signal:
    """``p U[a,b] q``: max over ``t1 = t + k``, ``k in [a, b]``, of min(q(t1), min over [t, t1] of p).

    A recursion over the offset ``k``, O(b) signal operations: the running prefix
    ``P_k(t) = min(P_{k-1}(t), p(t + k))``, ``P_0 = p``, and ``R(t) = max over k in [a, b]
    of min(q(t + k), P_k(t))``. ``ops.window(x, k, k, mode)`` is ``x(t + k)``, the stand-in past
    ``T``: a window is cut at ``T`` and an empty one gives ``neg_inf``. Signals (rows, L).
    """
    prefix = p
    acc = ops.const(q, ops.neg_inf)
    for k in range(last_offset(b, length) + 1):
        if k:
            prefix = ops.min2(prefix, ops.window(p, k, k, "min"))
        keep = _kept(a, b, k)
        if keep is None:
            continue
        term = ops.min2(ops.window(q, k, k, "max"), prefix)
        acc = ops.max2(acc, ops.keep_rows(term, keep, ops.neg_inf))
    return acc


def _interval(node: Formula) -> tuple[int, int]:
    if node_info(node).temporal:
        return node.a, node.b  # type: ignore[attr-defined]
    return 0, 0


# ------------------------------------------------- recursive driver ----


class TreeBackend(Ops, Protocol):
    def length(self, states: Any) -> int: ...
    def component(self, states: Any, index: int) -> Signal:
        """State component ``index`` over time, as a signal."""


def evaluate_tree(phi: Formula, states: Any, ops: TreeBackend, regions: Mapping[str, Region],
                  predicate: Callable[[list[Halfspace], Any], Signal] | None = None) -> Signal:
    """Robustness signal of one formula at every time step. ``predicate``: a predicate's signal
    from its affine terms and radius (:func:`predicate_terms`), where a backend reads no states
    (:mod:`stl.ceiling`); by default :func:`predicate_signal` of the terms on ``states``."""
    check_depth(phi)
    length = ops.length(states)

    def rec(node: Formula) -> Signal:
        kind = kind_of(node)
        if kind in PREDICATE_KINDS:
            halfs, radius = predicate_terms(node, regions)
            if predicate is not None:
                return predicate(halfs, radius)
            terms = [sign * ops.component(states, i) + off for i, sign, off in halfs]
            return predicate_signal(terms, ops, radius)
        if kind == "true":
            return ops.const(ops.component(states, 0), ops.pos_inf)
        if kind == "false":
            return ops.const(ops.component(states, 0), ops.neg_inf)
        a, b = _interval(node)
        return apply_operator(kind, [rec(c) for c in node.children], a, b, ops, length)

    return rec(phi)


# --------------------------------------------- level-batched driver ----


@dataclass(frozen=True)
class Group:
    """Nodes of one kind at one height; node ids ``start .. start + rows - 1``."""

    kind: str
    start: int
    children: np.ndarray  # (R, arity) int64 node ids
    a: np.ndarray  # (R,) int64
    b: np.ndarray  # (R,) int64
    traj: np.ndarray  # (R,) int64 formula (= trajectory) index, for predicates
    hs_index: np.ndarray  # (R, K) int64, predicates only
    hs_sign: np.ndarray  # (R, K) float64
    hs_offset: np.ndarray  # (R, K) float64
    radius: np.ndarray  # (R,) float64, circles only (else (0,)): the value is radius - |terms|

    @property
    def rows(self) -> int:
        return len(self.a)


@dataclass(frozen=True)
class Plan:
    """Index arrays that evaluate ``m`` formulas, formula j on trajectory j."""

    groups: tuple[Group, ...]
    roots: np.ndarray  # (m,) node ids
    max_index: int  # largest state component read; -1 if none


def _preorder(phi: Formula, base: int) -> tuple[list[Formula], list[list[int]], list[int]]:
    """One formula's nodes in pre-order (each occurrence of a subformula its own node), each node's
    children as flat ids (``base`` + pre-order index) and each node's height, iteratively."""
    nodes: list[Formula] = []
    kids_of: list[list[int]] = []
    work: list[tuple[Formula, int]] = [(phi, -1)]
    while work:
        node, parent = work.pop()
        my = len(nodes)
        nodes.append(node)
        kids_of.append([])
        if parent >= 0:
            kids_of[parent].append(base + my)
        children = node.children
        if children:
            work.extend((c, my) for c in reversed(children))
    heights = [0] * len(nodes)
    for my in range(len(nodes) - 1, -1, -1):  # children come after their parent
        kids = kids_of[my]
        if kids:
            heights[my] = 1 + max(heights[k - base] for k in kids)
    if heights[0] + 1 > MAX_DEPTH:
        check_depth(phi)  # its error
    return nodes, kids_of, heights


def _group(kind: str, start: int, nodes: list[Formula], children: list[list[int]], formula: list[int],
           region_list: Sequence[Mapping[str, Region]]) -> "Group":
    """The :class:`Group` of one (height, kind): its nodes, their children's global ids and formulas."""
    info = node_info(nodes[0])  # one kind, one arity
    arity, rows = info.arity, len(nodes)
    kids = np.array(children, dtype=np.int64).reshape(rows, arity)
    if info.temporal:
        ab = np.array([(n.a, n.b) for n in nodes], dtype=np.int64)  # type: ignore[attr-defined]
    else:
        ab = np.zeros((rows, 2), dtype=np.int64)
    traj = np.array(formula, dtype=np.int64)
    radius = np.zeros(0, dtype=np.float64)
    if kind in PREDICATE_KINDS:
        both = [predicate_terms(n, region_list[f]) for n, f in zip(nodes, formula)]
        hs = [h for h, _ in both]
        if kind == "circle":
            radius = np.array([r for _, r in both], dtype=np.float64)
        hs_index = np.array([[h[0] for h in row] for row in hs], dtype=np.int64)
        hs_sign = np.array([[h[1] for h in row] for row in hs], dtype=np.float64)
        hs_offset = np.array([[h[2] for h in row] for row in hs], dtype=np.float64)
    else:
        hs_index = np.zeros((rows, 0), dtype=np.int64)
        hs_sign = hs_offset = np.zeros((rows, 0), dtype=np.float64)
    return Group(kind, start, kids, ab[:, 0], ab[:, 1], traj, hs_index, hs_sign, hs_offset, radius)


def compile_plan(formulas: Sequence[Formula],
                 regions: Sequence[Mapping[str, Region]] | Mapping[str, Region] | None) -> Plan:
    """Lay out the nodes of many formulas by (height, kind) for :func:`evaluate_plan`.

    ``regions`` is one map shared by all formulas, or one map per formula.
    """
    if isinstance(regions, Mapping) or regions is None:
        region_list: Sequence[Mapping[str, Region]] = [regions or {}] * len(formulas)
    else:
        region_list = regions
        if len(region_list) != len(formulas):
            raise ValueError(f"{len(formulas)} formulas but {len(region_list)} region maps")
    # (height, kind) -> [flat node ids] in formula order, pre-order within each; a flat id is the
    # formula's first flat id plus the node's pre-order index, so (formula, node) pairs need no dict
    buckets: dict[tuple[int, str], list[int]] = {}
    flat_nodes: list[Formula] = []
    flat_formula: list[int] = []
    flat_kids: list[tuple[int, ...]] = []
    roots_flat: list[int] = []
    kinds: dict[type, str] = {}  # node class -> kind_of, looked up once per class
    for f, phi in enumerate(formulas):
        base = len(flat_nodes)
        roots_flat.append(base)
        nodes, kids_of, heights = _preorder(phi, base)
        for my, node in enumerate(nodes):
            kind = kinds.get(type(node))
            if kind is None:
                kind = kinds[type(node)] = kind_of(node)
            if kind == "box":  # in(NAME) of a circle follows the circle's rule
                kind = predicate_kind(node, region_list[f])
            buckets.setdefault((heights[my], kind), []).append(base + my)
        flat_nodes.extend(nodes)
        flat_formula.extend([f] * len(nodes))
        flat_kids.extend(tuple(k) for k in kids_of)
    # assign global ids group by group; children always have smaller heights
    global_id = [0] * len(flat_nodes)
    groups: list[Group] = []
    next_id = 0
    max_index = -1
    for (height, kind) in sorted(buckets, key=lambda hk: (hk[0], KINDS.index(hk[1]))):
        entries = buckets[(height, kind)]
        start = next_id
        for i in entries:
            global_id[i] = next_id
            next_id += 1
        group = _group(kind, start, [flat_nodes[i] for i in entries], [[global_id[k] for k in flat_kids[i]] for i in entries],
                       [flat_formula[i] for i in entries], region_list)
        if group.hs_index.size:
            max_index = max(max_index, int(group.hs_index.max()))
        groups.append(group)
    roots = np.array([global_id[r] for r in roots_flat], dtype=np.int64)
    return Plan(tuple(groups), roots, max_index)


class PlanBackend(Ops, Protocol):
    def index(self, arr: np.ndarray, like: Any) -> Any:
        """Convert an index / bound array to the backend (device of ``like``)."""
    def values(self, arr: np.ndarray, like: Any) -> Any:
        """Convert a float array to the backend (dtype and device of ``like``)."""
    def take(self, x: Any, idx: Any) -> Any: ...
    def cat(self, xs: Sequence[Any]) -> Any: ...
    def gather_components(self, states: Any, traj: Any, index: Any) -> Any:
        """``states[traj[:, None], :, index]``: (R, K, L)."""


def evaluate_plan(plan: Plan, states: Any, ops: PlanBackend) -> Signal:
    """Robustness signals of all roots: states (m, L, n) -> (m, L)."""
    length = states.shape[1]
    table = None
    for g in plan.groups:
        if g.kind in PREDICATE_KINDS:
            comps = ops.gather_components(states, ops.index(g.traj, states), ops.index(g.hs_index, states))
            sign = ops.values(g.hs_sign, states)
            off = ops.values(g.hs_offset, states)
            terms = [sign[:, k, None] * comps[:, k, :] + off[:, k, None] for k in range(g.hs_index.shape[1])]
            out = predicate_signal(terms, ops, ops.values(g.radius, states)[:, None] if g.kind == "circle" else None)
        elif g.kind in ("true", "false"):
            like = states[ops.index(g.traj, states), :, 0]
            out = ops.const(like, ops.pos_inf if g.kind == "true" else ops.neg_inf)
        else:
            assert table is not None
            kids = [ops.take(table, ops.index(g.children[:, j], states)) for j in range(g.children.shape[1])]
            out = apply_operator(g.kind, kids, ops.index(g.a, states), ops.index(g.b, states), ops, length)
        table = ops.cat([table, out]) if table is not None else out
    assert table is not None
    return ops.take(table, ops.index(plan.roots, states))


def repeat_plan(plan: Plan, k: int) -> Plan:
    """The plan evaluating each formula on ``k`` trajectories: formula j on rows j*k .. j*k + k-1.

    For m formulas, states (m * k, L, n) -> (m * k, L); the same as compiling every formula
    ``k`` times in a row, without compiling again.
    """
    if not isinstance(k, int) or k < 1:
        raise ValueError(f"repeat count must be a positive integer, got {k!r}")
    if k == 1:
        return plan
    r = np.arange(k, dtype=np.int64)
    starts = np.array([g.start for g in plan.groups] + [1 << 62], dtype=np.int64)

    def new_id(ids: np.ndarray) -> np.ndarray:
        """Old node ids (...) -> new ids (..., k): group start * k + offset in group * k + replica."""
        gi = np.searchsorted(starts, ids, side="right") - 1
        return (starts[gi] * k + (ids - starts[gi]) * k)[..., None] + r

    groups = []
    for g in plan.groups:
        rep = lambda a: np.repeat(a, k, axis=0)  # noqa: E731 - rows (row, replica), replica fastest
        children = new_id(g.children).transpose(0, 2, 1).reshape(-1, g.children.shape[1]) if g.children.size \
            else np.zeros((g.rows * k, g.children.shape[1]), dtype=np.int64)
        groups.append(Group(g.kind, g.start * k, children, rep(g.a), rep(g.b),
                            (g.traj[:, None] * k + r).reshape(-1), rep(g.hs_index), rep(g.hs_sign),
                            rep(g.hs_offset), rep(g.radius)))
    return Plan(tuple(groups), new_id(plan.roots).reshape(-1), plan.max_index)
