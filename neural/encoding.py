"""What the neural encoders read: formulas as token sequences, trees and graphs (numpy only).

Every element gets the paper's Table I vector of 14 numbers::

    0..7   one-hot over  !  &  |  F  G  U  (  )
    8, 9   interval [tau, tau'] / time_scale
    10..13 box [a, b, c, d] (x0, x1, y0, y1) / space_scale   for  x_t in [a,b] x [c,d]

Scaling (:class:`EncodingConfig`): times are divided by T = 16 (``control.systems.HORIZON``)
and coordinates by the workspace size 5, so every entry lies in [0, 1] for the paper's
specifications; use scales of 1.0 for the raw numbers of Table I. Predicates other than
boxes (``x[i] > c``, ``true``, ``false``) are outside the paper's vocabulary and raise
ValueError. A circle (``in(NAME)`` of a circle region, ``in_circle(cx, cy, r)``) is encoded as its
bounding box ``[cx - r, cx + r, cy - r, cy + r]`` in the same four columns: a checkpoint's feature
width stays 14 and a box encodes exactly as before, but a circle and its bounding box look alike
to a network (a limitation: telling them apart needs a new column, and new checkpoints).

Three views, each batched into a frozen dataclass of numpy arrays:

* sequence (:func:`encode_sequences`): the tokens of the canonical text (``stl.printer``),
  brackets included, with each interval its own token after ``F``/``G``/``U``;
* tree (:func:`encode_trees`): one node per operator and predicate, the interval in its
  temporal operator's vector, levels for a bottom-up Tree-LSTM;
* graph (:func:`encode_graphs`): operator, interval and predicate nodes, edges from each
  child into its operator.

Relation types shared by trees and graphs: :data:`REL_PLAIN` (0), :data:`REL_INTERVAL`
(1, interval -> temporal operator, graphs only), :data:`REL_UNTIL_LEFT` (2),
:data:`REL_UNTIL_RIGHT` (3). Nodes are numbered in pre-order (a formula's root first,
left before right), so ``root == offsets``.
"""

from __future__ import annotations

import itertools
from collections import abc
from dataclasses import dataclass
from typing import Mapping, Sequence, Union

import numpy as np

from control.systems import HORIZON
from neural.batches import GraphBatch, TreeBatch
from specs.spec import Spec
from stl.parser import parse
from stl.regions import check_regions
from stl.shapes import Circle
from stl.syntax import Box, Compare, FalseF, Formula, InBox, InCircle, InRegion, TrueF, Visitor, node_info

VECTOR_DIM = 14
COL_NOT, COL_AND, COL_OR, COL_F, COL_G, COL_U, COL_LPAREN, COL_RPAREN = range(8)
COL_TAU, COL_TAU_END = 8, 9
COL_BOX = slice(10, 14)

#: Sequence token codes: 0..7 as the one-hot columns, then interval and predicate.
TOK_NOT, TOK_AND, TOK_OR, TOK_F, TOK_G, TOK_U, TOK_LPAREN, TOK_RPAREN = range(8)
TOK_INTERVAL, TOK_PREDICATE, TOK_PAD = 8, 9, -1
TOKEN_TEXT = ("!", "&", "|", "F", "G", "U", "(", ")")

REL_PLAIN, REL_INTERVAL, REL_UNTIL_LEFT, REL_UNTIL_RIGHT = 0, 1, 2, 3
NUM_RELATIONS = 4

#: Node kinds of trees and graphs: the operator's one-hot column, or these.
NODE_INTERVAL, NODE_PREDICATE = TOK_INTERVAL, TOK_PREDICATE

Item = Union[Spec, Formula, str]
RegionsArg = Union[Mapping[str, Sequence[float]], Sequence[Mapping[str, Sequence[float]]], None]


