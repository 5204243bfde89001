"""Fast rollouts of a trained controller without gradients (issue #14: inference).

    fast = fast_rollout(model)               # built once per model, rebuilt when its weights change
    controls, states = fast(fast.prepare(formulas, regions), hypotheses=k)

Gives ``model(model.prepare(formulas, regions), hypotheses=k)``'s controls (B*k, T, m) and
states (B*k, T+1, n), row b*k + j spec b's hypothesis j, to float32 rounding
(``tests/neural/test_fast.py`` holds them to 1e-5), as float32 tensors (``numpy=True``:
arrays), with no autograd graph. ``model.prepare``'s output is accepted too.

Why it is fast. At batch 1 the arithmetic is tens of microseconds spread over some hundreds
of tiny operations: eager torch spends ~5 us of dispatch on each, numpy ~1 us, a Python float
~0.05 us. So on the CPU the encoder and, up to :data:`NUMPY_ROWS` rows, the decoder run in
numpy, with the algebra rearranged once per model (:class:`_Weights`; every rewriting is exact
up to float rounding) so that each step has as few operations as possible:

* sigmoid(x) = (tanh(x / 2) + 1) / 2: the sigmoid gates' rows are halved, the gates reordered
  (o, i, f, g) and the cell state kept right after them, so one tanh serves the four gates
  and one product gives [i g, f c];
* the decoder's inputs live side by side in one buffer ``[1, t/T, phi(x_t), h_1..h_L, 1]``:
  each layer's ``W_ih x + W_hh h + b`` is one matmul on a slice of it; phi's 1/5 and the
  biases are folded into the weights;
* the spec vector s is the same at all T steps: its part of the first layer's projection,
  with hypothesis j's embedding part, is computed once per batch (for one row it becomes a
  weight row);
* attention: keys W4 h_j + b4 once per batch; the context enters the controls only through
  W2_z z_t = sum_j alpha_tj (W2_z h_j), so the memory is projected to the m control columns
  once and (B, N, H) is never formed; the top layer's h gives the output's h part and the
  next query W3 h in one matmul; no softmax max-shift while ||w||_1 <= 60 (exp stays finite);
* up to :data:`SCALAR_ROWS` rows the output map and the system's own ``step`` run on Python
  floats (:data:`SCALAR_MATH`);
* encoders: the token embedding is folded into the first projection; the Tree-LSTM sums each
  parent's children before multiplying (W_r then U_iou as one matrix, W_plain for every edge
  and a correction for until operands) instead of all relations for every edge; the GNN keeps
  the h_0 half of hbar's products (constant over the steps) and, for large batches, multiplies
  each relation's summed messages at its targets only; the sequence LSTM runs on the rows
  still inside their formula (sorted by length).

Above :data:`NUMPY_ROWS` decoder rows the same fused decoder runs in torch (less per-element
cost); off the CPU the model's own encoder and the torch decoder run on its device.

Measured and not taken (``benchmarks/bench_inference.py --candidates``, tree_attn, one
thread, each timed side by side with this path): the fused decoder in eager torch is ~5x
slower at batch 1 (dispatch) and level with it at batch 1000; ``torch.compile`` (inductor,
dynamic shapes) compiles for minutes (~14 min from a cold cache on the loaded 2-core box),
is ~1.3x slower at batch 1 and level at batch 1000, and needs a C++ compiler at run time;
onnxruntime on the ONNX export of the unrolled decoder (2852 nodes) is ~1.8x slower at batch 1
and ~1.4x at batch 1000, so it is not a dependency; ``torch.jit.trace`` fails on the unrolled
graph (and would keep torch's per-operation cost).

The weights are a snapshot: every call compares each parameter's identity, in-place version
counter and storage with the snapshot's (~1% of a batch-1 call) and rebuilds when they differ
(optimizer steps, ``load_state_dict``, ``assign=True`` included, ``.to()``); adding or removing
modules is not seen. :func:`fast_rollout` keeps one per model (weakly).
"""

from __future__ import annotations

import math
import weakref
from types import SimpleNamespace
from typing import Any, NamedTuple

import numpy as np
import torch
from torch import nn

from neural.encoders.gnn import GraphEncoder, GraphInput
from neural.encoders.sequential import SequenceInput, SequentialEncoder
from neural.encoders.treelstm import TREE_RELATIONS, TreeInput, TreeLSTMEncoder
from neural.model import Attention, STLController
from stl.encoding import (
    NUM_RELATIONS, GraphBatch, SequenceBatch, TreeBatch, encode_graphs, encode_sequences, encode_trees,
)
from stl.systems import math_for

