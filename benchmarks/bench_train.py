"""Training throughput: specifications per second of the paper objective's step, by path and batch size.

    .venv/bin/python benchmarks/bench_train.py [--model tree_attn] [--per-variant 1 4] [--paths eager compiled] [--beta 10]
        [--rounds 5] [--steps 3]

One step is what ``neural.train`` does in the robustness phase: sample ``per-variant``
specifications of each of the 54 template variants, roll the controller out, smooth
robustness (beta 10; ``--beta``), backward, clip, Adam; the compiled paths step with subnormals
flushed (:func:`neural.train_fast.flush_denormals`), as the trainer's fast path does. Paths: ``eager`` is the default training step;
``compiled`` is ``TrainConfig.compile`` (:func:`neural.train_fast.compile_for_training`: the
encoder, the decoder's rollout and the smooth robustness through ``torch.compile``, the decoder
and the Tree-LSTM in their hoisted forms, inductor's C++ wrapper);
``+prefetch`` adds ``TrainConfig.prefetch`` (:class:`neural.train_fast.Prefetcher`: the next
batches drawn and prepared in a forked process). Each path trains its own copy of the same initial
weights. Every (path, batch size) is timed in interleaved rounds in one
process (one torch thread), so the machine's load hits them alike; the median step time is
reported with specs/s and the ratio to the first path at one spec per variant (the paper
preset's step). The compile time (the compiled path's first step at each batch size) is its
own column. A benchmark, not a test.
"""

from __future__ import annotations

import argparse
import copy
import statistics
import time

import numpy as np
import torch

from neural.losses import encode_batch, finish_batch, robustness_loss
from neural.model import PAPER_MODELS, STLController
from neural.train_config import TrainConfig
from neural.train_fast import Prefetcher, adam, compile_for_training, flush_denormals
from specs import sampler, templates

PATHS = ("eager", "eager+prefetch", "compiled", "compiled+prefetch")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="tree_attn", choices=list(PAPER_MODELS))
    ap.add_argument("--per-variant", type=int, nargs="+", default=[1, 4])
    ap.add_argument("--paths", nargs="+", default=list(PATHS), choices=PATHS)
    ap.add_argument("--rounds", type=int, default=5, help="interleaved rounds")
    ap.add_argument("--steps", type=int, default=3, help="steps per (path, size) per round")
    ap.add_argument("--beta", type=float, default=10.0, help="smooth-robustness temperature (the presets' 10)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    base = STLController(PAPER_MODELS[args.model])
    variants = templates.variants(templates.TRAIN_TEMPLATES)
    runs, fetchers = {}, {}
    for path in args.paths:  # each path trains its own copy of the same initial weights
        model = copy.deepcopy(base)
        cfg = TrainConfig(compile=path.startswith("compiled"), lr=3e-4)
        smooth = compile_for_training(model) if cfg.compile else None
        runs[path] = (model, adam(model.parameters(), cfg), cfg, smooth, np.random.default_rng(0))  # the trainer's

    def draw(per: int, rng: np.random.Generator) -> list[sampler.Specification]:
        return [sampler.sample_spec(v, rng) for v in variants for _ in range(per)]

    def step(path: str, per: int) -> None:
        model, opt, cfg, smooth, rng = runs[path]
        if path.endswith("+prefetch"):
            if (path, per) not in fetchers:
                fetchers[path, per] = Prefetcher(
                    lambda r, m=model: encode_batch(m, draw(per, r)), rng.bit_generator.state,
                    finish=lambda b, m=model, c=cfg: finish_batch(m, b, on_device=c.compile))
            batch = fetchers[path, per].next().batch
        else:
            batch = draw(per, rng)
        with flush_denormals(cfg.compile):  # as the trainer's fast path steps
            loss = robustness_loss(model, batch, args.beta, cfg, smooth)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            opt.step()

    cases = [(path, p) for p in args.per_variant for path in args.paths]
    first: dict[tuple[str, int], float] = {}
    for case in cases:  # warm-up: the compiled path compiles here
        t0 = time.perf_counter()
        step(*case)
        first[case] = time.perf_counter() - t0
    times: dict[tuple[str, int], list[float]] = {c: [] for c in cases}
    for _ in range(args.rounds):
        for case in cases:
            for _ in range(args.steps):
                t0 = time.perf_counter()
                step(*case)
                times[case].append(time.perf_counter() - t0)
    for f in fetchers.values():
        f.close()
    print(f"{args.model}, paper objective step (sample, roll out, smooth robustness, backward, clip, Adam), "
          f"1 thread; median of {args.rounds * args.steps} steps per case, interleaved")
    print(f"{'path':>17} {'specs/variant':>13} {'batch':>6} {'step ms':>8} {'specs/s':>8} {'vs first':>9} "
          f"{'first step s':>13}")
    ref = None
    for case in cases:
        path, p = case
        med = statistics.median(times[case])
        rate = p * len(variants) / med
        ref = ref or rate
        print(f"{path:>17} {p:>13} {p * len(variants):>6} {med * 1e3:>8.1f} {rate:>8.0f} {rate / ref:>8.2f}x "
              f"{first[case]:>13.1f}")


if __name__ == "__main__":
    main()