@dataclass(frozen=True)
class EncodingConfig:
    """Scaling of the Table I vectors."""

    time_scale: float = float(HORIZON)
    """Interval bounds are divided by this (the horizon T)."""
    space_scale: float = 5.0
    """Box coordinates are divided by this (the workspace side)."""

    def __post_init__(self) -> None:
        if not (self.time_scale > 0 and self.space_scale > 0):
            raise ValueError(f"scales must be positive, got {self.time_scale}, {self.space_scale}")


DEFAULT_CONFIG = EncodingConfig()
_FLOAT32_MAX = float(np.finfo(np.float32).max)


# ---------------------------------------------------------------- input ----


def _resolve(items: Item | Sequence[Item], regions: RegionsArg) -> list[tuple[Formula, Mapping[str, Box]]]:
    """Pairs (formula, regions). A Spec brings its own regions; ``regions`` is
    one map for every bare formula, or one map per item."""
    if isinstance(items, (Spec, Formula, str)):
        items = [items]
    items = list(items)
    if regions is None or isinstance(regions, abc.Mapping):
        shared = check_regions(regions)  # type: ignore[arg-type]
        per_item: list[Mapping[str, Box]] = [shared] * len(items)
    else:
        regions = list(regions)
        if len(regions) != len(items):
            raise ValueError(f"got {len(regions)} regions maps for {len(items)} formulas")
        per_item = [check_regions(r) for r in regions]
    out: list[tuple[Formula, Mapping[str, Box]]] = []
    for item, regs in zip(items, per_item):
        if isinstance(item, Spec):
            out.append((item.formula, item.regions_dict))
        elif isinstance(item, Formula):
            out.append((item, regs))
        elif isinstance(item, str):
            out.append((parse(item), regs))
        else:
            raise ValueError(f"cannot encode a {type(item).__name__}; expected a Spec, Formula or text")
    return out  # every walk below is iterative, so any depth is fine


class _BoxOf(Visitor):
    """A predicate's Table I box (a circle's: its bounding box)."""

    def visit_InRegion(self, phi: InRegion, regions: Mapping[str, Box | Circle]) -> Box:
        box = regions.get(phi.name)
        if box is None:
            raise ValueError(f"region {phi.name!r} is not in the regions map (known: {sorted(regions)})")
        return box.bounding_box if isinstance(box, Circle) else box

    def visit_InBox(self, phi: InBox, regions: Mapping[str, Box | Circle]) -> Box:
        return phi.box

    def visit_InCircle(self, phi: InCircle, regions: Mapping[str, Box | Circle]) -> Box:
        return phi.circle.bounding_box

    def visit_Compare(self, phi: Compare | TrueF | FalseF, regions: Mapping[str, Box]) -> Box:
        raise ValueError(f"predicate {phi} is outside the paper's vocabulary (Table I): only regions "
                         f"in(NAME), in(x0, x1, y0, y1) and in_circle(cx, cy, r) can be encoded")

    visit_TrueF = visit_FalseF = visit_Compare


_BOX_OF = _BoxOf()
#: Table I's operator columns, by the operator's symbol (:attr:`stl.syntax.NodeInfo.symbol`).
_TOKEN_OF_SYMBOL = {text: code for code, text in enumerate(TOKEN_TEXT) if code < TOK_LPAREN}
#: Relations from an operator to its operands, by kind; every other operator's are REL_PLAIN.
_OPERAND_RELATIONS = {"U": (REL_UNTIL_LEFT, REL_UNTIL_RIGHT)}
_ZERO2 = (0.0, 0.0)
_ZERO4 = (0.0, 0.0, 0.0, 0.0)
_ZERO6 = _ZERO2 + _ZERO4


def _operator_token(phi: Formula) -> int:
    symbol = node_info(phi).symbol
    if symbol not in _TOKEN_OF_SYMBOL:
        raise TypeError(f"no Table I token for {type(phi).__name__} nodes (symbol {symbol!r})")
    return _TOKEN_OF_SYMBOL[symbol]


SMALL_FEATURES = 32


