"""The controller's weights rearranged once for :mod:`neural.fast` (every rewriting is exact up
to float rounding; the package docstring lists them), as numpy arrays or as tensors."""

from __future__ import annotations

import math

import numpy as np
import torch

import neural.fast as nf  # the thresholds, read at use: setting neural.fast.NO_SHIFT_BOUND reaches here
from control.systems import Unicycle, math_for
from neural.encoders.gnn import GraphEncoder
from neural.encoders.sequential import SequentialEncoder
from neural.encoders.treelstm import TreeLSTMEncoder
from neural.encoding import NUM_RELATIONS
from neural.fast.kernels import aligned
from neural.model import STLController

#: A 0-d array: numpy ops on it cost half what they cost on a Python float (no conversion).
_HALF = np.array(0.5, np.float32)


def _np(t: torch.Tensor) -> np.ndarray:
    return t.detach().to("cpu", torch.float32).numpy().astype(np.float64)  # rearranged in float64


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
        self.H, self.L, self.T = cfg.decoder_hidden, cfg.decoder_layers, model.problem.T
        self.m, self.n, self.F = system.control_dim, system.state_dim, model.feature_dim
        # the unicycle's phi = (q_x / s, q_y / s, sin x_2, cos x_2) is written out in the decoders; any
        # other system's is its own ``features`` map, called on the rows' states at every step
        self.unicycle = isinstance(system, Unicycle)
        self.system, self.workspace = system, tuple(model.problem.workspace)
        self._decoder_layers(model)
        self._top(model)
        enc = model.encoder
        if isinstance(enc, TreeLSTMEncoder):
            self._tree(enc)
        elif isinstance(enc, GraphEncoder):
            self._gnn(enc)
        elif isinstance(enc, SequentialEncoder):
            self._seq(enc)
        else:
            raise ValueError(f"the fast path knows the tree, gnn and seq encoders, not {type(enc).__name__}")

    def _decoder_layers(self, model: STLController) -> None:
        cfg, H, L = model.cfg, self.H, self.L
        hs = model.encoder.out_dim
        # ---- decoder layer 0: input [phi(x) (F), s (Hs), t/T?, e_k?] ----
        c0 = model.cells[0]
        w_ih, w_hh = _lstm_rows(_np(c0.weight_ih), H), _lstm_rows(_np(c0.weight_hh), H)
        w_feat = w_ih[:, :self.F].copy()
        if self.unicycle:  # phi = (q_x / s, q_y / s, sin, cos): the buffer holds (q_x, q_y, sin, cos)
            w_feat[:, :2] /= model.problem.workspace[1] - model.problem.workspace[0]
        col = self.F
        self.w_spec = aligned(w_ih[:, col:col + hs].T)  # (Hs, 4H)
        self.b0 = aligned(_lstm_rows(_np(c0.bias_ih) + _np(c0.bias_hh), H))
        col += hs
        w_time = None
        if cfg.time_input:
            w_time = w_ih[:, col:col + 1]
            col += 1
        self.emb = None  # (K, 4H): hypothesis j's part of layer 0's input projection
        if model.hypothesis_embedding is not None:
            self.emb = aligned(_np(model.hypothesis_embedding) @ w_ih[:, col:col + cfg.hypothesis_dim].T)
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
            (0, self.h_at[0] + H, aligned(np.concatenate(first, 1).T), None)]
        for i in range(1, L):
            c = model.cells[i]
            w = np.concatenate([_lstm_rows(_np(c.weight_ih), H), _lstm_rows(_np(c.weight_hh), H)], 1).T
            b = _lstm_rows(_np(c.bias_ih) + _np(c.bias_hh), H)
            if i == L - 1:  # the trailing 1 follows h_{L-1}: the bias rides in the matmul
                self.layers.append((self.h_at[i - 1], self.width, aligned(np.concatenate([w, b[None]], 0)), None))
            else:
                self.layers.append((self.h_at[i - 1], self.h_at[i] + H, aligned(w), aligned(b)))

    def _top(self, model: STLController) -> None:
        # ---- top: [h_{L-1}, 1] @ [[W2_h^T, W3^T], [b2, 0]] -> (pre-control h part, next query) ----
        H = self.H
        w_out, b_out = _np(model.out.weight), _np(model.out.bias)  # (m, H [+ Hs]), (m,)
        self.attention = model.attention is not None
        top, top_b = [w_out[:, :H].T], [b_out]
        if self.attention:
            att = model.attention
            self.A = att.w3.weight.shape[0]
            top.append(_np(att.w3.weight).T)
            top_b.append(np.zeros(self.A))
            # per node: [W4 h_j + b4 (A), W2_z h_j (m)]
            self.w_mem = aligned(np.concatenate([_np(att.w4.weight).T, w_out[:, H:].T], 1))
            self.b_mem = aligned(np.concatenate([_np(att.w4.bias), np.zeros(self.m)]))
            self.w_score = aligned(_np(att.w.weight)[0])  # (A,)
            self.shift = float(np.abs(self.w_score).sum()) > nf.NO_SHIFT_BOUND
        self.w_top = aligned(np.concatenate([np.concatenate(top, 1), np.concatenate(top_b)[None]], 0))
        u_min, u_max = _np(model.u_min), _np(model.u_max)
        self.u_scale, self.u_mid = aligned((u_max - u_min) / 2), aligned((u_max + u_min) / 2)
        self.x0 = aligned(_np(model.x0))
        x0 = [float(v) for v in self.x0]
        self.x0_phi = np.asarray((x0[0], x0[1], math.sin(x0[2]), math.cos(x0[2])) if self.unicycle
                                 else self.system.features(x0, self.workspace, math_for("numpy")), np.float32)

    def _tree(self, enc: TreeLSTMEncoder) -> None:
        self.encoder, He = "tree", enc.hidden
        w_emb, b_emb = _np(enc.embed.weight), _np(enc.embed.bias)
        w_in = np.concatenate([_tree_rows(_np(enc.input_iou.weight), He), 0.5 * _np(enc.input_forget.weight)], 0)
        b_in = np.concatenate([_tree_rows(_np(enc.input_iou.bias), He), 0.5 * _np(enc.input_forget.bias)])
        self.tree_in = aligned((w_in @ w_emb).T)  # (14, 4He) [i/2, o/2, u, f/2], the embedding folded in
        self.tree_in_b = aligned(w_in @ b_emb + b_in)
        self.tree_forget = aligned(0.5 * _np(enc.child_forget.weight).T)  # (He, He)
        u_iou = _tree_rows(_np(enc.child_iou.weight), He).T  # (He, 3He)
        rel = _np(enc.child_relation)  # (R, He, He): the message of a child under r is h_k @ W_r
        c_rel = [rel[r] @ u_iou for r in range(rel.shape[0])]
        self.tree_plain = aligned(c_rel[0])  # every edge takes W_plain U_iou ...
        self.tree_other = [aligned(c - c_rel[0]) for c in c_rel]  # ... and an until operand this on top
        self.He = He

    def _gnn(self, enc: GraphEncoder) -> None:
        self.encoder, He = "gnn", enc.hidden
        if enc.activation is not torch.tanh:
            raise ValueError("the fast path knows the GNN with tanh only")
        self.gnn_embed, self.gnn_embed_b = aligned(_np(enc.embed.weight).T), aligned(_np(enc.embed.bias))
        w_rel, w_self = _np(enc.relation.weight), _np(enc.self_loop.weight)  # (R*He, 2He), (He, 2He)
        # dense: [W_{r,3} hbar for every r | W_2 hbar] of every node, split into hbar's halves
        w = np.concatenate([w_rel, w_self], 0).T
        self.gnn_w0, self.gnn_wh = aligned(w[:He]), aligned(w[He:])
        self.gnn_b = aligned(np.concatenate([np.zeros(NUM_RELATIONS * He), _np(enc.self_loop.bias)]))
        # sparse: per relation, and the self loop alone
        self.gnn_rel0 = [aligned(w_rel[r * He:(r + 1) * He, :He].T) for r in range(NUM_RELATIONS)]
        self.gnn_relh = [aligned(w_rel[r * He:(r + 1) * He, He:].T) for r in range(NUM_RELATIONS)]
        self.gnn_self0, self.gnn_selfh = aligned(w_self[:, :He].T), aligned(w_self[:, He:].T)
        self.gnn_self_b = aligned(_np(enc.self_loop.bias))
        w_pool = _np(enc.pool.weight)
        self.gnn_pool0, self.gnn_poolh = aligned(w_pool[:, :He].T), aligned(w_pool[:, He:].T)
        self.gnn_pool_b = aligned(_np(enc.pool.bias))
        self.gnn_steps = enc.steps
        self.He = He

    def _seq(self, enc: SequentialEncoder) -> None:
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
            self.seq_layers.append(aligned(np.concatenate([w_ih, b[:, None], w_hh], 1).T))
        self.He = He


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
        self.x0_phi = t(w.x0_phi)
