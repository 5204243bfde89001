"""NLP oracle speed and quality on sampled T1-T4 specifications.

    .venv/bin/python benchmarks/bench_oracle.py [--specs 100] [--best-subset 20] [--seed 0]

Prints a table; nothing here is a test. Rows, all in one process on the same specs:
parametric NLP (one per structure, reused; build time included where it happened),
the same with the build time excluded (warm cache), and one NLP rebuilt per spec
(literal windows). Then the best-robustness gap between 1 and 8 starts on a subset.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from oracle.nlp import NLPConfig, NLPOracle  # noqa: E402
from oracle.result import OracleResult  # noqa: E402
from stl import templates  # noqa: E402


def summarise(name: str, results: list[OracleResult]) -> str:
    cert = [r for r in results if r.certified]
    t = np.array([r.solve_time_s for r in cert]) * 1e3
    it = np.array([r.iterations for r in cert])
    med, p90 = (np.median(t), np.percentile(t, 90)) if len(t) else (float("nan"), float("nan"))
    return (f"{name:<34} {len(cert):>4}/{len(results):<4} {med:>8.1f} {p90:>8.1f} "
            f"{np.mean([r.solve_time_s for r in results]) * 1e3:>9.1f} {np.median(it) if len(it) else 0:>6.0f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--specs", type=int, default=100)
    ap.add_argument("--best-subset", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    rng = np.random.default_rng(args.seed)
    vs = templates.variants(templates.TRAIN_TEMPLATES)
    specs = [templates.sample_spec(vs[int(rng.integers(len(vs)))], rng) for _ in range(args.specs)]

    par = NLPOracle(NLPConfig())
    cold = [par.solve(s.formula, s.regions_dict) for s in specs]  # builds on first sight of a structure
    warm = [par.solve(s.formula, s.regions_dict) for s in specs]  # every structure cached
    lit = NLPOracle(NLPConfig(parametric=False))
    rebuilt = []
    for s in specs:
        lit.clear_cache()
        rebuilt.append(lit.solve(s.formula, s.regions_dict))
    builds = [r.extras.get("build_time_s", 0.0) for r in rebuilt]

    print(f"# {platform.processor() or platform.machine()}, python {platform.python_version()}, "
          f"{args.specs} sampled T1-T4 specs (seed {args.seed}); times per spec, ms")
    print(f"{'oracle':<34} {'cert':>9} {'med':>8} {'p90':>8} {'mean(all)':>9} {'iters':>6}")
    print(summarise(f"parametric, cold cache ({par.builds} builds)", cold))
    print(summarise("parametric, warm cache", warm))
    print(summarise("rebuilt per spec (literal windows)", rebuilt))
    print(f"build per spec (literal): median {np.median(builds) * 1e3:.1f} ms; parametric builds: "
          f"median {np.median([r.extras['build_time_s'] for r in warm]) * 1e3:.1f} ms")
    agree = sum(a.status == b.status for a, b in zip(warm, rebuilt))
    print(f"status agreement parametric vs rebuilt: {agree}/{len(specs)}")

    # ---- best robustness: 1 start vs 8 starts (full continuation) ----
    sub = specs[: args.best_subset]
    gaps, t1, t8 = [], [], []
    for s in sub:
        one = par.solve(s.formula, s.regions_dict, best=True, starts=1)
        eight = par.solve(s.formula, s.regions_dict, best=True, starts=8)
        t1.append(one.solve_time_s)
        t8.append(eight.solve_time_s)
        if one.robustness is not None and eight.robustness is not None:
            gaps.append(eight.robustness - one.robustness)
    g = np.array(gaps)
    print(f"best robustness, 8 starts minus 1 start over {len(sub)} specs: mean {g.mean():.4f}, "
          f"median {np.median(g):.4f}, max {g.max():.4f}, share with gap > 0.01: {(g > 0.01).mean():.2f}; "
          f"time median 1 start {np.median(t1) * 1e3:.1f} ms, 8 starts {np.median(t8) * 1e3:.1f} ms")


if __name__ == "__main__":
    main()
