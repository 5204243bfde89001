"""The training step's fast paths: ``TrainConfig.compile`` and ``TrainConfig.prefetch``.

Both change how a robustness step runs, not what it computes; ``benchmarks/bench_train.py``
times them against the default path in one process, and the default path is the paper's.

**compile** (:func:`compile_for_training`): the encoder, the decoder's rollout and the smooth
robustness go through ``torch.compile``, which fuses their many small operations, forward
and backward; the losses agree with the default path's to float rounding.

With it the optimizer is Adam's fused kernel (:func:`adam`).

**prefetch** (:class:`Prefetcher`): the per-spec Python work of a robustness step (sampling the specs, encoding the formulas,
compiling the robustness plan) runs in a thread while the main thread rolls out and
back-propagates the previous batch; torch releases the interpreter lock inside its kernels
and the autograd engine, so the two overlap on a second core.

The batches are the ones the trainer would have drawn itself: the thread draws from its own
generator, started from the trainer's, in the same order. Each batch carries the
generator's state after its draws, and the trainer adopts that state when it takes the
batch, so a checkpoint's generator state is that of the last batch used: a resumed run
draws exactly what an uninterrupted one does.
"""

from __future__ import annotations

import queue
import threading
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable

import numpy as np
import torch
from torch.autograd.graph import increment_version

from neural.losses import PreparedBatch
from neural.model import STLController
from stl import smooth_torch

if TYPE_CHECKING:
    from neural.train_config import TrainConfig


def compile_for_training(model: STLController, cfg: TrainConfig) -> Callable[..., torch.Tensor] | None:
    """The fast path (``cfg.compile``): replaces ``model.decode`` and ``model.encoder.forward`` by
    their ``torch.compile`` forms and returns the compiled smooth robustness of a torch plan (None
    when beta is annealed, which would recompile at every step). The weights stay the model's."""
    model.decode = torch.compile(model.decode)  # type: ignore[method-assign]
    model.encoder.forward = torch.compile(model.encoder.forward)  # type: ignore[method-assign]
    if cfg.beta_start != cfg.beta_end:
        return None
    return torch.compile(smooth_torch.plan_robustness)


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

    batch: PreparedBatch
    rng_state: dict[str, Any]


class Prefetcher:
    """``make(rng) -> PreparedBatch`` called ahead in a thread, ``depth`` batches at most.

    ``rng_state``: the generator state to start from (the trainer's). :meth:`next` returns
    the batches in order and re-raises in the caller whatever ``make`` raised.
    """

    def __init__(self, make: Callable[[np.random.Generator], PreparedBatch], rng_state: dict[str, Any],
                 depth: int = 2) -> None:
        if depth < 1:
            raise ValueError(f"prefetch depth must be >= 1, got {depth}")
        self._make = make
        self._rng = np.random.default_rng()
        self._rng.bit_generator.state = rng_state
        self._queue: queue.Queue[Prefetched | BaseException] = queue.Queue(maxsize=depth)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="batch-prefetch", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                item: Prefetched | BaseException = Prefetched(self._make(self._rng), self._rng.bit_generator.state)
            except BaseException as exc:  # handed to the consumer, which raises it
                item = exc
            while not self._stop.is_set():
                try:
                    self._queue.put(item, timeout=0.1)
                    break
                except queue.Full:
                    continue
            if isinstance(item, BaseException):
                return

    def next(self) -> Prefetched:
        """The next batch (waits for it)."""
        while True:
            try:
                item = self._queue.get(timeout=1.0)
            except queue.Empty:
                if not self._thread.is_alive():
                    raise RuntimeError("the batch prefetch thread stopped") from None
                continue
            if isinstance(item, BaseException):
                raise item
            return item

    def close(self) -> None:
        """Stop the thread (batches drawn ahead are dropped)."""
        self._stop.set()
        self._thread.join(timeout=5.0)
