"""The training step's fast paths: ``TrainConfig.compile`` and ``TrainConfig.prefetch``.

Both change how a robustness step runs, not what it computes; ``benchmarks/bench_train.py``
times them against the default path in one process, and the default path is the paper's.

**compile** (:func:`compile_for_training`): the encoder, the decoder's rollout and the smooth
robustness go through ``torch.compile``, which fuses their many small operations, forward
and backward; the losses agree with the default path's to float rounding. The decoder and the
Tree-LSTM compile in their hoisted forms (``STLController.decode(hoist=True)``,
``TreeLSTMEncoder._forward_hoisted``): the same functions in fewer and larger products, the
Tree-LSTM on a height-by-height layout of the batch whose children are slices, not gathers and
scatters, which its backward paid for most (the paper tree_attn encoder's forward and backward
at 54 specs, both compiled: 6.9 against 13.1 ms, timed side by side).

With it the optimizer is Adam's fused kernel (:func:`adam`), and each step runs with subnormal
floats flushed to zero (:func:`flush_denormals`): at a sharp beta the smooth max's terms
exp(beta (x - max)) underflow into subnormals, which the CPU computes many times slower.

**prefetch** (:class:`Prefetcher`): the per-spec Python work of a robustness step (sampling the
specs, encoding the formulas, compiling the robustness plan: the numpy half,
:func:`neural.losses.encode_batch`) runs in a forked process while the trainer rolls out and
back-propagates the previous batch; the trainer only turns the numpy arrays it receives into
tensors (:func:`neural.losses.finish_batch`). A thread did the same before, but it held the
interpreter lock for most of its work and slowed the step it was to relieve (0.9x, measured).

The batches are the ones the trainer would have drawn itself: the process draws from its own
generator, started from the trainer's, in the same order. Each batch carries the
generator's state after its draws, and the trainer adopts that state when it takes the
batch, so a checkpoint's generator state is that of the last batch used: a resumed run
draws exactly what an uninterrupted one does.
"""

from __future__ import annotations

import contextlib
import functools
import multiprocessing as mp
import os
import pickle
import queue
import signal
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable, Iterator

import numpy as np
import torch
from torch.autograd.graph import increment_version

from neural.encoders.treelstm import TreeLSTMEncoder
from neural.model import STLController
from stl import smooth_torch

if TYPE_CHECKING:
    from neural.train_config import TrainConfig


#: inductor's options for the compiled step: kernels called from C++, not from a Python wrapper
INDUCTOR_OPTIONS = {"cpp_wrapper": True}


def hoisted(model: STLController) -> tuple[Callable[..., Any], Callable[..., Any]]:
    """``model.decode`` and ``model.encoder.forward`` in their hoisted forms (``hoist=True``: the
    same functions summed in another order; the encoders other than the Tree-LSTM have none), not
    compiled. Sets the Tree-LSTM's ``level_order``, so its batches carry the layout it reads."""
    forward = model.encoder.forward
    if isinstance(model.encoder, TreeLSTMEncoder):
        model.encoder.level_order = True
        forward = functools.partial(forward, hoist=True)
    return functools.partial(model.decode, hoist=True), forward


def compile_for_training(model: STLController) -> Callable[..., torch.Tensor]:
    """The fast path (``cfg.compile``): replaces ``model.decode`` and ``model.encoder.forward`` by
    the ``torch.compile`` forms of their :func:`hoisted` forms and returns the compiled smooth
    robustness of a torch plan (all with :data:`INDUCTOR_OPTIONS`). The weights stay the model's.
    An annealed beta compiles it once more, for beta as a symbol (torch does not specialise on
    float arguments), and never again."""
    decode, forward = hoisted(model)
    encoder_options = INDUCTOR_OPTIONS
    if isinstance(model.encoder, TreeLSTMEncoder):
        # Inductor's pattern passes (torch 2.13) miscompile the hoisted Tree-LSTM with gradients
        # on: where a height's children come from two lower heights its states come out wrong
        # (a loss of 1.776 for 1.982 on the templates). The culprit is the post-grad pattern that
        # folds mm + add into addmm (dropping it alone fixes it); without the passes the encoder
        # agrees to rounding and is as fast (tests/neural/test_train_fast.py compares the objective).
        encoder_options = {**INDUCTOR_OPTIONS, "pattern_matcher": False}
    model.decode = torch.compile(decode, options=INDUCTOR_OPTIONS)  # type: ignore[method-assign]
    model.encoder.forward = torch.compile(forward, options=encoder_options)  # type: ignore[method-assign]
    return torch.compile(smooth_torch.plan_robustness, options=INDUCTOR_OPTIONS)