#: The one-hot part of a Table I row by its column (-1: none).
_ONE_HOT = {c: tuple(1.0 if j == c else 0.0 for j in range(COL_TAU)) for c in range(-1, COL_TAU)}


def _features_small(onehot: list[int], iv: list, box: list, cfg: EncodingConfig) -> np.ndarray:
    """:func:`_features` row by row in Python: the same float64 divisions, then one cast to float32."""
    ts, ss, top = cfg.time_scale, cfg.space_scale, _FLOAT32_MAX
    flat: list[float] = []
    for col, (a, b), (x0, x1, y0, y1) in zip(onehot, iv, box):
        sx0, sx1, sy0, sy1 = x0 / ss, x1 / ss, y0 / ss, y1 / ss
        if not (-top <= sx0 <= top and -top <= sx1 <= top and -top <= sy0 <= top and -top <= sy1 <= top):
            return _features_numpy(onehot, iv, box, cfg)  # its error message (NaN fails here too)
        flat += _ONE_HOT[col]
        flat += (a / ts, b / ts, sx0, sx1, sy0, sy1)
    return np.array(flat, dtype=np.float32).reshape(len(onehot), VECTOR_DIM)


def _features(onehot: list[int], iv: list, box: list, cfg: EncodingConfig) -> np.ndarray:
    """(n, 14) float32 from one-hot columns (-1: none), intervals (n, 2) and boxes (n, 4)."""
    if len(onehot) <= SMALL_FEATURES:
        return _features_small(onehot, iv, box, cfg)
    return _features_numpy(onehot, iv, box, cfg)


def _features_numpy(onehot: list[int], iv: list, box: list, cfg: EncodingConfig) -> np.ndarray:
    n = len(onehot)
    feats = np.zeros((n, VECTOR_DIM), dtype=np.float32)
    if n == 0:
        return feats
    oh = np.asarray(onehot, dtype=np.int64)
    rows = np.flatnonzero(oh >= 0)
    feats[rows, oh[rows]] = 1.0
    # np.fromiter over the flattened tuples: half the time of np.asarray on a list of tuples
    scaled = np.fromiter(itertools.chain.from_iterable(box), np.float64, 4 * n).reshape(n, 4) / cfg.space_scale
    limit = _FLOAT32_MAX
    if not np.all(np.abs(scaled) <= limit):  # would overflow the float32 features to inf, then NaN
        worst = float(np.abs(scaled).max()) * cfg.space_scale
        raise ValueError(f"a box coordinate of magnitude {worst:.3g} is too large to encode "
                         f"(at most {limit * cfg.space_scale:.3g})")
    feats[:, COL_TAU:COL_TAU_END + 1] = (np.fromiter(itertools.chain.from_iterable(iv), np.float64, 2 * n)
                                         .reshape(n, 2) / cfg.time_scale)
    feats[:, COL_BOX] = scaled
    return feats


