"""The numpy encoders of :mod:`neural.fast`: the model's tree, GNN and sequence encoders on
:class:`_Weights`. Each takes the model's input or ``neural.encoding``'s batch and gives

    summary (B, He), nodes (M, He), index (B, Nmax) into nodes, mask (B, Nmax).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

import neural.fast as nf  # the thresholds, read at call time: setting neural.fast.BIG_ROWS reaches here
from neural.batches import GraphBatch, SequenceBatch, TreeBatch
from neural.encoders.gnn import GraphInput
from neural.encoders.sequential import SequenceInput
from neural.encoders.treelstm import TreeInput, relation_rows
from neural.encoding import NUM_RELATIONS
from neural.fast.weights import _HALF, _Weights


def _mm(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a @ b; large products through torch (its CPU GEMM is ~2x OpenBLAS's on these skinny shapes)."""
    if a.shape[0] < nf.BIG_ROWS:
        return a @ b
    return (torch.from_numpy(a) @ torch.from_numpy(b)).numpy()


def _segment_sum(values: np.ndarray, segment: np.ndarray, m: int) -> np.ndarray:
    """(e, d) rows summed by ``segment`` (e,) into (m, d)."""
    e = segment.shape[0]
    if e * m <= nf._SMALL_SCATTER:  # small: a one-hot matmul
        return (segment[None, :] == np.arange(m)[:, None]).astype(np.float32) @ values
    if e == m and (segment == np.arange(m)).all():  # one each, in order: the identity
        return values
    return _index_add(np.zeros((m, values.shape[1]), np.float32), segment, values)


def _index_add(target: np.ndarray, index: np.ndarray, values: np.ndarray) -> np.ndarray:
    """target[index] += values (repeats summed), in place; large ones by torch's index_add_,
    ~30x faster than np.add.at / np.add.reduceat."""
    if index.shape[0] * values.shape[1] <= nf._SMALL_SCATTER:
        np.add.at(target, index, values)
    else:
        torch.from_numpy(target).index_add_(0, torch.from_numpy(index), torch.from_numpy(values))
    return target


def _tree_levels(b: TreeInput | TreeBatch) -> tuple[Any, ...]:
    """features, root, index, mask and the levels bottom up, each (nodes, child, local parent,
    relation row), of the model's input or neural.encoding's batch."""
    if isinstance(b, TreeInput):
        feats, root, index, mask = b.features.numpy(), b.root.numpy(), b.node_index.numpy(), b.mask.numpy()
        levels = [(lv.nodes.numpy(), lv.child.numpy(), lv.local_parent.numpy(), lv.relation.numpy())
                  for lv in b.levels]
        return feats, root, index, mask, levels
    feats, root, index, mask = b.features, b.root, b.node_index, b.node_mask
    rows = relation_rows(b.relation)
    position = np.zeros(feats.shape[0], dtype=np.int64)
    levels = []
    for nodes, edges in zip(b.levels, b.level_edges):
        position[nodes] = np.arange(nodes.size)
        levels.append((nodes, b.child[edges], position[b.parent[edges]], rows[edges]))
    return feats, root, index, mask, levels


def _encode_tree(w: _Weights, b: TreeInput | TreeBatch) -> tuple[np.ndarray, ...]:
    He = w.He
    feats, root, index, mask, levels = _tree_levels(b)
    n = feats.shape[0]
    h = np.zeros((n, He), np.float32)
    c = np.zeros((n, He), np.float32)
    x = None
    if n < nf.BIG_ROWS:  # few nodes: one product for all (many: per level, gathering 14 columns, not 4He)
        x = feats @ w.tree_in
        x += w.tree_in_b
    for nodes, child, local, rel in levels:
        m, e = nodes.shape[0], child.shape[0]
        if x is None:
            xn = _mm(feats[nodes], w.tree_in)
            xn += w.tree_in_b  # (m, 4He): [i/2, o/2, u | f/2] from the nodes' own vectors
        else:
            xn = x[nodes]
        iou = xn[:, :3 * He]
        fc = None
        if e:
            both = np.empty((e, 2 * He), np.float32)  # [h_k, f_jk c_k] per edge
            hk = both[:, :He]
            hk[...] = h[child]
            f = _mm(hk, w.tree_forget)
            f += xn[local, 3 * He:]
            np.tanh(f, out=f)
            np.multiply(f, _HALF, out=f)
            np.add(f, _HALF, out=f)
            np.multiply(f, c[child], out=both[:, He:])
            sums = _segment_sum(both, local, m)  # (m, 2He): [sum_k h_k, sum_k f_jk c_k]
            iou += _mm(sums[:, :He], w.tree_plain)
            fc = sums[:, He:]
            if rel.any():  # until operands: W_r U_iou instead of W_plain U_iou
                for r in range(1, len(w.tree_other)):
                    sel = np.flatnonzero(rel == r)
                    if sel.size:
                        _index_add(iou, local[sel], _mm(hk[sel], w.tree_other[r]))
        np.tanh(iou, out=iou)
        sig = iou[:, :2 * He]
        np.multiply(sig, _HALF, out=sig)
        np.add(sig, _HALF, out=sig)
        cj = iou[:, :He] * iou[:, 2 * He:]
        if fc is not None:
            cj += fc
        hj = np.tanh(cj)
        hj *= iou[:, He:2 * He]
        h[nodes] = hj
        c[nodes] = cj
    return h[root], h, index, mask


