"""The Tree-LSTM controller's whole rollout as compiled loops (numba), for few rows.

At batch 1 the numpy path of :mod:`neural.fast` is some hundreds of tiny operations, each ~1 us
of numpy overhead for a few hundred multiply-adds. Here the encoder
(:func:`neural.fast.jit_encode._encode`) and the decoder with its attention and the unicycle's
step (:func:`_rollout`) are two native loop nests
on the same rearranged weights (:class:`neural.fast.weights._Weights`), one compiled call
(:func:`_encode_rollout`) on one buffer and one integer array of them (:class:`JitWeights`): numba's
dispatch costs ~0.1 us an argument, ~1.7 us for these 14 against ~6 for two calls of 14 and 35.
The arithmetic is the numpy path's, except that

* on a host whose BLAS is slow for a few rows (:func:`neural.fast.kernels.product_choice` decides
  by the BLAS core the host runs, never by timing), every product of 2 to ``SMALL_DOT`` rows by a weight matrix is
  :func:`_dot`, dot products on the transposed weights 2 outputs by 4 rows at a time (on the AMD
  EPYC hosts: 3 rows of 128 x 384 in 4 us, where OpenBLAS's sgemm took 25), and a decoder's first
  layer (few inputs, many outputs) adds weight rows into 4 output rows at a time
  (:func:`_axpy`); elsewhere (an Intel Xeon with AVX-512) BLAS takes them all;
* every weight array starts on a cache line (:func:`neural.fast.kernels.packed`): there, OpenBLAS's
  sgemm of 8 rows took twice as long on weights 16 bytes off one, as numpy leaves them (the 64
  hypotheses of the 64-unit models behind an early exit at 8: 1.65-1.78x the K = 1 latency
  interleaved, against 1.91-2.10x with the same weights 16 bytes off);
* tanh is a rational fit in float32 (:func:`neural.fast.kernels._tanh32`, within 3.1e-7) that
  vectorises where libm's does not, 8 lanes wide: each decoder layer's gates, cells and outputs in
  one pass per row (the 64-unit decoder 1.15x faster at 8 and 16 rows than with the fit in float64
  and three passes, side by side; the rollouts within 6e-6), the attention's scores and the
  Tree-LSTM's gates and cells (the Tree-LSTM at 1000 specs 16.8 against 19.3 ms with the float64
  fit, at batch 1 31 against 33 us; the rollouts within 2e-7);
* the decoder takes up to :data:`BLOCK` rows side by side: each layer, and the output map, is one
  product on the block's rows, and the attention memory of all nodes one product; above
  ``SMALL_DOT`` specs the spec vectors' layer-0 part is one product too;
* the attention's softmax sums over the formula's own nodes only (the padded ones have weight
  0 there too) and, when it shifts the scores, by their maximum over those nodes;
* the state is stepped in float64, as the numpy path's Python-float rows are;
* every array the two take lives in one workspace (:func:`neural.fast.kernels._take`), which
  each thread keeps for its next call (:data:`KEEP_WORDS`). Fresh memory is paged in on first
  touch, and page faults are costly on the AMD EPYC virtual machines. There, at 1000 specs, the
  Tree-LSTM took 37 ms on new arrays against 22 ms with malloc set to keep its freed memory, in
  the same process.

Hot loops index flat or 2-d buffers and never slice (a numba view in a loop costs more than the
products it feeds; views only hand a level's or a block's rows to BLAS), and every computed offset
in them is unsigned (:data:`neural.fast.kernels.U`): numba checks a signed index for wrap-around
element by element, which kept those loops from vectorising (the Tree-LSTM at batch 1 31 against
59 us; the 64-unit decoder's 16 rows 460 against 685 us; the same arithmetic, within 2e-6 after
16 steps). ``tests/neural/test_fast.py`` holds this path to the model's own rollout and
to the numpy path. numba is optional: without it (:data:`AVAILABLE` False) the numpy path runs.
The first call in a process compiles (about 18 s here) or loads numba's on-disk cache (about 0.5 s).
"""
from __future__ import annotations

import threading
from typing import Any

import numpy as np

from neural.encoders.treelstm import RELATION_ROW, bad_relations

# AVAILABLE, SMALL_DOT, _tanh_all, _product_all and small_products are read from here too
from neural.fast.jit_encode import _encode, _encode_words, _plan
from neural.fast.kernels import (  # noqa: F401
    _F32,
    ALIGN,
    AVAILABLE,
    LINE,
    SMALL_DOT,
    U,
    _inline,
    _jit,
    _product,
    _product_all,
    _take,
    _tanh32,
    _tanh_all,
    _view1,
    _view2,
    _view3,
    packed,
    small_products,
)

