"""The compiled rollout's building blocks (numba, when installed): tanh by a rational fit and
the products of a few rows by a weight matrix. :mod:`neural.fast.jit` runs them; see its
docstring for why each is written this way."""
from __future__ import annotations

from typing import Any, Sequence

import numpy as np

try:  # optional: the numpy path runs without it
    import numba
except ImportError:  # pragma: no cover - exercised where numba is missing
    numba = None

AVAILABLE = numba is not None


def _jit(fn: Any) -> Any:
    return numba.njit(cache=True, fastmath=True, nogil=True, error_model="numpy")(fn) if AVAILABLE else fn


#: tanh(x) = x P(x^2) / Q(x^2) on |x| <= _TANH_CLIP (1 beyond: tanh(9) = 1 - 3e-8), fitted by
#: iterated weighted least squares (Loeb's method) on 40001 Chebyshev points of [0, 9]; in float64
#: its largest error is 3.0e-8, half a float32 unit at 1. Unlike libm's tanh it vectorises.
_TANH_CLIP = 9.0
_TANH_P = (1.0, 1.38575165e-01, 4.09632512e-03, 3.30486838e-05, 4.58702150e-08, -3.19149464e-11, 2.60030401e-14)
_TANH_Q = (1.0, 4.71908498e-01, 2.80658256e-02, 4.35443757e-04, 1.67340365e-06)


#: Bytes every weight array starts on: a cache line. OpenBLAS's sgemm of a few rows by a weight
#: matrix took twice as long on one that is not (an Intel Xeon with AVX-512: 8 x 129 by 129 x 256
#: in 3.2 us from a 64-byte boundary, 7.1 us from 16 bytes past one; numpy aligns to 16 only).
ALIGN = 64
#: float32 words in a cache line: every array :func:`packed` and :func:`_take` place starts on one.
LINE = ALIGN // 4


def workspace(words: int) -> np.ndarray:
    """An uninitialised float32 array of ``words`` words that starts on an :data:`ALIGN`-byte boundary."""
    buf = np.empty(words + LINE, np.float32)
    start = (-buf.ctypes.data % ALIGN) // 4
    return buf[start:start + words]


def aligned(a: np.ndarray) -> np.ndarray:
    """a as a C-contiguous float32 array that starts on an :data:`ALIGN`-byte boundary (a copy)."""
    a = np.asarray(a, dtype=np.float32)
    out = workspace(a.size).reshape(a.shape)
    out[...] = a
    return out


