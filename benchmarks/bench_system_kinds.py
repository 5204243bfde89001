"""The fast rollout on every system kind: ``propose`` through ``neural.fast`` against the model's own torch pass.

    .venv/bin/python -m benchmarks.bench_system_kinds [--model tree_attn] [--specs 50] [--batch 20]

One process, one torch thread, CPU, untrained weights (time does not depend on their values). For
each system kind (the paper's unicycle, the double integrator, the Dubins car, a three-state linear
system), the same template specifications are proposed with ``fast=True`` and ``fast=False``
back to back: batch 1 is the median over ``--specs`` specifications, one after the other;
``--batch`` is the median of 5 calls on one batch, per spec. The unicycle's tree models take the
compiled rollout (numba); every other kind the numpy decoder reading the system's own features.
Prints a markdown table; the ratio is the torch pass's time over the fast path's.
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402

from benchmarks.bench_neural import timed  # noqa: E402
from control.problem import ControlProblem  # noqa: E402
from control.systems import DoubleIntegrator, Dubins, LinearSystem, Unicycle  # noqa: E402
from neural.model import PAPER_MODELS, STLController  # noqa: E402
from neural.propose import propose  # noqa: E402
from specs import sampler  # noqa: E402

LINEAR = LinearSystem(A=((1.0, 0.0, 0.5), (0.0, 1.0, 0.0), (0.0, 0.0, 0.9)), B=((0.5, 0.0), (0.0, 0.5), (0.1, 0.2)),
                      u_min=(-1.0, -1.0), u_max=(1.0, 1.0), x0=(0.0, 0.0, 0.0))
SYSTEMS = {"unicycle": Unicycle(), "double_integrator": DoubleIntegrator(), "dubins": Dubins(), "linear": LINEAR}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", default="tree_attn", choices=sorted(PAPER_MODELS))
    p.add_argument("--specs", type=int, default=50, help="specs timed one at a time")
    p.add_argument("--batch", type=int, default=20, help="specs in the batched call")
    args = p.parse_args()
    torch.set_num_threads(1)
    specs = sampler.sample_batch(None, np.random.default_rng(3))
    specs = (specs * (1 + max(args.specs, args.batch) // len(specs)))[:max(args.specs, args.batch)]
    print(f"| system | batch 1 fast (ms) | batch 1 torch (ms) | ratio | batch {args.batch} fast (ms/spec) "
          f"| torch (ms/spec) | ratio |\n|---|---|---|---|---|---|---|")
    for name, system in SYSTEMS.items():
        torch.manual_seed(0)
        model = STLController(PAPER_MODELS[args.model], ControlProblem(system=system)).eval()
        one = {fast: [] for fast in (True, False)}
        for s in specs[:args.specs]:
            for fast in (True, False):  # both paths on the same spec, one after the other
                one[fast].append(timed(lambda: propose(model, [s], fast=fast), 1))
        many = {fast: timed(lambda: propose(model, specs[:args.batch], fast=fast), 5) / args.batch
                for fast in (True, False)}
        f1, t1 = 1e3 * np.median(one[True]), 1e3 * np.median(one[False])
        fb, tb = 1e3 * many[True], 1e3 * many[False]
        print(f"| {name} | {f1:.3f} | {t1:.3f} | {t1 / f1:.1f}x | {fb:.3f} | {tb:.3f} | {tb / fb:.1f}x |")


if __name__ == "__main__":
    main()
