"""The Tree-LSTM encoder of the compiled rollout (:mod:`neural.fast.jit`, whose docstring says
why its loops are written as they are), as compiled loops (numba). The arithmetic is the numpy
path's (:func:`neural.fast.encode._encode_tree`), except that

* it runs level by level from the leaves; each finished node adds its messages into its
  parent's sums, and a level's two large products (W_plain U_iou of its summed children, its
  children's forget gates) are one product each on the level's rows;
* its scratch arrays hold one level's rows (the largest level's): the [i, o, u] part
  of the nodes' input projections, the gathered rows, cells and gates; the children's sums and the
  until corrections (in a batch with an until operand) exist for the nodes with children only. At
  1000 specs, n-row arrays paged some 50 MB of fresh memory in on every call: the Tree-LSTM takes
  21 against 46 ms, so the compiled rollout is the faster at every batch size.

``tests/neural/test_fast.py`` holds it, through the compiled rollout, to the model's own rollout.
"""
from __future__ import annotations

import numpy as np

from neural.fast.kernels import _F32, LINE, U, _inline, _jit, _mv, _product, _take, _tanh32


@_jit
def _plan(child: np.ndarray, edge_parent: np.ndarray, relation: np.ndarray, relation_row: np.ndarray,
          n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, int, int, bool]:
    """The order :func:`_encode` takes a tree batch's N nodes in, from its edges child, edge_parent,
    relation (E,) (a parent before its children, pre-order; relation_row maps a relation to its row of
    W_r): (parent (N,) (-1: a root; empty where a relation has no row), row (N,) the relation row of
    the node's edge to its parent (0: plain), order (N,) the nodes by height (a leaf's 0, one more
    than its highest child's), start (levels + 1,) each height's first place in order, slot (N,) a
    node's row of the children's sums (its place in order after the leaves; every leaf the last row),
    s1 the number of leaves, mx the largest level's, until: whether an until operand is anywhere)."""
    parent = np.full(n, -1, np.int64)
    row = np.zeros(n, np.int64)
    for e in range(child.shape[0]):
        rel = relation[e]
        r = relation_row[rel] if 0 <= rel < relation_row.shape[0] else -1
        if r < 0:
            return np.zeros(0, np.int64), row, row, row, row, 0, 0, False
        parent[child[e]] = edge_parent[e]
        row[child[e]] = r
    height = np.zeros(n, np.int64)
    for j in range(n - 1, -1, -1):  # children after their parents: each height final before it is read
        p = parent[j]
        if p >= 0 and height[j] + 1 > height[p]:
            height[p] = height[j] + 1
    levels = 1
    for j in range(n):
        levels = max(levels, height[j] + 1)
    start = np.zeros(levels + 1, np.int64)  # the nodes by height (a counting sort)
    for j in range(n):
        start[height[j] + 1] += 1
    for lv in range(levels):
        start[lv + 1] += start[lv]
    order = np.empty(n, np.int64)
    fill = start[:levels].copy()
    for j in range(n):
        order[fill[height[j]]] = j
        fill[height[j]] += 1
    s1 = start[1] if levels > 1 else n  # the leaves come first in order; every other node has children
    slot = np.empty(n, np.int64)
    for q in range(n):  # (the leaves share the last row, zero: they have no children)
        slot[order[q]] = q - s1 if q >= s1 else n - s1
    until = False
    mx = 0
    for j in range(n):
        until = until or row[j] > 0
    for lv in range(levels):
        mx = max(mx, start[lv + 1] - start[lv])
    return parent, row, order, start, slot, s1, mx, until


@_inline
def _encode_words(n: int, he: int, s1: int, mx: int, until: bool) -> int:
    """The float32 words of :func:`_encode`'s arrays in a workspace (each from a cache line, :func:`_take`)."""
    ni = n - s1 + 1
    return (2 * n * he + 2 * ni * he + (ni if until else 1) * 3 * he + mx * 9 * he) + 10 * LINE