def _padded_layout(sizes: np.ndarray, offsets: np.ndarray, batch: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    if sizes.size == 1:  # one formula (batch 1 at inference): its nodes in order, nothing padded
        return np.arange(batch.size, dtype=np.int64)[None], np.ones((1, batch.size), dtype=bool)
    n_max = int(sizes.max()) if sizes.size else 0
    index = np.zeros((sizes.size, n_max), dtype=np.int64)
    mask = np.zeros((sizes.size, n_max), dtype=bool)
    nodes = np.arange(batch.size, dtype=np.int64)
    pos = nodes - offsets[batch]
    index[batch, pos] = nodes
    mask[batch, pos] = True
    return index, mask


# ---------------------------------------------------------- trees, graphs ----


#: Per node class, what :func:`_nodes` writes for it: ``(arity, token, temporal, relations)`` for an
#: operator, ``(0, box getter, False, ())`` for a predicate (the getter None: :data:`_BOX_OF` raises).
_PLANS: dict[type, tuple] = {}


def _plan(node: Formula) -> tuple:
    info = node_info(node)
    if info.arity:
        plan = (info.arity, _operator_token(node), info.temporal,
                _OPERAND_RELATIONS.get(info.kind, (REL_PLAIN,) * info.arity))
    else:
        plan = (0, getattr(_BOX_OF, "visit_" + type(node).__name__, None), False, ())
    _PLANS[type(node)] = plan  # only a node class that encodes is remembered (the others raise above)
    return plan


def _nodes(pairs: list[tuple[Formula, Mapping[str, Box]]], interval_nodes: bool):
    """Pre-order nodes of every formula: (kinds, onehot, iv, box, child, parent, rel, sizes)."""
    kinds: list[int] = []
    iv: list = []
    box: list = []
    child: list[int] = []
    parent: list[int] = []
    rel: list[int] = []
    sizes = np.zeros(len(pairs), dtype=np.int64)
    plans = _PLANS
    for b, (phi, regs) in enumerate(pairs):
        start = len(kinds)
        stack: list[tuple[Formula, int, int]] = [(phi, -1, REL_PLAIN)]
        while stack:
            node, par, r = stack.pop()
            idx = len(kinds)
            if par >= 0:
                child.append(idx)
                parent.append(par)
                rel.append(r)
            arity, token, temporal, rels = plans.get(type(node)) or _plan(node)
            if arity:
                kinds.append(token)
                box.append(_ZERO4)
                if temporal and interval_nodes:
                    iv.append(_ZERO2)
                    child.append(idx + 1)
                    parent.append(idx)
                    rel.append(REL_INTERVAL)
                    kinds.append(NODE_INTERVAL)
                    iv.append((node.a, node.b))  # type: ignore[attr-defined]
                    box.append(_ZERO4)
                else:
                    iv.append((node.a, node.b) if temporal else _ZERO2)  # type: ignore[attr-defined]
                children = node.children
                for j in range(arity - 1, -1, -1):
                    stack.append((children[j], idx, rels[j]))
            else:
                box.append(token(node, regs) if token is not None else _BOX_OF.visit(node, regs))
                kinds.append(NODE_PREDICATE)
                iv.append(_ZERO2)
        sizes[b] = len(kinds) - start
    onehot = [k if k < 8 else -1 for k in kinds]
    return kinds, onehot, iv, box, child, parent, rel, sizes


def _tree_single(phi: Formula, regs: Mapping[str, Box], config: EncodingConfig):
    """:func:`_common`'s arrays for one tree (batch 1 at inference, where the Python and numpy
    calls are the cost): :func:`_nodes`' walk writing :func:`_features`' rows as it goes, and every
    integer array a slice of one buffer (the edges' children are 1..n-1: pre-order). The same arrays
    as :func:`_common_batch`'s (``tests/neural/test_encoding.py``), in about 14 against 27 us for 8 nodes."""
    ts, ss, top = config.time_scale, config.space_scale, _FLOAT32_MAX
    kinds: list[int] = []
    parent: list[int] = []
    rel: list[int] = []
    flat: list[float] = []
    plans = _PLANS
    stack: list[tuple[Formula, int, int]] = [(phi, -1, REL_PLAIN)]
    pop, push = stack.pop, stack.append
    while stack:
        node, par, r = pop()
        idx = len(kinds)
        if par >= 0:
            parent.append(par)
            rel.append(r)
        arity, token, temporal, rels = plans.get(type(node)) or _plan(node)
        if arity:
            kinds.append(token)
            flat += _ONE_HOT[token]
            flat += (node.a / ts, node.b / ts, 0.0, 0.0, 0.0, 0.0) if temporal else _ZERO6  # type: ignore[attr-defined]
            children = node.children
            for j in range(arity - 1, -1, -1):
                push((children[j], idx, rels[j]))
        else:
            x0, x1, y0, y1 = token(node, regs) if token is not None else _BOX_OF.visit(node, regs)
            sx0, sx1, sy0, sy1 = x0 / ss, x1 / ss, y0 / ss, y1 / ss
            if not (-top <= sx0 <= top and -top <= sx1 <= top and -top <= sy0 <= top and -top <= sy1 <= top):
                _features_numpy([-1], [_ZERO2], [(x0, x1, y0, y1)], config)  # raises its error (NaN too)
            kinds.append(NODE_PREDICATE)
            flat += _ONE_HOT[-1]
            flat += (0.0, 0.0, sx0, sx1, sy0, sy1)
    n, e = len(kinds), len(parent)
    # np.fromiter with the count: ~0.5 us less than np.array for 8 rows, the same float32 casts
    features = np.fromiter(flat, np.float32, n * VECTOR_DIM).reshape(n, VECTOR_DIM)
    ints = [*kinds, *range(1, n), *parent, *rel, *[0] * (n + 1), n, *range(n)]  # kinds, child, parent, relation |
    buf = np.fromiter(ints, np.int64, len(ints))  # batch, offsets, sizes, node_index
    mask = np.empty((1, n), dtype=bool)
    mask.fill(True)  # (np.ones: ~0.7 us more)
    c, p, r, z = n + e, n + 2 * e, n + 3 * e, 2 * n + 3 * e
    return (features, buf[:n], buf[n:c], buf[c:p], buf[p:r], buf[r:z], buf[z:z + 1], buf[z + 1:z + 2],
            buf[z + 2:].reshape(1, n), mask)


def _common(pairs, interval_nodes: bool, config: EncodingConfig):
    """(features, kinds, child, parent, relation, batch, offsets, sizes, node_index, node_mask)."""
    if len(pairs) == 1 and not interval_nodes:
        return _tree_single(*pairs[0], config)
    return _common_batch(pairs, interval_nodes, config)


def _common_batch(pairs, interval_nodes: bool, config: EncodingConfig):
    kinds, onehot, iv, box, child, parent, rel, sizes = _nodes(pairs, interval_nodes)
    features = _features(onehot, iv, box, config)
    if sizes.size == 1:
        offsets, batch = np.zeros(1, dtype=np.int64), np.zeros(int(sizes[0]), dtype=np.int64)
    else:
        offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64) if sizes.size else sizes
        batch = np.repeat(np.arange(sizes.size, dtype=np.int64), sizes)
    node_index, node_mask = _padded_layout(sizes, offsets, batch)
    return (features, np.asarray(kinds, dtype=np.int64), np.asarray(child, dtype=np.int64),
            np.asarray(parent, dtype=np.int64), np.asarray(rel, dtype=np.int64), batch, offsets, sizes,
            node_index, node_mask)


def encode_trees(items: Item | Sequence[Item], regions: RegionsArg = None,
                 config: EncodingConfig = DEFAULT_CONFIG) -> TreeBatch:
    """Formula trees (intervals inside their operators' vectors): see :class:`TreeBatch`."""
    pairs = _resolve(items, regions)
    (features, kinds, child, parent, rel, batch, offsets, sizes,
     node_index, node_mask) = _common(pairs, False, config)
    return TreeBatch(features, kinds, child, parent, rel, batch, offsets.copy(), offsets, sizes, node_index, node_mask)


def encode_graphs(items: Item | Sequence[Item], regions: RegionsArg = None,
                  config: EncodingConfig = DEFAULT_CONFIG) -> GraphBatch:
    """Formula graphs (intervals as their own nodes): see :class:`GraphBatch`."""
    pairs = _resolve(items, regions)
    (features, kinds, child, parent, rel, batch, offsets, sizes,
     node_index, node_mask) = _common(pairs, True, config)
    edge_index = np.stack([child, parent]) if child.size else np.zeros((2, 0), dtype=np.int64)
    return GraphBatch(features, kinds, edge_index, rel, batch, offsets.copy(), offsets, sizes,
                      node_index, node_mask)
