"""Neural controllers: training-step time (batched vs per-formula loop) and inference latency.

    .venv/bin/python benchmarks/bench_neural.py [--repeat 10]

One thread, CPU. A benchmark, not a test; ratios are measured in the same process.
The oracle's time per spec is printed beside the inference latency for scale.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy: BLAS on one thread, as torch is

import argparse  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

from neural.model import PAPER_MODELS, STLController  # noqa: E402
from specs import sampler, templates
from stl import smooth_torch  # noqa: E402


def timed(fn, repeat: int) -> float:
    fn()
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=10)
    ap.add_argument("--oracle-specs", type=int, default=20, help="specs timed with the oracle (0 to skip)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    specs = sampler.sample_batch(None, rng)  # one per variant: 54
    formulas, regions = [s.formula for s in specs], [s.regions_dict for s in specs]
    print(f"training step = forward + backward on {len(specs)} specs (one per variant), 1 thread")
    print(f"{'model':<10} {'batched ms':>11} {'loop ms':>9} {'speed-up':>9}")
    for name, cfg in PAPER_MODELS.items():
        torch.manual_seed(0)
        model = STLController(cfg)

        def batched() -> None:
            roll = model(model.prepare(specs))
            rho = smooth_torch.robustness_batch(formulas, roll.states, regions, beta=10.0)
            model.zero_grad()
            (-rho.mean()).backward()

        def loop() -> None:
            model.zero_grad()
            for s in specs:
                roll = model(model.prepare([s]))
                rho = smooth_torch.robustness(s.formula, roll.states[0], s.regions_dict, 10.0)
                (-rho / len(specs)).backward()

        tb, tl = timed(batched, args.repeat), timed(loop, max(2, args.repeat // 5))
        print(f"{name:<10} {tb * 1e3:>11.1f} {tl * 1e3:>9.1f} {tl / tb:>8.1f}x")

    print("\ninference (no grad), tree_attn")
    model = STLController(PAPER_MODELS["tree_attn"]).eval()
    big = [sampler.sample_spec(templates.variants()[i % 54], rng) for i in range(1000)]
    with torch.no_grad():
        t1 = timed(lambda: model(model.prepare(big[:1])), 50)
        t1000 = timed(lambda: model(model.prepare(big)), 5)
    print(f"batch 1:    {t1 * 1e3:.2f} ms per spec")
    print(f"batch 1000: {t1000 / 1000 * 1e3:.3f} ms per spec ({t1000:.2f} s per batch)")
    if args.oracle_specs:
        from oracle.nlp import NLPOracle

        oracle = NLPOracle()
        for s in big[: min(54, args.oracle_specs)]:  # build the parametric NLPs first
            oracle.solve(s)
        times = [oracle.solve(s).solve_time_s for s in big[54:54 + args.oracle_specs]]
        print(f"oracle (NLP, warm cache, to first witness): median {statistics.median(times) * 1e3:.1f} ms per spec")


if __name__ == "__main__":
    main()