# over 80 lines on purpose: one compiled loop nest (numba), where every split would be a call per level
@_jit
def _encode(feats: np.ndarray, parent: np.ndarray, row: np.ndarray, order: np.ndarray, start: np.ndarray,
            slot: np.ndarray, s1: int, mx: int, until: bool, w_iou: np.ndarray, w_f: np.ndarray,
            tree_in_b: np.ndarray, tree_forget: np.ndarray, tree_plain: np.ndarray, tree_other: np.ndarray,
            tree_forget_t: np.ndarray, tree_plain_t: np.ndarray, small: bool, work: np.ndarray,
            at: int) -> tuple[np.ndarray, int]:
    """(h (N, He) of every node, the next free word of ``work``): feats (N, 14), the tree's order
    (:func:`_plan`); the input projection w_iou (14, 3He), w_f (14, He) (the [i/2, o/2, u] and f/2
    columns) and its bias. Level by level from the leaves, each level's two large products one
    product on its rows gathered (:func:`_product`; ``*_t``: the weights transposed; ``small``: its
    few-row kernels). Every array lives in ``work`` from word ``at`` (:func:`_encode_words` of them)."""
    n, nf_, he = feats.shape[0], feats.shape[1], tree_forget.shape[0]
    g3 = 3 * he
    half = _F32(0.5)  # float32 throughout (a float64 constant would widen the sums)
    ni = n - s1 + 1  # rows of the children's sums: the nodes with children, then the leaves' zero row
    fl = feats.ravel()
    h, at = _take(work, at, n * he)  # every node's row is written at its level
    xf, at = _take(work, at, n * he)  # per node the f/2 part of its own vector (its children read it)
    sum_h, at = _take(work, at, ni * he)  # per node with children: the sum over them of h_k
    fc, at = _take(work, at, ni * he)  # ... of f_jk c_k
    # ... of an until operand's (W_r - W_plain) U_iou h_k; without one, a single zero row for all
    extra, at = _take(work, at, (ni if until else 1) * g3)
    rows_in, at = _take(work, at, mx * he)  # a level's gathered rows
    c, at = _take(work, at, mx * he)  # a level's cells
    iou, at = _take(work, at, mx * g3)  # a level's [i/2, o/2, u] (the leaves': 0)
    f, at = _take(work, at, mx * he)  # a level's children's forget products
    xl, at = _take(work, at, mx * g3)  # a level's nodes' [i/2, o/2, u] of their own vectors
    sum_h[:] = 0.0
    fc[:] = 0.0
    extra[:] = 0.0
    iou[:start[1] * g3] = 0.0
    rows_in, c, iou, f = rows_in.reshape((mx, he)), c.reshape((mx, he)), iou.reshape((mx, g3)), f.reshape((mx, he))
    sum_h, fc = sum_h.reshape((ni, he)), fc.reshape((ni, he))
    hf, h = h, h.reshape((n, he))  # flat too, for _mv's offsets (no row views in the loops)
    for j in range(n):
        xb = U(j * he)
        for o in range(U(he)):
            xf[xb + o] = tree_in_b[g3 + o]
        _mv(xf, j * he, fl, j * nf_, w_f)
    kids = np.empty(mx, np.int64)
    for lv in range(start.shape[0] - 1):
        lo, nb = start[lv], start[lv + 1] - start[lv]
        if lv > 0:  # a leaf's sum_h is 0: no product at height 0
            for r in range(nb):
                for o in range(U(he)):
                    rows_in[r, o] = sum_h[lo - s1 + r, o]
            _product(rows_in, nb, tree_plain, tree_plain_t, iou, small)
        for r in range(nb):
            j = order[lo + r]
            xb, sj = U(r * g3), slot[j]
            eb = U(sj * g3 if until else 0)
            for o in range(U(g3)):
                xl[xb + o] = tree_in_b[o]
            _mv(xl, r * g3, fl, j * nf_, w_iou)
            for o in range(U(g3)):
                iou[r, o] = _tanh32(iou[r, o] + xl[xb + o] + extra[eb + o])  # [i/2, o/2, u]
            for o in range(he):
                cv = (half * iou[r, o] + half) * iou[r, 2 * he + o] + fc[sj, o]
                c[r, o] = cv
                h[j, o] = (half * iou[r, he + o] + half) * _tanh32(cv)
        nk = 0
        for r in range(nb):  # the level's nodes with a parent: their forget gates in one product
            j = order[lo + r]
            if parent[j] >= 0:
                kids[nk] = j
                for o in range(U(he)):
                    rows_in[nk, o] = h[j, o]
                    c[nk, o] = c[r, o]  # nk <= r: compacted in place
                nk += 1
        if nk == 0:
            continue
        _product(rows_in, nk, tree_forget, tree_forget_t, f, small)
        for q in range(nk):
            j = kids[q]
            p = parent[j]
            fb, sp = U(p * he), slot[p]
            for o in range(U(he)):
                fc[sp, o] += (half * _tanh32(f[q, o] + xf[fb + o]) + half) * c[q, o]
                sum_h[sp, o] += h[j, o]
            if row[j] > 0:
                _mv(extra, sp * g3, hf, j * he, tree_other[row[j]])
    return h, at
