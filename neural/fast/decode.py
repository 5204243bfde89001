"""The decoders of :mod:`neural.fast`: the fused rollout on :class:`_Weights` in numpy (up to
``neural.fast.NUMPY_ROWS`` rows on the CPU; in torch for more rows and other devices,
:mod:`neural.fast.decode_torch`). Both take
the encoders' (summary (B, He), nodes (M, He), index (B, Nmax), mask (B, Nmax)) and give
controls (B*k, T, m) and states (B*k, T+1, n), row b*k + j spec b's hypothesis j."""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Any, NamedTuple

import numpy as np

import neural.fast as nf  # the thresholds, read at call time: setting neural.fast.SCALAR_ROWS reaches here
from control.systems import math_for
from neural.fast.weights import _HALF, _Weights


def _scalar_sinc(z: float) -> float:
    return math.sin(z) / z if z != 0.0 else 1.0


#: ``control.systems`` math on Python floats (the unnormalised sinc, as the other namespaces).
SCALAR_MATH = SimpleNamespace(sin=math.sin, cos=math.cos, sinc=_scalar_sinc)
_NUMPY_MATH = math_for("numpy")


# ------------------------------------------------------------- numpy ----


def _rows(w: _Weights, summary: np.ndarray, index: np.ndarray, mask: np.ndarray,
          k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """base (B*k, 4H): s's part of layer 0's projection, both biases and hypothesis j's
    embedding part; index and mask repeated to the B*k rows."""
    base = summary @ w.w_spec
    base += w.b0
    if w.emb is not None:
        bsz = base.shape[0]
        base = np.repeat(base, k, 0)
        base += np.tile(w.emb[:k], (bsz, 1))
        index, mask = np.repeat(index, k, 0), np.repeat(mask, k, 0)
    return base, index, mask


def _buffer(w: _Weights, rows: int) -> np.ndarray:
    """Z = [1, t/T?, phi(x_0), h_0 .. h_{L-1} (zeros), 1] per row (rows, width)."""
    phi = w.phi
    z = np.zeros((rows, w.width), np.float32)
    z[:, 0] = 1.0
    z[:, -1] = 1.0
    z[:, phi:phi + w.F] = w.x0_phi
    return z


def _layer_views(w: _Weights, z: np.ndarray, base: np.ndarray, one: bool) -> tuple[list[tuple], np.ndarray | None]:
    """Per decoder layer its input slice of Z, weights and gate buffers as views, in the order
    the step loop unpacks them; and the many-row loop's scratch (rows, H) (None for one row)."""
    H, rows = w.H, z.shape[0]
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
        return layers, None
    # contiguous (rows, 4H) gates, so np.dot can write them
    for i, (lo, hi, wmat, add) in enumerate(w.layers):
        g = np.zeros((rows, 4 * H), np.float32)
        layers.append((z[:, lo:hi], wmat, base if i == 0 else add, g, g[:, :3 * H], g[:, :H], g[:, H:2 * H],
                       g[:, 2 * H:3 * H], g[:, 3 * H:], np.zeros((rows, H), np.float32),
                       z[:, w.h_at[i]:w.h_at[i] + H]))
    return layers, np.empty((rows, H), np.float32)


def _top_views(w: _Weights, z: np.ndarray, one: bool) -> tuple[np.ndarray | None, np.ndarray, np.ndarray, np.ndarray]:
    """(buf, hq, nd, top_in): hq = [pre-control h part (m), next query (A)], nd = sum_j e_j
    [W2_z h_j (m), 1]; for one row side by side in buf, so the float tail reads both with one
    tolist (buf None otherwise); top_in = Z's [h_{L-1}, 1]."""
    nq, m = w.w_top.shape[1], w.m
    if one:
        buf = np.zeros(nq + m + 1, np.float32)
        return buf, buf[:nq], buf[nq:], z[0, w.h_at[-1]:]
    rows = z.shape[0]
    return None, np.zeros((rows, nq), np.float32), np.zeros((rows, m + 1), np.float32), z[:, w.h_at[-1]:]


def _attention_views(w: _Weights, nodes: np.ndarray, index: np.ndarray, mask: np.ndarray, hq: np.ndarray,
                     nd: np.ndarray, one: bool) -> tuple[Any, ...]:
    """(keys, kb, sc, memaug, query, sc3, nd3): keys W4 h_j + b4 (rows, N, A), the masked memory
    [W2_z h_j, 1] (rows, N, m+1), scratch, and the query and 3-d views the loop writes through
    (for one row 1-d / 2-d views, sc3 and nd3 None)."""
    m, rows = w.m, index.shape[0]
    proj = nodes @ w.w_mem
    proj += w.b_mem  # (M, A + m)
    A, nn_ = w.A, index.shape[1]
    keys = proj[index, :A]  # (rows, N, A)
    memaug = np.empty((rows, nn_, m + 1), np.float32)
    np.multiply(proj[index, A:], mask[..., None], out=memaug[..., :m])
    memaug[..., m] = mask
    kb = np.empty_like(keys)
    sc = np.empty((rows, nn_), np.float32)
    if one:
        return keys[0], kb[0], sc[0], memaug[0], hq[m:], None, None
    return keys, kb, sc, memaug, hq[:, None, m:], sc[:, None, :], nd[:, None, :]


def _lstm_rows(layers: list[tuple], tmp: np.ndarray) -> None:
    """One step of every decoder layer on many rows (the views of :func:`_layer_views`): each
    layer's gates from its slice of Z, its cell state and its h, written back into Z."""
    tanh, multiply = np.tanh, np.multiply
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


def _attend(w: _Weights, keys: np.ndarray, kb: np.ndarray, sc: np.ndarray, query: np.ndarray) -> None:
    """The attention's unnormalised weights exp(w . tanh(keys + query)) into ``sc``."""
    np.add(keys, query, out=kb)
    np.tanh(kb, out=kb)
    np.dot(kb, w.w_score, out=sc)
    if w.shift:
        sc -= sc.max(-1, keepdims=True)
    np.exp(sc, out=sc)


def _controls(w: _Weights, hq: np.ndarray, nd: np.ndarray, out: np.ndarray) -> None:
    """The bounded controls (rows, m) into ``out`` from the top layer's output part of ``hq`` and,
    with attention, the context's numerator and denominator ``nd``."""
    m = w.m
    if w.attention:
        pre = nd[:, :m] / nd[:, m:]
        pre += hq[:, :m]
    else:
        pre = hq[:, :m].copy()
    np.tanh(pre, out=pre)
    np.multiply(pre, w.u_scale, out=out)
    out += w.u_mid


def _starts(w: _Weights, system: Any, x0: np.ndarray | None, k: int, z: np.ndarray) -> np.ndarray:
    """(rows, n) float32 each row's start (spec b's on rows b*k .. b*k + k - 1), its features written
    into Z where the specs have their own (the problem's x0 is already there: :func:`_buffer`)."""
    rows = z.shape[0]
    if x0 is None:
        return np.broadcast_to(np.asarray(w.x0, np.float32), (rows, w.n))
    start = np.repeat(np.asarray(x0, np.float32), k, 0)
    _features(w, system, start, z)
    return start


def _features(w: _Weights, system: Any, states: np.ndarray, z: np.ndarray) -> None:
    """phi of states (rows, n) into Z's feature columns (the unicycle's written out: q_x, q_y, sin,
    cos; its scaling lives in the weights)."""
    phi = w.phi
    if w.unicycle:
        z[:, phi:phi + 2] = states[:, :2]
        np.sin(states[:, 2], out=z[:, phi + 2])
        np.cos(states[:, 2], out=z[:, phi + 3])
    else:  # the system's own feature map, on the float32 states the rows carry
        for i, f in enumerate(system.features(tuple(states[:, i] for i in range(w.n)), w.workspace, _NUMPY_MATH)):
            z[:, phi + i] = f


# over 80 lines on purpose: the T steps in one frame, where a call per step costs more than some of its operations
def _decode_numpy(w: _Weights, system: Any, summary: np.ndarray, nodes: np.ndarray, index: np.ndarray,
                  mask: np.ndarray, k: int, x0: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The decoder rollout on B*k rows: controls (B*k, T, m), states (B*k, T+1, n) float32, from
    ``x0`` (B, n), each spec's start (None: the problem's x0 for all).

    One function for the T steps: a call per step would cost more than some of its operations."""
    T, m, F, phi = w.T, w.m, w.F, w.phi
    base, index, mask = _rows(w, summary, index, mask, k)
    rows = base.shape[0]
    one = rows == 1 and w.unicycle  # one row: 1-d views, the base as a weight row (its step on floats)
    # np.dot throughout: a third of np.matmul's overhead
    tanh, multiply = np.tanh, np.multiply
    z = _buffer(w, rows)
    start = _starts(w, system, x0, k, z)
    layers, tmp = _layer_views(w, z, base, one)
    att = w.attention
    nq = w.w_top.shape[1]
    buf, hq, nd, top_in = _top_views(w, z, one)
    if att:
        keys, kb, sc, memaug, query, sc3, nd3 = _attention_views(w, nodes, index, mask, hq, nd, one)
    scalar = rows <= nf.SCALAR_ROWS and w.unicycle  # Python floats: the unicycle's step and features written out
    if scalar:
        x_rows = [tuple(float(v) for v in start[r]) for r in range(rows)]
        u_list: list[list[tuple[float, ...]]] = [[] for _ in range(rows)]
        s_list = [[x] for x in x_rows]
        scale, mid = w.u_scale.tolist(), w.u_mid.tolist()
        step, ms, nqm = system.step, range(m), nq + m
        zphi = z[:, phi:phi + F]
    else:
        controls = np.empty((rows, T, m), np.float32)
        states = np.empty((rows, T + 1, w.n), np.float32)
        states[:, 0] = start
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
            _lstm_rows(layers, tmp)
        if att:  # with the query h~_{t-1}, still in hq
            _attend(w, keys, kb, sc, query)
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
                zphi[r] = (x[0], x[1], math.sin(x[2]), math.cos(x[2]))
        else:
            ut = controls[:, t]
            _controls(w, hq, nd, ut)
            comps = system.step(comps, tuple(ut[:, j] for j in range(m)), _NUMPY_MATH)
            st = states[:, t + 1]
            for i in range(w.n):
                st[:, i] = comps[i]
            _features(w, system, st, z)
    if scalar:
        return np.asarray(u_list, np.float32), np.asarray(s_list, np.float32)
    return controls, states


class DecoderState(NamedTuple):
    """The numpy decoder's state between steps, per row: Z (rows, width) (its h parts), the cell
    states (rows, H) of each layer and hq (rows, nq) (the next attention query)."""

    z: np.ndarray
    cells: tuple[np.ndarray, ...]
    hq: np.ndarray


class RowDecoder:
    """The numpy decoder of :func:`_decode_numpy` one step at a time, on B*k rows (row b*k + j
    spec b's hypothesis j), from whatever state and measured x it is given: a closed loop carries
    each hypothesis's state forward and forks it to predict continuations. The encoding's parts
    (layer 0's spec rows, the attention keys and memory) are computed once, here."""

    def __init__(self, w: _Weights, system: Any, summary: np.ndarray, nodes: np.ndarray, index: np.ndarray,
                 mask: np.ndarray, k: int) -> None:
        self.w, self.system, self._nodes = w, system, nodes
        base, index, mask = _rows(w, summary, index, mask, k)
        self._base, self._index, self._mask = base, index, mask
        self._setup(nodes, base, index, mask)

    def _setup(self, nodes: np.ndarray, base: np.ndarray, index: np.ndarray, mask: np.ndarray) -> None:
        w = self.w
        self.rows = base.shape[0]
        self.z = _buffer(w, self.rows)
        self.layers, self.tmp = _layer_views(w, self.z, base, one=False)
        _, self.hq, self.nd, self.top_in = _top_views(w, self.z, one=False)
        self.att = _attention_views(w, nodes, index, mask, self.hq, self.nd, one=False) if w.attention else None

    def take(self, rows: np.ndarray) -> "RowDecoder":
        """A decoder of these rows alone (their encodings; its state zeros: :meth:`load` one)."""
        new = object.__new__(RowDecoder)
        new.w, new.system, new._nodes = self.w, self.system, self._nodes
        new._base, new._index, new._mask = self._base[rows], self._index[rows], self._mask[rows]
        new._setup(self._nodes, new._base, new._index, new._mask)
        return new

    def state(self) -> DecoderState:
        """A copy of the current state."""
        return DecoderState(self.z.copy(), tuple(layer[9].copy() for layer in self.layers), self.hq.copy())

    def load(self, state: DecoderState, rows: np.ndarray | None = None) -> None:
        """Set the state to ``state`` (its rows ``rows``, None: all; as many as this decoder's)."""
        pick = (lambda a: a) if rows is None else (lambda a: a[rows])
        self.z[...] = pick(state.z)
        for layer, c in zip(self.layers, state.cells):
            layer[9][...] = pick(c)
        self.hq[...] = pick(state.hq)

    def step(self, t: int, x: np.ndarray) -> np.ndarray:
        """The controls (rows, m) float32 of step ``t`` for the rows reading the states x (rows, n);
        the state moves on to step t + 1."""
        w = self.w
        if w.time_col is not None:
            self.z[:, w.time_col] = t / w.T
        _features(w, self.system, np.asarray(x, np.float32), self.z)
        _lstm_rows(self.layers, self.tmp)
        if self.att is not None:
            keys, kb, sc, memaug, query, sc3, nd3 = self.att
            _attend(w, keys, kb, sc, query)
            np.matmul(sc3, memaug, out=nd3)
        np.dot(self.top_in, w.w_top, out=self.hq)
        u = np.empty((self.rows, w.m), np.float32)
        _controls(w, self.hq, self.nd, u)
        return u
