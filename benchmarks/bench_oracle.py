"""NLP oracle speed and quality on sampled specifications: the fast path against the full one.

    .venv/bin/python benchmarks/bench_oracle.py [--specs 200] [--templates all] [--seed 314] [--best-subset 20]

Prints tables; nothing here is a test. Everything runs in one process on the same specs,
the two paths interleaved spec by spec (alternating which goes first), so that their ratio
holds on a loaded machine. "full" is the path before #14 (``NLPConfig(stop_at_witness=False)``,
``certify(..., strategy=CertifyStrategy.RESTARTS_FIRST)``); "fast" the defaults. Rows:

* ``solve``: the NLP alone (``NLPOracle.solve``, as ``study solve`` and dataset generation
  call it), on a cold cache (build time included where it happened) and on a warm one; then
  one NLP rebuilt per spec (literal windows, full path) for the structure cache's worth;
* ``certify``: the whole oracle call of ``study solve`` (NLP, then the MILP relaxation for
  a proof or a bound); ``certify best``: dataset generation's call (near-optimal continuation
  of the first start, restarts, relaxation bound);
* the build time per structure of each path (the fast one also builds its iterate screen,
  reported apart), and the best-robustness gap between 1 and 8 starts on a subset.

Columns: certified (feasible) / specs, median and p90 time over the certified, mean over
all specs, median IPOPT iterations and median exact robustness of the certified, then for
the fast rows the ratio of medians and the median per-spec ratio (specs both certified).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy: BLAS on one thread, as torch is

import argparse  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402
from typing import Callable  # noqa: E402

import numpy as np  # noqa: E402

from control.problem import ControlProblem  # noqa: E402
from oracle.certify import CertifyStrategy, certify  # noqa: E402
from oracle.nlp import NLPConfig, NLPOracle  # noqa: E402
from oracle.result import OracleResult, OracleStatus  # noqa: E402
from specs import sampler, templates  # noqa: E402

HEADER = (f"{'oracle':<44} {'cert':>9} {'med':>8} {'p90':>8} {'mean(all)':>9} {'iters':>6} {'rob':>6} "
          f"{'x med':>6} {'x pair':>6}")


def _median_time(results: list[OracleResult]) -> float:
    t = [r.solve_time_s for r in results if r.certified]
    return float(np.median(t)) if t else float("nan")


def summarise(name: str, results: list[OracleResult], base: list[OracleResult] | None = None) -> str:
    cert = [r for r in results if r.certified]
    t = np.array([r.solve_time_s for r in cert]) * 1e3
    med, p90 = (np.median(t), np.percentile(t, 90)) if len(t) else (float("nan"), float("nan"))
    it = np.median([r.iterations for r in cert]) if cert else 0
    rob = np.median([r.robustness for r in cert]) if cert else float("nan")
    line = (f"{name:<44} {len(cert):>4}/{len(results):<4} {med:>8.1f} {p90:>8.1f} "
            f"{np.mean([r.solve_time_s for r in results]) * 1e3:>9.1f} {it:>6.0f} {rob:>6.3f}")
    if base is not None:
        pairs = [b.solve_time_s / a.solve_time_s for a, b in zip(base, results) if a.certified and b.certified]
        line += f" {_median_time(results) / _median_time(base):>6.2f} {np.median(pairs):>6.2f}"
    return line


def interleaved(specs: list, calls: dict[str, Callable]) -> dict[str, list[OracleResult]]:
    """Each call on every spec, the calls' order rotating from spec to spec."""
    names = list(calls)
    out: dict[str, list[OracleResult]] = {k: [] for k in names}
    for i, s in enumerate(specs):
        for k in names[i % len(names):] + names[: i % len(names)]:
            out[k].append(calls[k](s))
    return out