#: Decoder rows (B * k) up to which the output map and dynamics run on Python floats.
SCALAR_ROWS = 4
#: Decoder rows up to which the decoder runs in numpy on the CPU (above: in torch).
NUMPY_ROWS = 256
#: Rows from which an encoder product goes through torch.
BIG_ROWS = 2048
#: Segment sums of at most this many (rows x targets) use a one-hot matmul / np.add.at.
_SMALL_SCATTER = 4096
#: GNN batches of at most this many nodes take the dense gather-scatter matmul.
DENSE_NODES = 64
#: Batches of at least this many specs take the model's own nn.LSTM for the sequence encoder
#: (one C++ loop over the tokens beats numpy's per-token operations from here on).
SEQ_TORCH_SPECS = 8
#: Softmax without a max shift while the score bound ||w||_1 stays below this (exp(60) is finite).
NO_SHIFT_BOUND = 60.0


def _scalar_sinc(z: float) -> float:
    return math.sin(z) / z if z != 0.0 else 1.0


#: ``stl.systems`` math on Python floats (the unnormalised sinc, as the other namespaces).
SCALAR_MATH = SimpleNamespace(sin=math.sin, cos=math.cos, sinc=_scalar_sinc)
_NUMPY_MATH = math_for("numpy")
#: A 0-d array: numpy ops on it cost half what they cost on a Python float (no conversion).
_HALF = np.array(0.5, np.float32)


class FastResult(NamedTuple):
    """Shapes: controls (R, T, m), states (R, T+1, n), R = B * k rows as in ``model.forward``."""

    controls: Any
    states: Any


# ------------------------------------------------------------- weights ----


def _np(t: torch.Tensor) -> np.ndarray:
    return t.detach().to("cpu", torch.float32).numpy().astype(np.float64)  # rearranged in float64


def _f32(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float32)


def _lstm_rows(w: np.ndarray, hidden: int) -> np.ndarray:
    """Rows of an LSTM weight (4H, ...) in torch's gate order (i, f, g, o) -> (o, i, f, g),
    the sigmoid gates halved (sigmoid(x) = (tanh(x / 2) + 1) / 2)."""
    i, f, g, o = (w[k * hidden:(k + 1) * hidden] for k in range(4))
    return np.concatenate([0.5 * o, 0.5 * i, 0.5 * f, g], 0)


def _tree_rows(w: np.ndarray, hidden: int) -> np.ndarray:
    """Tree-LSTM iou rows (i, o, u): the two sigmoid gates halved."""
    i, o, u = (w[k * hidden:(k + 1) * hidden] for k in range(3))
    return np.concatenate([0.5 * i, 0.5 * o, u], 0)