#: Rows decoded side by side (one read of each weight row serves them all): up to SMALL_DOT of them
#: by the few-row kernels, more by BLAS (at 1000 specs the decoder took 18 against 24 ms with blocks
#: of 16, 20 with 64; at 64 rows 1.2 against 1.5 ms). numba compiles this and SMALL_DOT in as
#: constants: a change takes effect in a fresh process only.
BLOCK = 128


# over 80 lines on purpose: one compiled loop nest (numba), where every split would be a call per step
@_jit
def _rollout(h: np.ndarray, roots: np.ndarray, index: np.ndarray, mask: np.ndarray, k: int,
             w_spec: np.ndarray, b0: np.ndarray, emb: np.ndarray, w0: np.ndarray, lo0: int, w1: np.ndarray,
             lo1: int, layer_h: np.ndarray, hid: int, w_top: np.ndarray, top_lo: int, w_mem: np.ndarray,
             b_mem: np.ndarray, w_score: np.ndarray, attention: bool, shift: bool, width: int, phi: int,
             time_col: int, steps: int, u_scale: np.ndarray, u_mid: np.ndarray, x0: np.ndarray,
             w0_t: np.ndarray, w1_t: np.ndarray, w_top_t: np.ndarray, w_mem_t: np.ndarray,
             dt: float, small: bool, work: np.ndarray, at: int) -> tuple[np.ndarray, np.ndarray]:
    """controls (B*k, T, 2), states (B*k, T+1, 3) of a unicycle controller with two decoder
    layers (row b*k + j spec b's hypothesis j); ``emb`` (K, 4H), empty for one hypothesis; ``*_t``
    the weights transposed and ``small`` for :func:`_product`; the per-node and per-spec arrays in
    ``work`` from word ``at`` (:func:`_rollout_words` of them)."""
    bsz, nmax, he = roots.shape[0], index.shape[1], h.shape[1]
    rows = bsz * k
    m = u_scale.shape[0]
    a = w_score.shape[0]
    nq = w_top.shape[1]
    g4 = 4 * hid
    am = a + m
    mu, tb = U(m), U(top_lo)  # unsigned offsets (kernels.U)
    half32 = _F32(0.5)
    controls = np.empty((rows, steps, m), np.float32)
    states = np.empty((rows, steps + 1, 3), np.float32)
    # per spec: its nodes' [W4 h_j + b4 (A), W2_z h_j (m)] and its spec vector's part of layer 0
    count = np.zeros(bsz, np.int64)
    sel = np.empty((bsz, nmax), np.int64)  # spec b's nodes (its mask's), in order: their rows of h and mem
    mem, at = _take(work, at, (h.shape[0] if attention else 0) * am)
    spec, at = _take(work, at, bsz * g4)
    mem, spec = mem.reshape((h.shape[0] if attention else 0, am)), spec.reshape((bsz, g4))
    if bsz > SMALL_DOT:  # many specs: their roots' h gathered, one product, then the bias
        hroot = _take(work, at, bsz * he)[0].reshape((bsz, he))
        for b in range(bsz):
            for i in range(U(he)):
                hroot[b, i] = h[roots[b], i]
        np.dot(hroot, w_spec, spec)
        for b in range(bsz):
            for o in range(U(g4)):
                spec[b, o] += b0[o]
    else:  # few: the bias, then each root's h row by row
        for b in range(bsz):
            for o in range(g4):
                spec[b, o] = b0[o]
            for i in range(he):
                xi = h[roots[b], i]
                for o in range(g4):
                    spec[b, o] += xi * w_spec[i, o]
    for b in range(bsz):
        for p in range(nmax):
            if mask[b, p]:
                sel[b, count[b]] = index[b, p]
                count[b] += 1
    if attention:  # one product for every node's memory row (am = A + m columns: short loops)
        _product(h, h.shape[0], w_mem, w_mem_t, mem, small)
        for q in range(h.shape[0]):
            for o in range(am):
                mem[q, o] += b_mem[o]
    blk = min(BLOCK, max(rows, 1))
    base = np.empty((blk, g4), np.float32)
    g = np.empty((blk, g4), np.float32)
    z = np.zeros((blk, width), np.float32)
    cells = np.zeros((blk, 2 * hid), np.float32)
    hq = np.zeros((blk, nq), np.float32)
    nd = np.empty((blk, m + 1), np.float32)
    scores = np.empty(nmax, np.float64)
    xs = np.empty((blk, 3), np.float64)
    zin0 = np.empty((blk, w0.shape[0]), np.float32)  # contiguous copies of each layer's inputs
    zin1 = np.empty((blk, w1.shape[0]), np.float32)
    ztop = np.empty((blk, w_top.shape[0]), np.float32)
    for start in range(0, rows, blk):
        nb = min(blk, rows - start)
        for rr in range(nb):
            r = start + rr
            b, j = r // k, r % k
            for o in range(g4):
                base[rr, o] = spec[b, o] + (emb[j, o] if emb.shape[0] > 0 else 0.0)
            for o in range(width):
                z[rr, o] = 0.0
            z[rr, 0] = 1.0
            z[rr, width - 1] = 1.0
            xs[rr, 0], xs[rr, 1], xs[rr, 2] = float(x0[0]), float(x0[1]), float(x0[2])
            z[rr, phi] = xs[rr, 0]
            z[rr, phi + 1] = xs[rr, 1]
            z[rr, phi + 2] = np.sin(xs[rr, 2])
            z[rr, phi + 3] = np.cos(xs[rr, 2])
            states[r, 0, 0], states[r, 0, 1], states[r, 0, 2] = xs[rr, 0], xs[rr, 1], xs[rr, 2]
            for o in range(2 * hid):
                cells[rr, o] = 0.0
            for o in range(nq):
                hq[rr, o] = 0.0
        for t in range(steps):
            if time_col >= 0:
                for rr in range(nb):
                    z[rr, time_col] = t / steps
            for layer in range(2):
                wl, wl_t = (w0, w0_t) if layer == 0 else (w1, w1_t)
                lo = lo0 if layer == 0 else lo1
                zin = zin0 if layer == 0 else zin1  # a contiguous copy of the layer's inputs
                lb = U(lo)
                for rr in range(nb):
                    for i in range(U(wl.shape[0])):
                        zin[rr, i] = z[rr, lb + i]
                _product(zin, nb, wl, wl_t, g, small)
                cb, hb = U(layer * hid), U(layer_h[layer])  # unsigned: see kernels.U
                u1, u2, u3 = U(hid), U(2 * hid), U(3 * hid)
                for rr in range(nb):  # gates [o, i, f, g], the sigmoid ones halved
                    if layer == 0:
                        for o in range(g4):
                            g[rr, o] = _tanh32(g[rr, o] + base[rr, o])
                    else:
                        for o in range(g4):
                            g[rr, o] = _tanh32(g[rr, o])
                    for o in range(u1):
                        cv = ((half32 * g[rr, u2 + o] + half32) * cells[rr, cb + o]
                              + (half32 * g[rr, u1 + o] + half32) * g[rr, u3 + o])
                        cells[rr, cb + o] = cv
                        z[rr, hb + o] = (half32 * g[rr, o] + half32) * _tanh32(cv)
            if attention:  # with the query h~_{t-1}, still in hq
                for rr in range(nb):
                    b = (start + rr) // k
                    top = -np.inf
                    for p in range(count[b]):
                        q0 = sel[b, p]
                        s = _F32(0.0)
                        for q in range(U(a)):
                            s += _tanh32(mem[q0, q] + hq[rr, mu + q]) * w_score[q]
                        scores[p] = s
                        top = max(top, s)
                    for q in range(m + 1):
                        nd[rr, q] = 0.0
                    for p in range(count[b]):
                        e = np.exp(scores[p] - top) if shift else np.exp(scores[p])
                        for q in range(m):
                            nd[rr, q] += e * mem[sel[b, p], a + q]
                        nd[rr, m] += e
            for rr in range(nb):
                for i in range(U(w_top.shape[0])):
                    ztop[rr, i] = z[rr, tb + i]
            _product(ztop, nb, w_top, w_top_t, hq, small)
            for rr in range(nb):
                r = start + rr
                if attention:
                    u0 = u_mid[0] + u_scale[0] * np.tanh(hq[rr, 0] + nd[rr, 0] / nd[rr, m])
                    u1 = u_mid[1] + u_scale[1] * np.tanh(hq[rr, 1] + nd[rr, 1] / nd[rr, m])
                else:
                    u0 = u_mid[0] + u_scale[0] * np.tanh(hq[rr, 0])
                    u1 = u_mid[1] + u_scale[1] * np.tanh(hq[rr, 1])
                controls[r, t, 0], controls[r, t, 1] = u0, u1
                v, om = float(u0), float(u1)  # control.systems.Unicycle.step, written out
                qx, qy, th = xs[rr, 0], xs[rr, 1], xs[rr, 2]
                half = om * (dt / 2)
                chord = v * dt * (np.sin(half) / half if half != 0.0 else 1.0)
                qx, qy, th = qx + chord * np.cos(th + half), qy + chord * np.sin(th + half), th + om * dt
                xs[rr, 0], xs[rr, 1], xs[rr, 2] = qx, qy, th
                states[r, t + 1, 0], states[r, t + 1, 1], states[r, t + 1, 2] = qx, qy, th
                z[rr, phi] = qx
                z[rr, phi + 1] = qy
                z[rr, phi + 2] = np.sin(th)
                z[rr, phi + 3] = np.cos(th)
    return controls, states