def statuses(results: list[OracleResult]) -> str:
    return ", ".join(f"{st.value} {sum(r.status is st for r in results)}" for st in OracleStatus)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--specs", type=int, default=200)
    ap.add_argument("--templates", choices=("all", "train"), default="all",
                    help="all: every variant of T1-T4 and T'1-T'3; train: T1-T4")
    ap.add_argument("--seed", type=int, default=314)
    ap.add_argument("--best-subset", type=int, default=20)
    args = ap.parse_args()

    rng = np.random.default_rng(args.seed)
    vs = templates.variants(templates.TEMPLATE_NAMES if args.templates == "all" else templates.TRAIN_TEMPLATES)
    specs = [sampler.sample_spec(vs[int(rng.integers(len(vs)))], rng) for _ in range(args.specs)]
    problem = ControlProblem()

    full = NLPOracle(NLPConfig(stop_at_witness=False))
    fast = NLPOracle(NLPConfig())

    # ---- the NLP alone: cold cache (builds on first sight of a structure), then warm ----
    cold = interleaved(specs, {"full": lambda s: full.solve(s),
                               "fast": lambda s: fast.solve(s)})
    warm = interleaved(specs, {"full": lambda s: full.solve(s),
                               "fast": lambda s: fast.solve(s)})
    lit = NLPOracle(NLPConfig(parametric=False, stop_at_witness=False))
    rebuilt = []
    for s in specs:
        lit.clear_cache()
        rebuilt.append(lit.solve(s))

    # ---- the whole oracle call: study solve (certify) and dataset generation (certify best) ----
    cert = interleaved(specs, {
        "full": lambda s: certify(s, problem, nlp=full, strategy=CertifyStrategy.RESTARTS_FIRST),
        "fast": lambda s: certify(s, problem, nlp=fast)})
    best = interleaved(specs, {
        "full": lambda s: certify(s, problem, nlp=full, best=True,
                                  rng=0, strategy=CertifyStrategy.RESTARTS_FIRST),
        "fast": lambda s: certify(s, problem, nlp=fast, best=True, rng=0)})

    print(f"# {platform.processor() or platform.machine()}, python {platform.python_version()}, "
          f"{args.specs} sampled specs ({args.templates} variants, seed {args.seed}); times per spec, ms")
    print(HEADER)
    print(summarise(f"solve full, cold cache ({full.builds} builds)", cold["full"]))
    print(summarise(f"solve fast, cold cache ({fast.builds} builds)", cold["fast"], cold["full"]))
    print(summarise("solve full, warm cache", warm["full"]))
    print(summarise("solve fast, warm cache", warm["fast"], warm["full"]))
    print(summarise("solve full, rebuilt per spec (literal)", rebuilt))
    print(summarise("certify full (study solve)", cert["full"]))
    print(summarise("certify fast (study solve)", cert["fast"], cert["full"]))
    print(summarise("certify best full (dataset generation)", best["full"]))
    print(summarise("certify best fast (dataset generation)", best["fast"], best["full"]))

    for name, res in (("solve, warm", warm), ("certify", cert), ("certify best", best)):
        agree = sum(a.status == b.status for a, b in zip(res["full"], res["fast"]))
        print(f"{name}: status agreement full vs fast {agree}/{len(specs)}; full: {statuses(res['full'])}; "
              f"fast: {statuses(res['fast'])}")
    bad = sum(r.certified and not r.robustness > 0 for res in (cold, warm, cert, best) for r in res["fast"])
    print(f"fast-path witnesses with exact robustness <= 0 after re-simulation: {bad}")
    origin = {}
    for r in warm["fast"]:
        if r.certified:
            origin[r.extras["witness_from"]] = origin.get(r.extras["witness_from"], 0) + 1
    print(f"fast solve, where the witness came from: {origin}")
    for name, res in (("certify", cert), ("certify best", best)):
        for path in ("full", "fast"):
            inf = [r.solve_time_s for r in res[path] if r.status is OracleStatus.INFEASIBLE]
            if inf:
                print(f"{name} {path}: infeasible specs, median {np.median(inf) * 1e3:.1f} ms, "
                      f"mean {np.mean(inf) * 1e3:.1f} ms over {len(inf)}")

    def per_structure(results: list[OracleResult], key: str) -> list[float]:
        seen = {r.extras["structure"]: r.extras[key] for r in results if key in r.extras}
        return list(seen.values())

    nlp_full, nlp_fast = per_structure(warm["full"], "build_time_s"), per_structure(warm["fast"], "build_time_s")
    screens = per_structure(warm["fast"], "screen_build_time_s")
    print(f"build per structure, once per process and cached in memory (no compiled code): NLP full median "
          f"{np.median(nlp_full) * 1e3:.0f} ms, fast median {np.median(nlp_fast) * 1e3:.0f} ms ({len(nlp_fast)} "
          f"structures); the fast path's iterate screen, built on its first certify-mode solve: median "
          f"{np.median(screens) * 1e3:.0f} ms, total {np.sum(screens):.1f} s; literal rebuild per spec: median "
          f"{np.median([r.extras.get('build_time_s', 0.0) for r in rebuilt]) * 1e3:.0f} ms")
    agree = sum(a.status == b.status for a, b in zip(warm["full"], rebuilt))
    print(f"status agreement parametric vs rebuilt (full path): {agree}/{len(specs)}")

    # ---- best robustness: 1 start vs 8 starts (full continuation; the same on both paths) ----
    sub = specs[: args.best_subset]
    gaps, t1, t8 = [], [], []
    for s in sub:
        one = fast.solve(s, best=True, starts=1)
        eight = fast.solve(s, best=True, starts=8)
        t1.append(one.solve_time_s)
        t8.append(eight.solve_time_s)
        if one.robustness is not None and eight.robustness is not None:
            gaps.append(eight.robustness - one.robustness)
    g = np.array(gaps)
    print(f"best robustness, 8 starts minus 1 start over {len(sub)} specs: mean {g.mean():.4f}, "
          f"median {np.median(g):.4f}, max {g.max():.4f}, share with gap > 0.01: {(g > 0.01).mean():.2f}; "
          f"time median 1 start {np.median(t1) * 1e3:.1f} ms, 8 starts {np.median(t8) * 1e3:.1f} ms")


if __name__ == "__main__":
    t0 = time.perf_counter()
    main()
    print(f"# benchmark wall time {time.perf_counter() - t0:.0f} s")