class _Weights:
    """Everything the fast path multiplies by, rearranged once (float32 numpy arrays)."""

    def __init__(self, model: STLController) -> None:
        cfg, system = model.cfg, model.problem.system
        H, L = cfg.decoder_hidden, cfg.decoder_layers
        self.H, self.L, self.T = H, L, model.problem.T
        self.m, self.n, self.F = system.control_dim, system.state_dim, model.feature_dim
        # phi = (q_x / s, q_y / s, sin x_2, cos x_2) exactly when STLController.features applies it
        # (feature_dim 4: the unicycle, and any system with 4 state components)
        self.unicycle = model.feature_dim == 4
        hs = model.encoder.out_dim
        # ---- decoder layer 0: input [phi(x) (F), s (Hs), t/T?, e_k?] ----
        c0 = model.cells[0]
        w_ih, w_hh = _lstm_rows(_np(c0.weight_ih), H), _lstm_rows(_np(c0.weight_hh), H)
        w_feat = w_ih[:, :self.F].copy()
        if self.unicycle:  # phi = (q_x / s, q_y / s, sin, cos): the buffer holds (q_x, q_y, sin, cos)
            w_feat[:, :2] /= model.problem.workspace[1] - model.problem.workspace[0]
        col = self.F
        self.w_spec = _f32(w_ih[:, col:col + hs].T)  # (Hs, 4H)
        self.b0 = _f32(_lstm_rows(_np(c0.bias_ih) + _np(c0.bias_hh), H))
        col += hs
        w_time = None
        if cfg.time_input:
            w_time = w_ih[:, col:col + 1]
            col += 1
        self.emb = None  # (K, 4H): hypothesis j's part of layer 0's input projection
        if model.hypothesis_embedding is not None:
            self.emb = _f32(_np(model.hypothesis_embedding) @ w_ih[:, col:col + cfg.hypothesis_dim].T)
            col += cfg.hypothesis_dim
        if col != w_ih.shape[1]:
            raise ValueError(f"decoder input has {w_ih.shape[1]} columns, expected {col}")
        # buffer Z = [1, t/T (time_input only), phi (F), h_0, ..., h_{L-1}, 1]; layer i reads
        # Z[:, lo:hi] @ W_i; layer 0's row for the leading 1 is 0 (the per-row base is added)
        self.time_col = 1 if cfg.time_input else None
        self.phi = 1 + int(cfg.time_input)
        self.h_at = [self.phi + self.F + i * H for i in range(L)]
        self.width = self.phi + self.F + L * H + 1
        first = [np.zeros((4 * H, 1))] + ([w_time] if w_time is not None else []) + [w_feat, w_hh]
        self.layers: list[tuple[int, int, np.ndarray, np.ndarray | None]] = [
            (0, self.h_at[0] + H, _f32(np.concatenate(first, 1).T), None)]
        for i in range(1, L):
            c = model.cells[i]
            w = np.concatenate([_lstm_rows(_np(c.weight_ih), H), _lstm_rows(_np(c.weight_hh), H)], 1).T
            b = _lstm_rows(_np(c.bias_ih) + _np(c.bias_hh), H)
            if i == L - 1:  # the trailing 1 follows h_{L-1}: the bias rides in the matmul
                self.layers.append((self.h_at[i - 1], self.width, _f32(np.concatenate([w, b[None]], 0)), None))
            else:
                self.layers.append((self.h_at[i - 1], self.h_at[i] + H, _f32(w), _f32(b)))
        # ---- top: [h_{L-1}, 1] @ [[W2_h^T, W3^T], [b2, 0]] -> (pre-control h part, next query) ----
        w_out, b_out = _np(model.out.weight), _np(model.out.bias)  # (m, H [+ Hs]), (m,)
        self.attention = model.attention is not None
        top, top_b = [w_out[:, :H].T], [b_out]
        if self.attention:
            att = model.attention
            self.A = att.w3.weight.shape[0]
            top.append(_np(att.w3.weight).T)
            top_b.append(np.zeros(self.A))
            # per node: [W4 h_j + b4 (A), W2_z h_j (m)]
            self.w_mem = _f32(np.concatenate([_np(att.w4.weight).T, w_out[:, H:].T], 1))
            self.b_mem = _f32(np.concatenate([_np(att.w4.bias), np.zeros(self.m)]))
            self.w_score = _f32(_np(att.w.weight)[0])  # (A,)
            self.shift = float(np.abs(self.w_score).sum()) > NO_SHIFT_BOUND
        self.w_top = _f32(np.concatenate([np.concatenate(top, 1), np.concatenate(top_b)[None]], 0))
        u_min, u_max = _np(model.u_min), _np(model.u_max)
        self.u_scale, self.u_mid = _f32((u_max - u_min) / 2), _f32((u_max + u_min) / 2)
        self.x0 = _f32(_np(model.x0))
        # ---- encoder ----
        enc = model.encoder
        if isinstance(enc, TreeLSTMEncoder):
            self.encoder, He = "tree", enc.hidden
            w_emb, b_emb = _np(enc.embed.weight), _np(enc.embed.bias)
            w_in = np.concatenate([_tree_rows(_np(enc.input_iou.weight), He), 0.5 * _np(enc.input_forget.weight)], 0)
            b_in = np.concatenate([_tree_rows(_np(enc.input_iou.bias), He), 0.5 * _np(enc.input_forget.bias)])
            self.tree_in = _f32((w_in @ w_emb).T)  # (14, 4He) [i/2, o/2, u, f/2], the embedding folded in
            self.tree_in_b = _f32(w_in @ b_emb + b_in)
            self.tree_forget = _f32(0.5 * _np(enc.child_forget.weight).T)  # (He, He)
            u_iou = _tree_rows(_np(enc.child_iou.weight), He).T  # (He, 3He)
            rel = _np(enc.child_relation)  # (R, He, He): the message of a child under r is h_k @ W_r
            c_rel = [rel[r] @ u_iou for r in range(rel.shape[0])]
            self.tree_plain = _f32(c_rel[0])  # every edge takes W_plain U_iou ...
            self.tree_other = [_f32(c - c_rel[0]) for c in c_rel]  # ... and an until operand this on top
        elif isinstance(enc, GraphEncoder):
            self.encoder, He = "gnn", enc.hidden
            if enc.activation is not torch.tanh:
                raise ValueError("the fast path knows the GNN with tanh only")
            self.gnn_embed, self.gnn_embed_b = _f32(_np(enc.embed.weight).T), _f32(_np(enc.embed.bias))
            w_rel, w_self = _np(enc.relation.weight), _np(enc.self_loop.weight)  # (R*He, 2He), (He, 2He)
            # dense: [W_{r,3} hbar for every r | W_2 hbar] of every node, split into hbar's halves
            w = np.concatenate([w_rel, w_self], 0).T
            self.gnn_w0, self.gnn_wh = _f32(w[:He]), _f32(w[He:])
            self.gnn_b = _f32(np.concatenate([np.zeros(NUM_RELATIONS * He), _np(enc.self_loop.bias)]))
            # sparse: per relation, and the self loop alone
            self.gnn_rel0 = [_f32(w_rel[r * He:(r + 1) * He, :He].T) for r in range(NUM_RELATIONS)]
            self.gnn_relh = [_f32(w_rel[r * He:(r + 1) * He, He:].T) for r in range(NUM_RELATIONS)]
            self.gnn_self0, self.gnn_selfh = _f32(w_self[:, :He].T), _f32(w_self[:, He:].T)
            self.gnn_self_b = _f32(_np(enc.self_loop.bias))
            w_pool = _np(enc.pool.weight)
            self.gnn_pool0, self.gnn_poolh = _f32(w_pool[:, :He].T), _f32(w_pool[:, He:].T)
            self.gnn_pool_b = _f32(_np(enc.pool.bias))
            self.gnn_steps = enc.steps
        elif isinstance(enc, SequentialEncoder):
            self.encoder, lstm = "seq", enc.lstm
            if lstm.bidirectional or lstm.proj_size or not lstm.bias or not lstm.batch_first:
                raise ValueError("the fast path knows a forward, biased, batch-first LSTM encoder only")
            He = lstm.hidden_size
            w_emb, b_emb = _np(enc.embed.weight), _np(enc.embed.bias)
            self.seq_layers = []  # per layer [x, 1, h] @ W (the token embedding folded into layer 0)
            for i in range(lstm.num_layers):
                w_ih = _lstm_rows(_np(getattr(lstm, f"weight_ih_l{i}")), He)
                b = _lstm_rows(_np(getattr(lstm, f"bias_ih_l{i}")) + _np(getattr(lstm, f"bias_hh_l{i}")), He)
                if i == 0:
                    w_ih, b = w_ih @ w_emb, w_ih @ b_emb + b
                w_hh = _lstm_rows(_np(getattr(lstm, f"weight_hh_l{i}")), He)
                self.seq_layers.append(_f32(np.concatenate([w_ih, b[:, None], w_hh], 1).T))
        else:
            raise ValueError(f"the fast path knows the tree, gnn and seq encoders, not {type(enc).__name__}")
        self.He = He


