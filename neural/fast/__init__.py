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

A tree controller on the unicycle (two decoder layers, the paper's) skips all of that:
:mod:`neural.fast.jit` runs its whole rollout as compiled loops (numba, when installed) on the
same weights, about 2x faster than the numpy path at batch 1 and 1.5x at 1000 specs: one
compiled call, which :meth:`FastRollout.__call__` tries first, with the fewest checks (at batch 1
the Python around it, the weights' check and the tensors included, is ~15 of ~80 us).
``JIT_ROWS = 0`` is the switch back. Otherwise, above :data:`NUMPY_ROWS` decoder rows the same
fused decoder runs in torch (less per-element cost); off the CPU the model's own encoder and the
torch decoder run on its device.

Measured and not taken (``benchmarks/bench_inference.py --candidates``, tree_attn, one
thread, each timed side by side with this path): the fused decoder in eager torch is ~5x
slower at batch 1 (dispatch) and level with it at batch 1000; ``torch.compile`` (inductor,
dynamic shapes) compiles for minutes (~14 min from a cold cache on the loaded 2-core box),
is ~1.3x slower at batch 1 and level at batch 1000, and needs a C++ compiler at run time;
onnxruntime on the ONNX export of the unrolled decoder (2852 nodes) is ~1.8x slower at batch 1
and ~1.4x at batch 1000, so it is not a dependency; ``torch.jit.trace`` fails on the unrolled
graph (and would keep torch's per-operation cost).

The weights are a snapshot: every call compares each parameter's identity, in-place version
counter and storage with the snapshot's (about 5 us of a batch-1 call; 9 once a rollout's weights
have pushed the parameters out of the caches) and rebuilds when they differ (optimizer steps,
``load_state_dict``, ``assign=True`` included, ``.to()``); adding or removing modules is not seen,
nor is a write through ``p.data`` (``p.data.copy_(w)`` leaves ``p``'s version counter as it was):
after one, build a new ``FastRollout(model)``.
:func:`fast_rollout` keeps one per model (weakly).

The package: this module (the thresholds, :class:`FastRollout`), :mod:`neural.fast.weights`
(the rewriting, :class:`_Weights`), :mod:`neural.fast.encode` (the numpy encoders),
:mod:`neural.fast.decode` (the numpy and torch decoders) and :mod:`neural.fast.jit` (the
compiled tree rollout). The thresholds are read from this
module at call time, so setting ``neural.fast.NUMPY_ROWS`` (as the tests do) reaches them all.
"""

from __future__ import annotations

import contextlib
import math
import weakref
from typing import Any, Iterator, NamedTuple

import numpy as np
import torch
from torch import nn

from control.systems import math_for
from neural.attention import Attention
from neural.batches import GraphBatch, SequenceBatch, TreeBatch
from neural.encoders.gnn import GraphEncoder, GraphInput
from neural.encoders.sequential import SequenceInput, SequentialEncoder
from neural.encoders.treelstm import TreeInput, TreeLSTMEncoder
from neural.encoding import encode_graphs, encode_trees
from neural.model import STLController
from neural.sequences import encode_sequences

#: Decoder rows (B * k) up to which the output map and dynamics run on Python floats.
SCALAR_ROWS = 4
#: Decoder rows up to which the decoder runs in numpy on the CPU (above: in torch).
NUMPY_ROWS = 256
#: Rows (B * k) up to which a tree controller's rollout runs compiled (:mod:`neural.fast.jit`, where
#: numba is installed); 0 turns it off, so the numpy path runs. No limit by default: it is the faster
#: at every size measured (tree_attn, 1 to 4000 specs; at 1000, 48 against 74 ms for the numpy path).
JIT_ROWS: float = math.inf
#: The compiled rollout's products of a few rows: None takes the host's choice (by its BLAS core,
#: :func:`neural.fast.kernels.product_choice`; the same in every process on a host); True takes
#: :func:`~neural.fast.kernels._dot` and ``_axpy``, False BLAS (the same products to float32 rounding).
SMALL_PRODUCTS: bool | None = None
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


# the package's modules read the thresholds above through this module, so they come after them;
# the private names stay importable from here (the tests and benchmarks/bench_inference.py use them)
from neural.fast import jit  # noqa: E402
from neural.fast.decode import SCALAR_MATH, RowDecoder, _decode_numpy  # noqa: E402, F401
from neural.fast.decode_torch import _decode_torch  # noqa: E402, F401
from neural.fast.encode import _ENCODERS, _encode_gnn, _encode_seq, _encode_tree, _torch_memory  # noqa: E402, F401
from neural.fast.weights import _TorchWeights, _Weights  # noqa: E402


class FastResult(NamedTuple):
    """Shapes: controls (R, T, m), states (R, T+1, n), R = B * k rows as in ``model.forward``."""

    controls: Any
    states: Any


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
        if model.cfg.relative_attention:
            raise ValueError("the fast path does not know relative_attention")
        self._model = weakref.ref(model)  # not a strong reference: fast_rollout's cache is keyed by the model
        self.cfg, self.problem = model.cfg, model.problem
        self._torch_math = math_for("torch")
        self._encoding = model.cfg.encoding
        self._build(model)

    def _build(self, model: STLController) -> None:
        # (the dict holding the parameter, its name, the parameter, its version, its storage):
        # sees replaced parameters too
        self._slots = tuple((mod._parameters, name, p, p._version, p.data_ptr()) for mod in model.modules()
                            for name, p in mod._parameters.items() if p is not None)
        self._device = _u_min(model).device
        self._on_cpu = self._device.type == "cpu"
        self._w = _Weights(model)
        self._tw: _TorchWeights | None = None
        supported = self._on_cpu and jit.supports(self._w)
        self._jit = jit.JitWeights(self._w, self.problem.system.dt) if supported else None

    def _unchanged(self, model: STLController) -> bool:
        """Whether every parameter is the one of the snapshot, at its version and storage, and
        the model on its device (a CPU model's ``is_cpu``: ~1 us less than comparing devices)."""
        try:
            for d, name, p, version, ptr in self._slots:
                if d[name] is not p or p._version != version or p.data_ptr() != ptr:
                    return False
        except KeyError:  # a parameter deleted
            return False
        u = _u_min(model)
        return u.is_cpu if self._on_cpu else u.device == self._device

    def _current(self) -> STLController:
        model = self._model()
        if model is None:
            raise ValueError("the model of this FastRollout no longer exists")
        if not self._unchanged(model):
            self._build(model)
        return model

    def prepare(self, items: Any, regions: Any = None) -> Any:
        """Formulas / Specifications -> this path's input: ``neural.encoding``'s numpy batch on the
        CPU (no tensors made), ``model.prepare``'s elsewhere."""
        model = self._model()  # only the device matters here (the weights are checked at the call)
        if model is None:
            raise ValueError("the model of this FastRollout no longer exists")
        if not _u_min(model).is_cpu:
            return model.prepare(items, regions)
        return _ENCODE[self._w.encoder](items, regions, self._encoding)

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

    def __call__(self, batch: Any, hypotheses: int | None = None, numpy: bool = False,
                 x0: np.ndarray | None = None) -> FastResult:
        """Roll out ``batch``'s B specs on B*k rows, from ``x0`` (B, n), each spec's start (None:
        the problem's x0; given, the numpy or torch decoder runs, not the compiled one)."""
        model = self._current()
        k = self.rows_per_spec(hypotheses)
        if x0 is not None:
            x0 = np.asarray(x0, np.float64)
            if x0.ndim != 2 or x0.shape[1] != self.problem.system.state_dim or not np.all(np.isfinite(x0)):
                raise ValueError(f"x0 must be (B, {self.problem.system.state_dim}) finite starts, got shape {x0.shape}")
        elif self._jit is not None and isinstance(batch, TreeBatch) and len(batch.root) * k <= JIT_ROWS:
            return _from_numpy(*jit.rollout_tree(self._jit, batch, k, small_products()), numpy)  # fewest checks
        w = self._w
        kinds = _INPUTS[w.encoder]
        if not isinstance(batch, kinds):
            raise ValueError(f"a {w.encoder} model takes {' or '.join(c.__name__ for c in kinds)} "
                             f"(FastRollout.prepare or model.prepare), got {type(batch).__name__}")
        system = self.problem.system
        if self._device.type == "cpu":
            enc = self._encode_cpu(model, batch)
            _check_rows(x0, enc[0].shape[0])
            if enc[0].shape[0] * k <= NUMPY_ROWS:
                return _from_numpy(*_decode_numpy(w, system, *enc, k, x0), numpy)
            enc = tuple(torch.from_numpy(np.ascontiguousarray(a)) for a in enc)
        else:
            if not isinstance(batch, kinds[0]):
                raise ValueError(f"a model on {self._device} takes model.prepare's {kinds[0].__name__}")
            with torch.no_grad():
                enc = _torch_memory(model.encoder(batch))
            _check_rows(x0, enc[0].shape[0])
        if self._tw is None:
            self._tw = _TorchWeights(w, self._device)
        with torch.no_grad():
            controls, states = _decode_torch(w, self._tw, system, self._torch_math, *enc, k, x0)
        if numpy:
            return FastResult(controls.cpu().numpy(), states.cpu().numpy())
        return FastResult(controls, states)


    def _encode_cpu(self, model: STLController, batch: Any) -> tuple[np.ndarray, ...]:
        """The encoders' (summary, nodes, index, mask) in numpy for a batch of this model's kind."""
        w, kinds = self._w, _INPUTS[self._w.encoder]
        if isinstance(batch, kinds[0]) and batch.features.device.type != "cpu":
            raise ValueError(f"batch is on {batch.features.device}, the model on the CPU")
        if w.encoder == "seq" and batch.mask.shape[0] >= SEQ_TORCH_SPECS:
            if isinstance(batch, SequenceBatch):
                batch = SequenceInput(*(torch.from_numpy(a) for a in (batch.features, batch.lengths, batch.mask)))
            with torch.no_grad():
                return tuple(t.numpy() for t in _torch_memory(model.encoder(batch)))
        return _ENCODERS[w.encoder](w, batch)

    def row_decoder(self, batch: Any, hypotheses: int | None = None) -> RowDecoder:
        """The numpy decoder of ``batch``'s B specs on B*k rows, one step at a time
        (:class:`neural.fast.decode.RowDecoder`), for a closed loop; a CPU model only."""
        model = self._current()
        k = self.rows_per_spec(hypotheses)
        kinds = _INPUTS[self._w.encoder]
        if not self._on_cpu or not isinstance(batch, kinds):
            raise ValueError(f"row_decoder takes a CPU model and its batch ({' or '.join(c.__name__ for c in kinds)})")
        return RowDecoder(self._w, self.problem.system, *self._encode_cpu(model, batch), k)


def _check_rows(x0: np.ndarray | None, specs: int) -> None:
    if x0 is not None and x0.shape[0] != specs:
        raise ValueError(f"x0 has {x0.shape[0]} starts for {specs} specs")


def _from_numpy(controls: np.ndarray, states: np.ndarray, numpy: bool) -> FastResult:
    """A CPU path's arrays as the call's result: as they are with ``numpy``, else as tensors sharing them."""
    if numpy:
        return FastResult(controls, states)
    return FastResult(torch.from_numpy(controls), torch.from_numpy(states))


def _u_min(model: STLController) -> torch.Tensor:
    """``model.u_min``, the buffer that tells the model's device, from its ``_buffers`` (the attribute
    goes through nn.Module.__getattr__ after a failed lookup: ~1 us)."""
    return model._buffers["u_min"]


def small_products() -> bool:
    """Whether the compiled rollout takes its own few-row product kernels: :data:`SMALL_PRODUCTS`,
    or where that is None the host's choice (:func:`neural.fast.kernels.product_choice`)."""
    return jit.small_products() if SMALL_PRODUCTS is None else bool(SMALL_PRODUCTS)


@contextlib.contextmanager
def numpy_path() -> Iterator[None]:
    """Within it, the compiled rollout is off (``JIT_ROWS = 0``): the numpy path runs, as the
    benchmarks time it beside the compiled one."""
    global JIT_ROWS
    saved, JIT_ROWS = JIT_ROWS, 0
    try:
        yield
    finally:
        JIT_ROWS = saved


_CACHE: "weakref.WeakKeyDictionary[STLController, FastRollout]" = weakref.WeakKeyDictionary()


def fast_rollout(model: STLController) -> FastRollout:
    """The model's :class:`FastRollout`, built on first use and kept while the model lives
    (it rebuilds itself when the weights change in place)."""
    fast = _CACHE.get(model)
    if fast is None:
        fast = _CACHE[model] = FastRollout(model)
    return fast