def _encode_gnn(w: _Weights, b: GraphInput | GraphBatch) -> tuple[np.ndarray, ...]:
    He, R = w.He, NUM_RELATIONS
    if isinstance(b, GraphInput):
        feats, src, tgt, typ = b.features.numpy(), b.source.numpy(), b.target.numpy(), b.edge_type.numpy()
        index, mask = b.node_index.numpy(), b.mask.numpy()
    else:
        feats, src, tgt, typ = b.features, b.edge_index[0], b.edge_index[1], b.edge_type
        index, mask = b.node_index, b.node_mask
    h0 = _mm(feats, w.gnn_embed)
    h0 += w.gnn_embed_b
    n = h0.shape[0]
    h = h0
    if n <= nf.DENSE_NODES:  # few nodes: every relation for every node, gathered and summed by one matmul
        base = h0 @ w.gnn_w0
        base += w.gnn_b  # (N, (R+1)He): the h_0 half of [W_{r,3} hbar | W_2 hbar + b]
        gs = np.zeros((n, n * R), np.float32)
        np.add.at(gs, (tgt, src * R + typ), 1.0)
        for _ in range(w.gnn_steps):
            p = h @ w.gnn_wh
            p += base
            h = p[:, R * He:]
            h += gs @ p[:, :R * He].reshape(n * R, He)
            np.tanh(h, out=h)
    else:  # per relation: each target's sources' h summed, then multiplied at those targets only
        groups = []
        for r in range(R):
            sel = np.flatnonzero(typ == r)
            if sel.size:
                targets = np.unique(tgt[sel])
                groups.append((r, src[sel], np.searchsorted(targets, tgt[sel]), targets))

        def add_messages(out: np.ndarray, v: np.ndarray, weights: list[np.ndarray]) -> None:
            for r, s, pos, targets in groups:
                summed = _index_add(np.zeros((targets.shape[0], He), np.float32), pos, v[s])
                out[targets] += _mm(summed, weights[r])

        base = _mm(h0, w.gnn_self0)
        base += w.gnn_self_b
        add_messages(base, h0, w.gnn_rel0)
        for _ in range(w.gnn_steps):
            pre = _mm(h, w.gnn_selfh)
            pre += base
            add_messages(pre, h, w.gnn_relh)
            h = np.tanh(pre, out=pre)
    pooled = _mm(h0, w.gnn_pool0)
    pooled += _mm(h, w.gnn_poolh)
    pooled += w.gnn_pool_b
    per = pooled[index]
    if not mask.all():
        per[~mask] = -np.inf
    return per.max(1), h, index, mask


def _encode_seq(w: _Weights, b: SequenceInput | SequenceBatch) -> tuple[np.ndarray, ...]:
    if isinstance(b, SequenceInput):
        x, lengths, mask = b.features.numpy(), b.lengths.numpy(), b.mask.numpy()
    else:
        x, lengths, mask = b.features, b.lengths, b.mask
    He = w.He
    bsz, n = x.shape[0], x.shape[1]
    # longest first, so the rows still inside their formula at token t are a prefix
    order = np.argsort(-lengths, kind="stable")
    active = (lengths[order][None, :] > np.arange(n)[:, None]).sum(1).tolist()
    inp = x[order]
    out = inp
    for wmat in w.seq_layers:
        d = inp.shape[2]
        z = np.zeros((bsz, d + 1 + He), np.float32)  # [x_t, 1, h]
        z[:, d] = 1.0
        out = np.zeros((bsz, n, He), np.float32)
        g = np.zeros((bsz, 5 * He), np.float32)  # [o, i, f, g | c]
        prod = np.empty((bsz, 2 * He), np.float32)
        for t in range(n):
            a = active[t]
            if not a:
                break
            za, ga = z[:a], g[:a]
            za[:, :d] = inp[:a, t]
            np.matmul(za, wmat, out=ga[:, :4 * He])
            gates = ga[:, :4 * He]
            np.tanh(gates, out=gates)
            sig = ga[:, :3 * He]
            np.multiply(sig, _HALF, out=sig)
            np.add(sig, _HALF, out=sig)
            np.multiply(ga[:, He:3 * He], ga[:, 3 * He:], out=prod[:a])  # [i g, f c]
            np.add(prod[:a, :He], prod[:a, He:], out=ga[:, 4 * He:])
            ht = za[:, d + 1:]
            np.tanh(ga[:, 4 * He:], out=ht)
            ht *= ga[:, :He]
            out[:a, t] = ht
        inp = out
    rank = np.empty(bsz, dtype=np.int64)
    rank[order] = np.arange(bsz)  # spec b sits at row rank[b] of the sorted batch
    index = rank[:, None] * n + np.arange(n)[None, :]
    nodes = out.reshape(bsz * n, He)
    return nodes[index[np.arange(bsz), lengths - 1]], nodes, index, mask


def _torch_memory(enc: Any) -> tuple[torch.Tensor, ...]:
    """The model encoder's output as (summary, nodes, index, mask), memory rows as the nodes."""
    bsz, n = enc.mask.shape
    index = torch.arange(bsz * n, device=enc.mask.device).view(bsz, n)
    return enc.summary, enc.memory.reshape(bsz * n, -1), index, enc.mask


_ENCODERS = {"tree": _encode_tree, "gnn": _encode_gnn, "seq": _encode_seq}