@_inline
def _rollout_words(n: int, he: int, bsz: int, g4: int, am: int, attention: bool) -> int:
    """The float32 words of :func:`_rollout`'s arrays in a workspace."""
    return (n * am if attention else 0) + bsz * g4 + (bsz * he if bsz > SMALL_DOT else 0) + 3 * LINE


#: Where each of :class:`JitWeights`' arrays is in its buffer (``table``'s row): one name per array, for
#: both the packing and :func:`_encode_rollout`'s reading (numba compiles them in as constants).
(_IOU, _F, _IN_B, _FORGET, _PLAIN, _OTHER, _FORGET_T, _PLAIN_T,  # the Tree-LSTM's
 _SPEC, _B0, _EMB, _W0, _W1, _TOP, _MEM, _B_MEM, _SCORE, _U_SCALE, _U_MID, _X0, _W0_T, _W1_T, _TOP_T,
 _MEM_T) = range(24)  # the decoder's
#: ... and each of its integers in ``dims``
_LO0, _LO1, _H_AT, _HID, _TOP_LO, _ATTENTION, _SHIFT, _WIDTH, _PHI, _TIME, _STEPS = 0, 1, 2, 4, 5, 6, 7, 8, 9, 10, 11


@_jit
def _encode_rollout(feats: np.ndarray, child: np.ndarray, edge_parent: np.ndarray, relation: np.ndarray,
                    roots: np.ndarray, index: np.ndarray, mask: np.ndarray, k: int, relation_row: np.ndarray,
                    buf: np.ndarray, table: np.ndarray, dims: np.ndarray, dt: float, small: bool,
                    work: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool, np.ndarray]:
    """:func:`_encode`, then :func:`_rollout` on its h: (controls, states, True, the workspace), or empty
    arrays and False where a relation has no row of W_r; the weights :class:`JitWeights`' (``buf`` read
    by ``table``, ``dims``). The two take their arrays from ``work`` (float32, from a cache line), or
    from a new one where it is too small: the one used is returned, for the next call."""
    n = feats.shape[0]
    parent, row, order, start, slot, s1, mx, until = _plan(child, edge_parent, relation, relation_row, n)
    if parent.shape[0] != n:
        return np.zeros((0, 0, 0), np.float32), np.zeros((0, 0, 0), np.float32), False, work
    he, am = table[_FORGET, 1], table[_MEM, 2]  # tree_forget (He, He), w_mem (He, A + m)
    need = (_encode_words(n, he, s1, mx, until)
            + _rollout_words(n, he, roots.shape[0], table[_B0, 1], am, dims[_ATTENTION] != 0))
    if work.shape[0] < need + LINE:  # room to start on a cache line, wherever the buffer starts
        work = np.empty(need + LINE, np.float32)
    at = (-work.ctypes.data % ALIGN) // 4  # the first cache line
    h, at = _encode(feats, parent, row, order, start, slot, s1, mx, until, _view2(buf, table, _IOU),
                    _view2(buf, table, _F), _view1(buf, table, _IN_B), _view2(buf, table, _FORGET),
                    _view2(buf, table, _PLAIN), _view3(buf, table, _OTHER), _view2(buf, table, _FORGET_T),
                    _view2(buf, table, _PLAIN_T), small, work, at)
    controls, states = _rollout(
        h, roots, index, mask, k, _view2(buf, table, _SPEC), _view1(buf, table, _B0), _view2(buf, table, _EMB),
        _view2(buf, table, _W0), dims[_LO0], _view2(buf, table, _W1), dims[_LO1], dims[_H_AT:_H_AT + 2],
        dims[_HID], _view2(buf, table, _TOP), dims[_TOP_LO], _view2(buf, table, _MEM), _view1(buf, table, _B_MEM),
        _view1(buf, table, _SCORE), dims[_ATTENTION] != 0, dims[_SHIFT] != 0, dims[_WIDTH], dims[_PHI],
        dims[_TIME], dims[_STEPS], _view1(buf, table, _U_SCALE), _view1(buf, table, _U_MID),
        _view1(buf, table, _X0), _view2(buf, table, _W0_T), _view2(buf, table, _W1_T), _view2(buf, table, _TOP_T),
        _view2(buf, table, _MEM_T), dt, small, work, at)
    return controls, states, True, work


