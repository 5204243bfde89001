"""What the encoders read: batches of encoded formulas (token sequences, trees by level, graphs),
as :mod:`neural.encoding` builds them (its module docstring describes the features)."""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SequenceBatch:
    """Padded token sequences.

    Shapes: ``features`` (B, N_max, 14) float32; ``lengths`` (B,) int64; ``mask``
    (B, N_max) bool, True on real tokens; ``kinds`` (B, N_max) int64 token codes
    (``TOK_*``), ``TOK_PAD`` on padding. Padding rows are zero.
    """

    features: np.ndarray
    lengths: np.ndarray
    mask: np.ndarray
    kinds: np.ndarray

    @property
    def batch_size(self) -> int:
        return int(self.lengths.shape[0])


@dataclass(frozen=True)
class TreeBatch:
    """Formula trees flattened over the batch (N nodes, E = N - B edges).

    Shapes: ``features`` (N, 14) float32; ``kinds`` (N,) int64 (one-hot column or
    ``NODE_PREDICATE``); ``child``, ``parent``, ``relation`` (E,) int64; ``batch`` (N,)
    formula index; ``height`` (N,) (leaves 0, a node one above its highest child);
    ``levels[h]`` node indices of height h (leaves first) and ``level_edges[h]`` the edge
    indices whose parent has height h, so a Tree-LSTM can run level by level over the
    whole batch; ``root`` and ``offsets`` (B,) (equal: pre-order); ``sizes`` (B,);
    ``node_index`` (B, N_max) int64, a formula's nodes in order, padded with 0 where
    ``node_mask`` (B, N_max) is False. ``height``, ``levels`` and ``level_edges`` are worked out
    on first use (a rollout node by node in reverse pre-order needs none of them).
    """

    features: np.ndarray
    kinds: np.ndarray
    child: np.ndarray
    parent: np.ndarray
    relation: np.ndarray
    batch: np.ndarray
    root: np.ndarray
    offsets: np.ndarray
    sizes: np.ndarray
    node_index: np.ndarray
    node_mask: np.ndarray

    @property
    def batch_size(self) -> int:
        return int(self.root.shape[0])

    @functools.cached_property
    def height(self) -> np.ndarray:
        # Pre-order puts every child after its parent, so one reverse sweep over the edges
        # (sorted by child, i.e. edge order) settles heights bottom-up.
        h = [0] * self.features.shape[0]
        for c, p in zip(reversed(self.child.tolist()), reversed(self.parent.tolist())):
            if h[c] + 1 > h[p]:
                h[p] = h[c] + 1
        return np.asarray(h, dtype=np.int64)

    @functools.cached_property
    def levels(self) -> tuple[np.ndarray, ...]:
        return _groups(self.height, self._n_levels)

    @functools.cached_property
    def level_edges(self) -> tuple[np.ndarray, ...]:
        return _groups(self.height[self.parent] if self.parent.size else self.parent, self._n_levels)

    @functools.cached_property
    def level_order(self) -> LevelLayout:
        """The nodes renumbered height by height so that each height's children are a few
        contiguous runs of the lower heights' rows (:class:`LevelLayout`; the hoisted
        Tree-LSTM's layout). Within a height, nodes are sorted by their parent's height and then
        by their edge's rank among that parent height's edges, which are sorted by child height;
        so the children of height h's edges at height j are one run, in edge order. Roots last."""
        n = self.features.shape[0]
        key_height = np.full(n, self._n_levels, dtype=np.int64)
        key_rank = np.arange(n, dtype=np.int64)
        edges = []
        for h, e in enumerate(self.level_edges):
            e = e[np.argsort(self.height[self.child[e]], kind="stable")]
            edges.append(e)
            key_height[self.child[e]] = h
            key_rank[self.child[e]] = np.arange(e.size)
        per_height = [nodes[np.lexsort((key_rank[nodes], key_height[nodes]))] for nodes in self.levels]
        order = np.concatenate(per_height) if per_height else np.zeros(0, dtype=np.int64)
        position, local = np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64)
        position[order] = np.arange(n)
        for nodes in per_height:
            local[nodes] = np.arange(nodes.size)
        pieces = []
        for e in edges[1:]:
            child = self.child[e]
            runs = []
            for j in np.unique(self.height[child]):
                rows = local[child[self.height[child] == j]]
                runs.append((int(j), int(rows[0]), int(rows[-1]) + 1))
            pieces.append(tuple(runs))
        return LevelLayout(order, position, local, tuple(edges[1:]), tuple(pieces))

    @property
    def _n_levels(self) -> int:
        return int(self.height.max()) + 1 if self.height.size else 0


@dataclass(frozen=True)
class LevelLayout:
    """:attr:`TreeBatch.level_order`. ``order`` (N,) new row -> node and ``position`` (N,) node ->
    new row; ``local`` (N,) a node's row within its height; per height h >= 1, ``edges[h-1]`` its
    edge indices sorted by child height and ``pieces[h-1]`` their children as (height, start,
    stop) runs of rows within those heights, in edge order."""

    order: np.ndarray
    position: np.ndarray
    local: np.ndarray
    edges: tuple[np.ndarray, ...]
    pieces: tuple[tuple[tuple[int, int, int], ...], ...]


@dataclass(frozen=True)
class GraphBatch:
    """Formula graphs in PyTorch Geometric layout (N nodes, E = N - B edges).

    Shapes: ``features`` (N, 14) float32; ``kinds`` (N,) int64 (one-hot column,
    ``NODE_INTERVAL`` or ``NODE_PREDICATE``); ``edge_index`` (2, E) int64, row 0 the
    child (source), row 1 its operator (target); ``edge_type`` (E,) ``REL_*``; ``batch``
    (N,); ``root``, ``offsets``, ``sizes`` (B,); ``node_index`` (B, N_max) padded with 0
    where ``node_mask`` (B, N_max) is False. Edges run child -> parent only; a layer
    that wants messages both ways adds the reverse edges itself.
    """

    features: np.ndarray
    kinds: np.ndarray
    edge_index: np.ndarray
    edge_type: np.ndarray
    batch: np.ndarray
    root: np.ndarray
    offsets: np.ndarray
    sizes: np.ndarray
    node_index: np.ndarray
    node_mask: np.ndarray

    @property
    def batch_size(self) -> int:
        return int(self.root.shape[0])


def _groups(key: np.ndarray, n_groups: int) -> tuple[np.ndarray, ...]:
    """``(flatnonzero(key == g) for g in range(n_groups))``, from one stable sort."""
    order = np.argsort(key, kind="stable")
    ends = np.cumsum(np.bincount(key, minlength=n_groups)).tolist() if key.size else [0] * n_groups
    return tuple(order[a:b] for a, b in zip([0] + ends[:-1], ends))
