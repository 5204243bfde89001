"""Training throughput: specifications per second of the paper objective's step, by batch size.

    .venv/bin/python benchmarks/bench_train.py [--model tree_attn] [--per-variant 1 2 4 8] [--rounds 5]

One step is what ``neural.train`` does in the robustness phase: sample ``per-variant``
specifications of each of the 54 template variants, roll the controller out, smooth
robustness (beta 10), backward, clip, Adam. The batch sizes are timed in interleaved
rounds in one process (one torch thread), so the machine's load hits them alike; the
median step time per size is reported with specs/s and the ratio to one spec per variant
(the paper preset's batch). A benchmark, not a test.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from neural.losses import robustness_loss
from neural.model import PAPER_MODELS, STLController
from neural.train import TrainConfig
from stl import templates


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="tree_attn", choices=list(PAPER_MODELS))
    ap.add_argument("--per-variant", type=int, nargs="+", default=[1, 2, 4, 8])
    ap.add_argument("--rounds", type=int, default=5, help="interleaved rounds")
    ap.add_argument("--steps", type=int, default=3, help="steps per size per round")
    args = ap.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    model = STLController(PAPER_MODELS[args.model])
    opt = torch.optim.Adam(model.parameters(), lr=3e-4)
    variants = templates.variants(templates.TRAIN_TEMPLATES)
    rng = np.random.default_rng(0)

    def step(per: int) -> None:
        batch = [templates.sample_spec(v, rng) for v in variants for _ in range(per)]
        loss = robustness_loss(model, batch, 10.0, TrainConfig(specs_per_variant=per))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()

    times: dict[int, list[float]] = {p: [] for p in args.per_variant}
    for p in args.per_variant:  # warm-up
        step(p)
    for _ in range(args.rounds):
        for p in args.per_variant:
            for _ in range(args.steps):
                t0 = time.perf_counter()
                step(p)
                times[p].append(time.perf_counter() - t0)
    base = None
    print(f"{args.model}, paper objective step, 1 thread; median of {args.rounds * args.steps} steps per size")
    print(f"{'specs/variant':>13} {'batch':>6} {'step ms':>8} {'specs/s':>8} {'vs 1/variant':>13}")
    for p in args.per_variant:
        med = statistics.median(times[p])
        rate = p * len(variants) / med
        base = base or (rate if p == args.per_variant[0] else None)
        print(f"{p:>13} {p * len(variants):>6} {med * 1e3:>8.1f} {rate:>8.0f} {rate / base:>12.2f}x")


if __name__ == "__main__":
    main()