class JitWeights:
    """:func:`_encode_rollout`'s weights from a ``_Weights`` and the step ``dt``, gathered once: the arrays in
    one buffer (``arrays`` their views there, :func:`neural.fast.kernels.packed`), the integers in ``dims``."""

    def __init__(self, w: Any, dt: float) -> None:
        other = np.stack(w.tree_other) if w.tree_other else np.zeros((1,) + w.tree_plain.shape, np.float32)
        he3 = 3 * w.tree_forget.shape[0]  # the input projection's [i, o, u] and f columns apart
        (lo0, _, w0, _), (lo1, _, w1, _) = w.layers
        emb = w.emb if w.emb is not None else np.zeros((0, 4 * w.H), np.float32)
        if w.attention:
            w_mem, b_mem, w_score, shift = w.w_mem, w.b_mem, w.w_score, w.shift
        else:
            w_mem, b_mem, w_score, shift = np.zeros((w.He, w.m)), np.zeros(w.m), np.zeros(0), False
        arrays = {
            _IOU: w.tree_in[:, :he3], _F: w.tree_in[:, he3:], _IN_B: w.tree_in_b, _FORGET: w.tree_forget,
            _PLAIN: w.tree_plain, _OTHER: other, _FORGET_T: w.tree_forget.T, _PLAIN_T: w.tree_plain.T,
            _SPEC: w.w_spec, _B0: w.b0, _EMB: emb, _W0: w0, _W1: w1, _TOP: w.w_top, _MEM: w_mem, _B_MEM: b_mem,
            _SCORE: w_score, _U_SCALE: w.u_scale, _U_MID: w.u_mid, _X0: w.x0, _W0_T: w0.T, _W1_T: w1.T,
            _TOP_T: w.w_top.T, _MEM_T: w_mem.T}
        self.buf, self.table, self.arrays = packed([arrays[i] for i in range(len(arrays))])
        dims = {_LO0: lo0, _LO1: lo1, _H_AT: w.h_at[0], _H_AT + 1: w.h_at[1], _HID: w.H, _TOP_LO: w.h_at[-1],
                _ATTENTION: w.attention, _SHIFT: shift, _WIDTH: w.width, _PHI: w.phi,
                _TIME: -1 if w.time_col is None else w.time_col, _STEPS: w.T}
        self.dims = np.array([dims[i] for i in range(len(dims))], np.int64)
        self.dt = float(dt)