def packed(arrays: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, ...]]:
    """The arrays (1- to 3-d) copied into one float32 buffer, each from an :data:`ALIGN`-byte boundary:
    (buffer, table (len(arrays), 4) of each one's offset and shape (1 past its dimensions), the copies
    as views of the buffer). Compiled code reads them back by :func:`_view1` .. :func:`_view3`: one
    argument for all of them, where numba's dispatch costs ~0.1 us per argument."""
    sizes = [-(-a.size // LINE) * LINE for a in arrays]  # each padded to whole cache lines
    starts = np.cumsum([0] + sizes[:-1])
    buf = workspace(sum(sizes))
    buf[:] = 0.0  # the padding too
    table = np.ones((len(arrays), 4), np.int64)
    views = []
    for i, (a, o) in enumerate(zip(arrays, starts)):
        table[i, 0], table[i, 1:1 + a.ndim] = o, a.shape
        views.append(buf[o:o + a.size].reshape(a.shape))
        views[-1][...] = a
    return buf, table, tuple(views)


#: Unsigned offsets and loop counters for the hot loops' computed indices (``out[U(j * w) + o]``
#: over ``o in range(U(w))``). numba wraps a negative signed index around, element by element; for
#: an index it cannot prove >= 0 that check keeps LLVM from vectorising the loop. Unsigned, there is
#: no check: the same arithmetic (the Tree-LSTM at batch 1: 31 against 59 us, side by side).
U = np.uint64


def _inline(fn: Any) -> Any:
    return numba.njit(inline="always", fastmath=True, error_model="numpy")(fn) if AVAILABLE else fn


@_inline
def _view1(buf: np.ndarray, table: np.ndarray, i: int) -> np.ndarray:
    """Array i of :func:`packed`'s buffer, 1-d."""
    return buf[table[i, 0]:table[i, 0] + table[i, 1]]


@_inline
def _view2(buf: np.ndarray, table: np.ndarray, i: int) -> np.ndarray:
    """Array i, 2-d."""
    o, r, c = table[i, 0], table[i, 1], table[i, 2]
    return buf[o:o + r * c].reshape((r, c))


@_inline
def _view3(buf: np.ndarray, table: np.ndarray, i: int) -> np.ndarray:
    """Array i, 3-d."""
    o, d0, d1, d2 = table[i, 0], table[i, 1], table[i, 2], table[i, 3]
    return buf[o:o + d0 * d1 * d2].reshape((d0, d1, d2))


@_inline
def _take(work: np.ndarray, at: int, size: int) -> tuple[np.ndarray, int]:
    """``work[at:at + size]`` (1-d, contiguous) and the next array's word: ``at + size`` rounded up
    to whole cache lines (:data:`LINE`), so that every array taken starts on one when ``work`` does."""
    return work[at:at + size], at + -(-size // LINE) * LINE


_F32 = np.float32
_TANH_CLIP32 = _F32(_TANH_CLIP)
(_p0, _p1, _p2, _p3, _p4, _p5, _p6), (_q0, _q1, _q2, _q3, _q4) = ([_F32(c) for c in cs] for cs in (_TANH_P, _TANH_Q))


@_inline
def _tanh32(v: np.float32) -> np.float32:
    """tanh(v) by the fit above in float32 (8 lanes where float64 has 4): within 3.1e-7 of tanh
    (five float32 units at 1; ``tests/neural/test_fast.py`` holds it), for every tanh of the
    compiled rollout but the output map's two."""
    x = min(max(v, -_TANH_CLIP32), _TANH_CLIP32)
    s = x * x
    p = _p0 + s * (_p1 + s * (_p2 + s * (_p3 + s * (_p4 + s * (_p5 + s * _p6)))))
    q = _q0 + s * (_q1 + s * (_q2 + s * (_q3 + s * _q4)))
    return x * p / q


@_jit
def _tanh_all(a: np.ndarray) -> None:
    """a = tanh(a) in place (1-d, float32) by :func:`_tanh32` (the tests')."""
    for o in range(a.shape[0]):
        a[o] = _tanh32(a[o])


@_inline
def _mv(out: np.ndarray, oo: int, x: np.ndarray, xo: int, w: np.ndarray) -> None:
    """out[oo:oo + o] += x[xo:xo + i] @ w (i, o), on flat buffers (no views: in numba a view in
    a hot loop costs more than the product). The output's offset and column are unsigned: numba
    wraps a negative index around, element by element, and an offset it cannot prove >= 0 keeps
    LLVM from vectorising the loop (:data:`U`)."""
    d, ob = U(w.shape[1]), U(oo)
    for i in range(w.shape[0]):
        xi = x[xo + i]
        if xi != 0.0:
            for o in range(d):
                out[ob + o] += xi * w[i, o]


#: Products of 2 to this many rows run in :func:`_dot` (one row, or more than this, through BLAS): OpenBLAS's
#: sgemm takes 22-27 us for 2-8 rows of 128 x 384 (one row: 2.3 us), :func:`_dot` 4-7 us, and is
#: level with it at 64 rows.
SMALL_DOT = 48


@_inline
def _dot(x: np.ndarray, nr: int, wt: np.ndarray, out: np.ndarray) -> None:
    """out[:nr] = x[:nr] @ wt.T, wt (O, I) contiguous: dot products along I, 2 outputs by 4 rows at
    a time (8 sums, each loaded weight and input serving 4 and 2 of them)."""
    no, ni = wt.shape
    for o in range(0, no - 1, 2):
        for r in range(0, nr - 3, 4):
            a0 = a1 = a2 = a3 = b0 = b1 = b2 = b3 = _F32(0.0)
            for i in range(ni):
                w0, w1 = wt[o, i], wt[o + 1, i]
                x0, x1, x2, x3 = x[r, i], x[r + 1, i], x[r + 2, i], x[r + 3, i]
                a0 += x0 * w0
                a1 += x1 * w0
                a2 += x2 * w0
                a3 += x3 * w0
                b0 += x0 * w1
                b1 += x1 * w1
                b2 += x2 * w1
                b3 += x3 * w1
            out[r, o], out[r + 1, o], out[r + 2, o], out[r + 3, o] = a0, a1, a2, a3
            out[r, o + 1], out[r + 1, o + 1], out[r + 2, o + 1], out[r + 3, o + 1] = b0, b1, b2, b3
        for r in range(nr - nr % 4, nr):
            a0 = b0 = _F32(0.0)
            for i in range(ni):
                a0 += x[r, i] * wt[o, i]
                b0 += x[r, i] * wt[o + 1, i]
            out[r, o], out[r, o + 1] = a0, b0
    if no % 2:
        for r in range(nr):
            a0 = _F32(0.0)
            for i in range(ni):
                a0 += x[r, i] * wt[no - 1, i]
            out[r, no - 1] = a0


@_inline
def _axpy(x: np.ndarray, nr: int, w: np.ndarray, out: np.ndarray) -> None:
    """out[:nr] = x[:nr] @ w, w (I, O): each weight row added into 4 output rows at a time (for few
    inputs and many outputs, where :func:`_dot`'s sums along I are short)."""
    ni, no = w.shape
    for r in range(nr):
        for o in range(no):
            out[r, o] = 0.0
    for r in range(0, nr - 3, 4):
        for i in range(ni):
            x0, x1, x2, x3 = x[r, i], x[r + 1, i], x[r + 2, i], x[r + 3, i]
            for o in range(no):
                wv = w[i, o]
                out[r, o] += x0 * wv
                out[r + 1, o] += x1 * wv
                out[r + 2, o] += x2 * wv
                out[r + 3, o] += x3 * wv
    for r in range(nr - nr % 4, nr):
        for i in range(ni):
            x0 = x[r, i]
            for o in range(no):
                out[r, o] += x0 * w[i, o]


@_inline
def _product(x: np.ndarray, nr: int, w: np.ndarray, wt: np.ndarray, out: np.ndarray, small: bool) -> None:
    """out[:nr] = x[:nr] @ w (wt = w.T contiguous). With ``small`` (a host whose BLAS is slow for a
    few rows, :func:`small_products`), 2..SMALL_DOT rows run in :func:`_axpy` where the outputs are
    at least 3 times the inputs (a decoder's first layer), else in :func:`_dot`; everything else
    through BLAS."""
    if small and 2 <= nr <= SMALL_DOT:
        if w.shape[0] < 100 and w.shape[1] >= 3 * w.shape[0]:
            _axpy(x, nr, w, out)
        else:
            _dot(x, nr, wt, out)
    else:
        np.dot(x[:nr], w, out[:nr])


@_jit
def _product_all(x: np.ndarray, nr: int, w: np.ndarray, wt: np.ndarray, out: np.ndarray,
                 small: bool = True, times: int = 1) -> None:
    """:func:`_product` compiled on its own, ``times`` times over (the tests')."""
    for _ in range(times):
        _product(x, nr, w, wt, out, small)


#: OpenBLAS cores (as threadpoolctl reports OpenBLAS's run-time choice) whose sgemm has AVX-512
#: kernels: there BLAS is the faster for a few rows too (an Intel Xeon with AVX-512: 1.4-2.8x
#: :func:`_dot` on 2-8 rows of 128 x 384). Elsewhere (the AMD EPYC hosts, where OpenBLAS runs its
#: Haswell core even on a Zen 5 with AVX-512) its sgemm took 22-27 us against 4-7 us.
BLAS_FAST_CORES = frozenset({"skylakex", "cooperlake", "sapphirerapids"})
_SMALL: list[tuple[bool, str]] = []


def blas_core() -> str:
    """The core OpenBLAS picked for this host at load time ('Haswell', 'SkylakeX', ...) in the BLAS
    that numba's ``np.dot`` calls (SciPy's), or the library's name where it is not OpenBLAS."""
    try:
        import scipy.linalg  # noqa: F401  (loads the BLAS numba calls, so threadpoolctl sees it)
        from threadpoolctl import threadpool_info
    except ImportError:  # pragma: no cover - both are dependencies
        return "unknown"
    libs = sorted((lib for lib in threadpool_info() if lib.get("user_api") == "blas"),
                  key=lambda lib: "scipy.libs" not in str(lib.get("filepath")))  # SciPy's first
    if not libs:
        return "unknown"
    return str(libs[0].get("architecture") or libs[0].get("internal_api") or "unknown")


def product_choice() -> tuple[bool, str]:
    """(small, why): whether the compiled rollout takes :func:`_dot` and :func:`_axpy` for products of
    2 to :data:`SMALL_DOT` rows (:func:`_product`'s ``small``), and the host feature that decided it.
    A function of the host and the numpy build only, never of timing, so every process on one host
    runs the same arithmetic (both give the matrix product to float32 rounding, not bit for bit)."""
    if not _SMALL:
        core = blas_core()
        small = core.lower() not in BLAS_FAST_CORES
        _SMALL.append((small, f"BLAS core {core}: " + ("own few-row products" if small else "BLAS for every product")))
    return _SMALL[0]


def small_products() -> bool:
    """:func:`product_choice`'s ``small``."""
    return product_choice()[0]