# ------------------------------------------------------------- encoders ----
# Each gives (summary (B, He), nodes (M, He), index (B, Nmax) into nodes, mask (B, Nmax)).

_TREE_ROW = np.full(max(TREE_RELATIONS) + 1, -1, dtype=np.int64)
_TREE_ROW[list(TREE_RELATIONS)] = np.arange(len(TREE_RELATIONS))


def _mm(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a @ b; large products through torch (its CPU GEMM is ~2x OpenBLAS's on these skinny shapes)."""
    if a.shape[0] < BIG_ROWS:
        return a @ b
    return (torch.from_numpy(a) @ torch.from_numpy(b)).numpy()


def _segment_sum(values: np.ndarray, segment: np.ndarray, m: int) -> np.ndarray:
    """(e, d) rows summed by ``segment`` (e,) into (m, d)."""
    e = segment.shape[0]
    if e * m <= _SMALL_SCATTER:  # small: a one-hot matmul
        return (segment[None, :] == np.arange(m)[:, None]).astype(np.float32) @ values
    if e == m and (segment == np.arange(m)).all():  # one each, in order: the identity
        return values
    return _index_add(np.zeros((m, values.shape[1]), np.float32), segment, values)


def _index_add(target: np.ndarray, index: np.ndarray, values: np.ndarray) -> np.ndarray:
    """target[index] += values (repeats summed), in place; large ones by torch's index_add_,
    ~30x faster than np.add.at / np.add.reduceat."""
    if index.shape[0] * values.shape[1] <= _SMALL_SCATTER:
        np.add.at(target, index, values)
    else:
        torch.from_numpy(target).index_add_(0, torch.from_numpy(index), torch.from_numpy(values))
    return target


def _encode_tree(w: _Weights, b: TreeInput | TreeBatch) -> tuple[np.ndarray, ...]:
    He = w.He
    if isinstance(b, TreeInput):
        feats, root, index, mask = b.features.numpy(), b.root.numpy(), b.node_index.numpy(), b.mask.numpy()
        levels = [(lv.nodes.numpy(), lv.child.numpy(), lv.local_parent.numpy(), lv.relation.numpy())
                  for lv in b.levels]
    else:
        feats, root, index, mask = b.features, b.root, b.node_index, b.node_mask
        rows = _TREE_ROW[b.relation] if b.relation.size else b.relation
        if (rows < 0).any():
            raise ValueError(f"tree relations must be in {TREE_RELATIONS}, got {np.unique(b.relation)}")
        position = np.zeros(feats.shape[0], dtype=np.int64)
        levels = []
        for nodes, edges in zip(b.levels, b.level_edges):
            position[nodes] = np.arange(nodes.size)
            levels.append((nodes, b.child[edges], position[b.parent[edges]], rows[edges]))
    n = feats.shape[0]
    h = np.zeros((n, He), np.float32)
    c = np.zeros((n, He), np.float32)
    x = None
    if n < BIG_ROWS:  # few nodes: one product for all (many: per level, gathering 14 columns, not 4He)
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
    if n <= DENSE_NODES:  # few nodes: every relation for every node, gathered and summed by one matmul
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


_ENCODERS = {"tree": _encode_tree, "gnn": _encode_gnn, "seq": _encode_seq}


# ------------------------------------------------------------- decoder, numpy ----


def _decode_numpy(w: _Weights, system: Any, summary: np.ndarray, nodes: np.ndarray, index: np.ndarray,
                  mask: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """The decoder rollout on B*k rows: controls (B*k, T, m), states (B*k, T+1, n) float32."""
    H, T, m, F, phi = w.H, w.T, w.m, w.F, w.phi
    base = summary @ w.w_spec
    base += w.b0  # (B, 4H): s's part of layer 0's projection and both biases
    if w.emb is not None:
        bsz = base.shape[0]
        base = np.repeat(base, k, 0)
        base += np.tile(w.emb[:k], (bsz, 1))
        index, mask = np.repeat(index, k, 0), np.repeat(mask, k, 0)
    rows = base.shape[0]
    one = rows == 1  # one row: 1-d views, the base as a weight row
    # np.dot throughout: a third of np.matmul's overhead
    tanh, multiply = np.tanh, np.multiply
    z = np.zeros((rows, w.width), np.float32)
    z[:, 0] = 1.0
    z[:, -1] = 1.0
    x0 = w.x0
    if w.unicycle:
        z[:, phi:phi + 4] = (x0[0], x0[1], math.sin(x0[2]), math.cos(x0[2]))
    else:
        z[:, phi:phi + F] = x0
    layers = []
    if one:  # 1-d views; gates [o, i, f, g] with the cell state after them: one product gives [i g, f c]
        prod = np.empty(2 * H, np.float32)
        for i, (lo, hi, wmat, _) in enumerate(w.layers):
            if i == 0:
                wmat = wmat.copy()
                wmat[0] = base[0]
            g = np.zeros(5 * H, np.float32)
            layers.append((z[0, lo:hi], wmat, g[:4 * H], g[:3 * H], g[H:3 * H], g[3 * H:], prod[:H], prod[H:],
                           prod, g[4 * H:], g[:H], z[0, w.h_at[i]:w.h_at[i] + H]))
    else:  # contiguous (rows, 4H) gates, so np.dot can write them
        tmp = np.empty((rows, H), np.float32)
        for i, (lo, hi, wmat, add) in enumerate(w.layers):
            g = np.zeros((rows, 4 * H), np.float32)
            layers.append((z[:, lo:hi], wmat, base if i == 0 else add, g, g[:, :3 * H], g[:, :H], g[:, H:2 * H],
                           g[:, 2 * H:3 * H], g[:, 3 * H:], np.zeros((rows, H), np.float32),
                           z[:, w.h_at[i]:w.h_at[i] + H]))
    att = w.attention
    nq = w.w_top.shape[1]
    # hq = [pre-control h part (m), next query (A)], nd = sum_j e_j [W2_z h_j (m), 1]; for one
    # row side by side in one buffer, so the float tail reads both with one tolist
    if one:
        buf = np.zeros(nq + m + 1, np.float32)
        hq, nd, top_in = buf[:nq], buf[nq:], z[0, w.h_at[-1]:]
    else:
        hq, nd, top_in = np.zeros((rows, nq), np.float32), np.zeros((rows, m + 1), np.float32), z[:, w.h_at[-1]:]
    if att:
        proj = nodes @ w.w_mem
        proj += w.b_mem  # (M, A + m)
        A, nn_ = w.A, index.shape[1]
        keys = proj[index, :A]  # (rows, N, A)
        memaug = np.empty((rows, nn_, m + 1), np.float32)
        multiply(proj[index, A:], mask[..., None], out=memaug[..., :m])
        memaug[..., m] = mask
        kb = np.empty_like(keys)
        sc = np.empty((rows, nn_), np.float32)
        if one:
            keys, kb, sc, memaug, query = keys[0], kb[0], sc[0], memaug[0], hq[m:]
        else:
            query = hq[:, None, m:]
            sc3, nd3 = sc[:, None, :], nd[:, None, :]
    scalar = rows <= SCALAR_ROWS
    if scalar:
        x_rows = [tuple(float(v) for v in x0) for _ in range(rows)]
        u_list: list[list[tuple[float, ...]]] = [[] for _ in range(rows)]
        s_list = [[x] for x in x_rows]
        scale, mid = w.u_scale.tolist(), w.u_mid.tolist()
        step, ms, nqm = system.step, range(m), nq + m
        zphi = z[:, phi:phi + F]
    else:
        controls = np.empty((rows, T, m), np.float32)
        states = np.empty((rows, T + 1, w.n), np.float32)
        states[:, 0] = x0
        comps = tuple(states[:, 0, i] for i in range(w.n))
    for t in range(T):
        if w.time_col is not None:
            z[:, w.time_col] = t / T
        if one:
            for zin, wmat, g4, sig, if_, gc, ig, fc, pr, c, o, hs in layers:
                np.dot(zin, wmat, out=g4)
                tanh(g4, out=g4)
                multiply(sig, _HALF, out=sig)
                np.add(sig, _HALF, out=sig)
                multiply(if_, gc, out=pr)  # [i g, f c]
                np.add(ig, fc, out=c)
                tanh(c, out=hs)
                hs *= o
        else:
            for zin, wmat, add, g, sig, o, ig, fg, gg, c, hs in layers:
                np.dot(zin, wmat, out=g)
                if add is not None:
                    g += add
                tanh(g, out=g)
                multiply(sig, _HALF, out=sig)
                np.add(sig, _HALF, out=sig)
                c *= fg
                multiply(ig, gg, out=tmp)
                c += tmp
                tanh(c, out=hs)
                hs *= o
        if att:  # with the query h~_{t-1}, still in hq
            np.add(keys, query, out=kb)
            tanh(kb, out=kb)
            np.dot(kb, w.w_score, out=sc)
            if w.shift:
                sc -= sc.max(-1, keepdims=True)
            np.exp(sc, out=sc)
            if one:
                np.dot(sc, memaug, out=nd)
            else:
                np.matmul(sc3, memaug, out=nd3)
        np.dot(top_in, w.w_top, out=hq)
        if scalar:
            vals = [buf.tolist()] if one else [a + b for a, b in zip(hq.tolist(), nd.tolist())]
            for r in range(rows):
                v = vals[r]
                if att:
                    den = v[nqm]
                    u = tuple([mid[j] + scale[j] * math.tanh(v[j] + v[nq + j] / den) for j in ms])
                else:
                    u = tuple([mid[j] + scale[j] * math.tanh(v[j]) for j in ms])
                x = step(s_list[r][-1], u, SCALAR_MATH)
                u_list[r].append(u)
                s_list[r].append(x)
                zphi[r] = (x[0], x[1], math.sin(x[2]), math.cos(x[2])) if w.unicycle else x
        else:
            if att:
                pre = nd[:, :m] / nd[:, m:]
                pre += hq[:, :m]
            else:
                pre = hq[:, :m].copy()
            tanh(pre, out=pre)
            ut = controls[:, t]
            multiply(pre, w.u_scale, out=ut)
            ut += w.u_mid
            comps = system.step(comps, tuple(ut[:, j] for j in range(m)), _NUMPY_MATH)
            st = states[:, t + 1]
            for i in range(w.n):
                st[:, i] = comps[i]
            if w.unicycle:
                z[:, phi:phi + 2] = st[:, :2]
                np.sin(st[:, 2], out=z[:, phi + 2])
                np.cos(st[:, 2], out=z[:, phi + 3])
            else:
                z[:, phi:phi + F] = st
    if scalar:
        return np.asarray(u_list, np.float32), np.asarray(s_list, np.float32)
    return controls, states


# ------------------------------------------------------------- decoder, torch ----


class _TorchWeights:
    """The decoder's :class:`_Weights` as tensors on the model's device."""

    def __init__(self, w: _Weights, device: torch.device) -> None:
        def t(a: np.ndarray | None) -> torch.Tensor | None:
            return None if a is None else torch.from_numpy(a).to(device)

        self.w_spec, self.b0, self.emb = t(w.w_spec), t(w.b0), t(w.emb)
        self.layers = [(lo, hi, t(wm), t(b)) for lo, hi, wm, b in w.layers]
        self.w_top = t(w.w_top)
        if w.attention:
            self.w_mem, self.b_mem, self.w_score = t(w.w_mem), t(w.b_mem), t(w.w_score)
        self.u_scale, self.u_mid, self.x0 = t(w.u_scale), t(w.u_mid), t(w.x0)
        self.x0_phi = t(np.asarray([w.x0[0], w.x0[1], math.sin(w.x0[2]), math.cos(w.x0[2])], np.float32)
                        if w.unicycle else w.x0)


def _decode_torch(w: _Weights, tw: _TorchWeights, system: Any, math_ns: Any, summary: torch.Tensor,
                  nodes: torch.Tensor, index: torch.Tensor, mask: torch.Tensor,
                  k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`_decode_numpy` in torch (many rows, other devices); call under no_grad."""
    H, T, m, F, phi = w.H, w.T, w.m, w.F, w.phi
    base = torch.addmm(tw.b0, summary, tw.w_spec)
    if tw.emb is not None:
        bsz = base.shape[0]
        base = base.repeat_interleave(k, 0) + tw.emb[:k].repeat(bsz, 1)
        index, mask = index.repeat_interleave(k, 0), mask.repeat_interleave(k, 0)
    rows = base.shape[0]
    z = base.new_zeros(rows, w.width)
    z[:, 0] = 1.0
    z[:, -1] = 1.0
    z[:, phi:phi + F] = tw.x0_phi
    layers = [(z[:, lo:hi], wmat, base if i == 0 else add, base.new_zeros(rows, H), z[:, w.h_at[i]:w.h_at[i] + H])
              for i, (lo, hi, wmat, add) in enumerate(tw.layers)]
    top_in = z[:, w.h_at[-1]:]
    hq = base.new_zeros(rows, tw.w_top.shape[1])
    if w.attention:
        proj = torch.addmm(tw.b_mem, nodes, tw.w_mem)
        A = w.A
        keys = proj[:, :A][index]
        maskf = mask.to(proj.dtype)
        memaug = torch.cat([proj[:, A:][index] * maskf[..., None], maskf[..., None]], -1)  # (R, N, m+1)
    controls = base.new_empty(rows, T, m)
    states = base.new_empty(rows, T + 1, w.n)
    states[:, 0] = tw.x0
    comps = tuple(states[:, 0, i] for i in range(w.n))
    for t in range(T):
        if w.time_col is not None:
            z[:, w.time_col] = t / T
        for zin, wmat, add, c, hs in layers:
            g = zin @ wmat if add is None else torch.addmm(add, zin, wmat)
            g.tanh_()
            g[:, :3 * H].mul_(0.5).add_(0.5)
            c.mul_(g[:, 2 * H:3 * H]).addcmul_(g[:, H:2 * H], g[:, 3 * H:])
            torch.mul(torch.tanh(c), g[:, :H], out=hs)
        if w.attention:
            sc = (keys + hq[:, None, m:]).tanh_() @ tw.w_score
            if w.shift:
                sc = sc - sc.amax(1, keepdim=True)
            nd = torch.bmm(sc.exp_()[:, None, :], memaug)[:, 0]
        hq = top_in @ tw.w_top
        pre = hq[:, :m] + nd[:, :m] / nd[:, m:] if w.attention else hq[:, :m]
        ut = controls[:, t]
        torch.addcmul(tw.u_mid, pre.tanh(), tw.u_scale, out=ut)
        comps = system.step(comps, tuple(ut[:, j] for j in range(m)), math_ns)
        st = states[:, t + 1]
        for i in range(w.n):
            st[:, i] = comps[i]
        if w.unicycle:
            z[:, phi:phi + 2] = st[:, :2]
            z[:, phi + 2] = torch.sin(st[:, 2])
            z[:, phi + 3] = torch.cos(st[:, 2])
        else:
            z[:, phi:phi + F] = st
    return controls, states


def _torch_memory(enc: Any) -> tuple[torch.Tensor, ...]:
    """The model encoder's output as (summary, nodes, index, mask), memory rows as the nodes."""
    bsz, n = enc.mask.shape
    index = torch.arange(bsz * n, device=enc.mask.device).view(bsz, n)
    return enc.summary, enc.memory.reshape(bsz * n, -1), index, enc.mask


# ------------------------------------------------------------- public ----

_INPUTS = {"tree": (TreeInput, TreeBatch), "gnn": (GraphInput, GraphBatch), "seq": (SequenceInput, SequenceBatch)}
_ENCODE = {"tree": encode_trees, "gnn": encode_graphs, "seq": encode_sequences}
_KNOWN_MODULES = (STLController, Attention, nn.Linear, nn.LSTMCell, nn.LSTM, nn.ModuleList,
                  TreeLSTMEncoder, GraphEncoder, SequentialEncoder)


class FastRollout:
    """A no-grad rollout of ``model``: ``fast(batch, hypotheses=None) -> FastResult``.

    ``batch``: :meth:`prepare`'s output (numpy, on the CPU) or ``model.prepare``'s. Rows and
    shapes are those of ``model(batch, hypotheses=...)``. Raises ValueError for a model with
    modules it does not know (it rewrites this architecture's algebra, so anything else must
    fail loudly rather than differ), a batch of another encoder's kind, or a bad ``hypotheses``.
    """

    def __init__(self, model: STLController) -> None:
        if not isinstance(model, STLController):
            raise ValueError(f"FastRollout takes an STLController, got {type(model).__name__}")
        for name, mod in model.named_modules():
            if type(mod) not in _KNOWN_MODULES:  # e.g. a dropout: the fast path would silently skip it
                raise ValueError(f"the fast path does not know module {name or 'model'!r} ({type(mod).__name__})")
        self._model = weakref.ref(model)  # not a strong reference: fast_rollout's cache is keyed by the model
        self.cfg, self.problem = model.cfg, model.problem
        self._torch_math = math_for("torch")
        self._build(model)

    def _build(self, model: STLController) -> None:
        # (the dict holding the parameter, its name, the parameter): sees replaced ones too
        self._slots = tuple((mod._parameters, name, p) for mod in model.modules()
                            for name, p in mod._parameters.items() if p is not None)
        self._stamp = self._fingerprint()
        self._device = model.u_min.device
        self._w = _Weights(model)
        self._tw: _TorchWeights | None = None

    def _fingerprint(self) -> tuple[tuple[bool, int, int], ...]:
        return tuple((d.get(name) is p, p._version, p.data_ptr()) for d, name, p in self._slots)

    def _current(self) -> STLController:
        model = self._model()
        if model is None:
            raise ValueError("the model of this FastRollout no longer exists")
        if self._fingerprint() != self._stamp or model.u_min.device != self._device:
            self._build(model)
        return model

    def prepare(self, items: Any, regions: Any = None) -> Any:
        """Formulas / Specifications -> this path's input: ``stl.encoding``'s numpy batch on the
        CPU (no tensors made), ``model.prepare``'s elsewhere."""
        model = self._current()
        if self._device.type != "cpu":
            return model.prepare(items, regions)
        return _ENCODE[self._w.encoder](items, regions, self.cfg.encoding)

    def rows_per_spec(self, hypotheses: int | None) -> int:
        """k: the rows each spec gets for ``hypotheses`` (as ``model.forward`` checks it)."""
        K = self.cfg.hypotheses
        if K == 1:
            if hypotheses not in (None, 1):
                raise ValueError("this controller has a single hypothesis")
            return 1
        k = K if hypotheses is None else hypotheses
        if not (isinstance(k, int) and not isinstance(k, bool) and 1 <= k <= K):
            raise ValueError(f"hypotheses must be an integer in 1..{K} for this model, got {k!r}")
        return k

    def __call__(self, batch: Any, hypotheses: int | None = None, numpy: bool = False) -> FastResult:
        model = self._current()
        w = self._w
        kinds = _INPUTS[w.encoder]
        if not isinstance(batch, kinds):
            raise ValueError(f"a {w.encoder} model takes {' or '.join(c.__name__ for c in kinds)} "
                             f"(FastRollout.prepare or model.prepare), got {type(batch).__name__}")
        k = self.rows_per_spec(hypotheses)
        system = self.problem.system
        if self._device.type == "cpu":
            if isinstance(batch, kinds[0]) and batch.features.device.type != "cpu":
                raise ValueError(f"batch is on {batch.features.device}, the model on the CPU")
            if w.encoder == "seq" and batch.mask.shape[0] >= SEQ_TORCH_SPECS:
                if isinstance(batch, SequenceBatch):
                    batch = SequenceInput(*(torch.from_numpy(a) for a in (batch.features, batch.lengths, batch.mask)))
                with torch.no_grad():
                    enc = tuple(t.numpy() for t in _torch_memory(model.encoder(batch)))
            else:
                enc = _ENCODERS[w.encoder](w, batch)
            if enc[0].shape[0] * k <= NUMPY_ROWS:
                controls, states = _decode_numpy(w, system, *enc, k)
                if numpy:
                    return FastResult(controls, states)
                return FastResult(torch.from_numpy(controls), torch.from_numpy(states))
            enc = tuple(torch.from_numpy(np.ascontiguousarray(a)) for a in enc)
        else:
            if not isinstance(batch, kinds[0]):
                raise ValueError(f"a model on {self._device} takes model.prepare's {kinds[0].__name__}")
            with torch.no_grad():
                enc = _torch_memory(model.encoder(batch))
        if self._tw is None:
            self._tw = _TorchWeights(w, self._device)
        with torch.no_grad():
            controls, states = _decode_torch(w, self._tw, system, self._torch_math, *enc, k)
        if numpy:
            return FastResult(controls.cpu().numpy(), states.cpu().numpy())
        return FastResult(controls, states)


_CACHE: "weakref.WeakKeyDictionary[STLController, FastRollout]" = weakref.WeakKeyDictionary()


def fast_rollout(model: STLController) -> FastRollout:
    """The model's :class:`FastRollout`, built on first use and kept while the model lives
    (it rebuilds itself when the weights change in place)."""
    fast = _CACHE.get(model)
    if fast is None:
        fast = _CACHE[model] = FastRollout(model)
    return fast