#: The largest workspace (float32 words: 64 MB) a thread keeps for its next compiled rollout. Fresh
#: memory of that size costs page faults on every call (at 1000 specs the Tree-LSTM took 37 against 22
#: ms with its arrays kept in the process's heap); kept, it is written over. A larger one is dropped.
KEEP_WORDS = 16 * 2**20
_WORK = threading.local()  # .buf: this thread's workspace (threads that roll out at once need their own)
_NO_WORK = np.zeros(0, np.float32)


def rollout_tree(args: JitWeights, batch: Any, k: int, small: bool) -> tuple[np.ndarray, np.ndarray]:
    """controls (B*k, T, 2), states (B*k, T+1, 3) float32 of a tree controller on ``neural.encoding``'s TreeBatch
    (:func:`supports`); ``small``: few-row products by :func:`_dot` / :func:`_axpy` (:func:`small_products`)."""
    work = getattr(_WORK, "buf", _NO_WORK)
    controls, states, ok, used = _encode_rollout(batch.features, batch.child, batch.parent, batch.relation,
                                                 batch.root, batch.node_index, batch.node_mask, k, RELATION_ROW,
                                                 args.buf, args.table, args.dims, args.dt, small, work)
    if used is not work and used.size <= KEEP_WORDS:
        _WORK.buf = used
    if not ok:  # a relation the Tree-LSTM has no row for
        raise bad_relations(batch.relation)
    return controls, states


def supports(w: Any) -> bool:
    """Whether :func:`rollout_tree` rolls this controller out: numba present, a tree encoder,
    two decoder layers, the unicycle (its step and features are written into :func:`_rollout`)."""
    return AVAILABLE and w.encoder == "tree" and len(w.layers) == 2 and w.unicycle