@contextlib.contextmanager
def flush_denormals(on: bool = True) -> Iterator[None]:
    """Within it (with ``on``), floats below the smallest normal one are flushed to zero (the CPU's
    FTZ/DAZ modes, ``torch.set_flush_denormal``, this thread: torch, numpy and numba alike), and
    the default (off) is restored at exit. A flushed value is below 1.2e-38, far under the float32
    rounding of any sum it enters. The compiled training step at beta 40: 1.65x faster with
    16 hypotheses, 1.27x with one; at beta 10, 1.02-1.08x (timed side by side)."""
    if not on:
        yield
        return
    torch.set_flush_denormal(True)
    try:
        yield
    finally:
        torch.set_flush_denormal(False)


class _FusedAdam(torch.optim.Adam):
    """Adam's fused kernel, which writes the parameters without bumping their in-place version
    counters; each step bumps them, so whatever snapshots the weights by version (the
    inference fast path, :mod:`neural.fast`) sees the update."""

    def __init__(self, params: Any, lr: float) -> None:
        super().__init__(params, lr=lr, fused=True)

    def step(self, closure: Any = None) -> Any:  # noqa: ANN401
        loss = super().step(closure)
        increment_version([p for group in self.param_groups for p in group["params"] if p.grad is not None])
        return loss


def adam(params: Any, cfg: TrainConfig) -> torch.optim.Adam:
    """The trainer's Adam at ``cfg.lr``: on the fast path (``cfg.compile``) its fused kernel, one
    pass over all parameters (~3x faster on the CPU, the same update to float rounding; the
    state dict is the same, so a run resumes with or without it)."""
    if cfg.compile:
        return _FusedAdam(params, lr=cfg.lr)
    return torch.optim.Adam(params, lr=cfg.lr)


@dataclass(frozen=True)
class Prefetched:
    """One prepared batch and the generator's state after drawing it."""

    batch: Any
    rng_state: dict[str, Any]


def _produce(make: Callable[[np.random.Generator], Any], rng_state: dict[str, Any], out: Any, stop: Any,
             parent: int) -> None:
    """The prefetch process: ``make`` batches in order into ``out`` until told to stop or orphaned;
    an error is sent once, as the last item."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the trainer's to handle; it stops us
    rng = np.random.default_rng()
    rng.bit_generator.state = rng_state
    while not stop.is_set():
        try:
            item: Any = (make(rng), rng.bit_generator.state)
        except BaseException as exc:  # handed to the consumer, which raises it
            try:
                pickle.dumps(exc)
                item = exc
            except Exception:  # noqa: BLE001 - an exception that does not pickle goes as its text
                item = RuntimeError(f"{type(exc).__name__}: {exc}")
        while True:
            if stop.is_set() or os.getppid() != parent:
                out.cancel_join_thread()  # what is still buffered has no reader: exit without it
                return
            try:
                out.put(item, timeout=0.1)
                break
            except queue.Full:
                continue
        if isinstance(item, BaseException):
            break
    out.close()
    out.join_thread()


class Prefetcher:
    """``make(rng)`` called ahead in a forked process, ``depth`` results at most; :meth:`next`
    returns ``finish`` of each, in order, and re-raises in the caller whatever ``make`` raised.

    ``make`` must return something that pickles cheaply (numpy, not tensors): it crosses a pipe.
    ``rng_state``: the generator state to start from (the trainer's).
    """

    def __init__(self, make: Callable[[np.random.Generator], Any], rng_state: dict[str, Any],
                 depth: int = 2, finish: Callable[[Any], Any] | None = None) -> None:
        if depth < 1:
            raise ValueError(f"prefetch depth must be >= 1, got {depth}")
        if "fork" not in mp.get_all_start_methods():
            raise ValueError("prefetch needs processes started by fork, which this platform lacks")
        ctx = mp.get_context("fork")
        self._finish = finish
        self._queue = ctx.Queue(maxsize=depth)
        self._stop = ctx.Event()
        self._proc = ctx.Process(target=_produce, args=(make, rng_state, self._queue, self._stop, os.getpid()),
                                 name="batch-prefetch", daemon=True)
        self._proc.start()

    def next(self) -> Prefetched:
        """The next batch (waits for it)."""
        while True:
            try:
                item = self._queue.get(timeout=1.0)
            except queue.Empty:
                if not self._proc.is_alive():
                    raise RuntimeError(f"the batch prefetch process stopped (exit code {self._proc.exitcode})") from None
                continue
            if isinstance(item, BaseException):
                raise item
            batch, state = item
            return Prefetched(self._finish(batch) if self._finish is not None else batch, state)

    def close(self) -> None:
        """Stop the process (batches drawn ahead are dropped)."""
        self._stop.set()
        self._proc.join(timeout=1.0)
        if self._proc.is_alive():  # blocked on a full pipe: nothing of its is needed
            self._proc.terminate()
            self._proc.join(timeout=5.0)
        self._queue.close()
        self._queue.cancel_join_thread()
