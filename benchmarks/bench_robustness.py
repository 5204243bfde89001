"""Robustness speed: ours vs rtamt (exact), batched vs per-formula smooth torch, and ours vs stlcg++.

    .venv/bin/python benchmarks/bench_robustness.py [--trajectories 10000] [--rtamt-samples 20]
        [--stlcgpp-batch B [B ...]] [--stlcgpp-lengths 16 64 128] [--stlcgpp-only] [--ours-only]

Prints tables; nothing here is a test. Ratios are measured in the same process. The stlcg++
table times smooth robustness at t = 0 (log-sum-exp, the same beta) of one formula on B
trajectories, ours batched (``stl.smooth_torch.robustness`` on (B, T+1, n)) and stlcg++
(``stlcgpp`` 0.0.2, which evaluates one signal) under ``torch.vmap``: forward alone (the graph
built, as in training) and forward + backward (d/d(states)). Their values are checked equal first.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy: BLAS on one thread, as torch is

import argparse  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import rtamt  # noqa: E402
import torch  # noqa: E402

import stl  # noqa: E402
from control.systems import HORIZON, Unicycle, rollout  # noqa: E402
from specs import sampler
from stl import smooth_torch  # noqa: E402
from stl.rtamt_syntax import to_rtamt  # noqa: E402
from stl.semantics import compile_plan  # noqa: E402
from stl.stlcgpp_syntax import to_stlcgpp  # noqa: E402


def timed(fn, repeat: int) -> float:
    """Median seconds of ``repeat`` calls after one warm-up."""
    fn()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def random_states(rng: np.random.Generator, count: int, horizon: int = HORIZON) -> np.ndarray:
    sys_ = Unicycle()
    controls = rng.uniform(sys_.u_min, sys_.u_max, size=(count, horizon, 2))
    return rollout(sys_, controls)


def bench_exact(n_traj: int, rtamt_samples: int, rng: np.random.Generator) -> list[tuple[str, str]]:
    specs = sampler.sample_batch(None, rng)[:50]
    states = random_states(rng, n_traj)
    t0 = time.perf_counter()
    for s in specs:
        stl.robustness(s.formula, states, s.regions_dict)
    ours = time.perf_counter() - t0
    # rtamt: parse each formula once, evaluate a subset of trajectories, extrapolate per evaluation
    sub = states[:rtamt_samples]
    elapsed = 0.0
    for s in specs:
        spec = rtamt.StlDiscreteTimeOfflineSpecification()
        for i in range(3):
            spec.declare_var(f"x{i}", "float")
        spec.spec = to_rtamt(s.formula, s.regions_dict, states.shape[1])
        spec.parse()
        for x in sub:
            data = {"time": list(range(x.shape[0])), **{f"x{i}": x[:, i].tolist() for i in range(3)}}
            t0 = time.perf_counter()
            spec.evaluate(data)
            elapsed += time.perf_counter() - t0
    per_eval_rtamt = elapsed / (len(specs) * len(sub))
    per_eval_ours = ours / (len(specs) * n_traj)
    return [
        ("exact: ours, 50 formulas x %d trajectories" % n_traj, f"{ours:.3f} s ({per_eval_ours * 1e6:.2f} us / eval)"),
        ("exact: rtamt, per evaluation (%d x 50 measured)" % len(sub), f"{per_eval_rtamt * 1e6:.0f} us / eval"),
        ("exact: rtamt extrapolated to the same work", f"{per_eval_rtamt * len(specs) * n_traj:.0f} s"),
        ("exact: speed-up ours / rtamt", f"{per_eval_rtamt / per_eval_ours:.0f}x"),
    ]


def bench_smooth(rng: np.random.Generator, beta: float = 10.0) -> list[tuple[str, str]]:
    specs = sampler.sample_batch(None, rng)  # one per variant: 54
    formulas = [s.formula for s in specs]
    regions = [s.regions_dict for s in specs]
    x = torch.tensor(random_states(rng, len(specs)), dtype=torch.float32, requires_grad=True)

    def loop() -> None:
        total = sum(smooth_torch.robustness(f, x[j], r, beta) for j, (f, r) in enumerate(zip(formulas, regions)))
        (-total / len(formulas)).backward()

    def batched() -> None:
        (-smooth_torch.robustness_batch(formulas, x, regions, beta).mean()).backward()

    plan = smooth_torch.plan_to_torch(compile_plan(formulas, regions))

    def batched_plan() -> None:
        (-smooth_torch.robustness_batch(plan, x, beta=beta).mean()).backward()

    t_loop, t_batch, t_plan = timed(loop, 20), timed(batched, 50), timed(batched_plan, 50)
    n = len(formulas)
    return [
        (f"smooth torch fwd+bwd, {n} formulas: per-formula loop", f"{t_loop * 1e3:.1f} ms"),
        (f"smooth torch fwd+bwd, {n} formulas: batched (compile included)", f"{t_batch * 1e3:.2f} ms  ({t_loop / t_batch:.1f}x)"),
        (f"smooth torch fwd+bwd, {n} formulas: batched, plan reused", f"{t_plan * 1e3:.2f} ms  ({t_loop / t_plan:.1f}x)"),
    ]


def _ratio(theirs: float, ours: float) -> str:
    """``theirs / ours`` as ``12x`` or ``1.3x``."""
    r = theirs / ours
    return f"{r:.0f}x" if r >= 10 else f"{r:.1f}x"


#: the stlcg++ comparison's formulas: the issue's until, and an F/G formula
STLCGPP_FORMULAS = ("x[0] > 2 U[0,20] x[1] > 2", "F[0,10] G[0,5] in(1, 3, 1, 3)")


def default_batch(T: int) -> int:
    """Trajectories per stlcg++ row: 4096 up to T = 16, fewer beyond, as stlcg++'s memory grows with
    B * T^2 (its until at T = 128 needs ~10 MB per trajectory with its backward; results/robustness)."""
    return 4096 if T <= 16 else 1024 if T <= 64 else 256


def bench_stlcgpp(lengths: list[int], batches: list[int], repeat: int, rng: np.random.Generator,
                  beta: float = 10.0, ours_only: bool = False) -> list[tuple[str, ...]]:
    """(formula, T, B, ours fwd, stlcg++ fwd, ratio, ours fwd+bwd, stlcg++ fwd+bwd, ratio) rows;
    ``batches[i]`` trajectories at ``lengths[i]``. ``ours_only``: stlcg++'s entries are "-" (ours at
    a B whose stlcg++ graph would not fit in memory)."""
    rows = []
    for text in STLCGPP_FORMULAS:
        phi = stl.parse(text)
        f = to_stlcgpp(phi)
        kw = {"approx_method": "logsumexp", "temperature": beta}
        for T, batch in zip(lengths, batches):
            x = torch.tensor(random_states(rng, batch, T), dtype=torch.float32, requires_grad=True)

            def ours() -> torch.Tensor:
                return smooth_torch.robustness(phi, x, None, beta)

            def theirs() -> torch.Tensor:
                return torch.vmap(lambda s: f.robustness(s, **kw))(x)

            times = []
            for fn in (ours,) if ours_only else (ours, theirs):
                if not ours_only:  # the same numbers first (float32): the comparison is of equal work
                    torch.testing.assert_close(ours(), theirs(), rtol=1e-4, atol=1e-4)
                forward = timed(fn, repeat)
                backward = timed(lambda: fn().sum().backward(), repeat)
                times.append((forward, backward))
            (of, ob) = times[0]
            if ours_only:
                rows.append((text, str(T), str(batch), f"{of:.4f}", "-", "-", f"{ob:.4f}", "-", "-"))
            else:
                (sf, sb) = times[1]
                rows.append((text, str(T), str(batch), f"{of:.4f}", f"{sf:.3f}", _ratio(sf, of),
                             f"{ob:.4f}", f"{sb:.3f}", _ratio(sb, ob)))
            print("  ".join(rows[-1]), flush=True)  # progress: the long rows take minutes
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trajectories", type=int, default=10000)
    ap.add_argument("--rtamt-samples", type=int, default=20, help="trajectories per formula timed with rtamt")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--stlcgpp-batch", type=int, nargs="+", default=None,
                    help="trajectories per stlcg++ row: one number, or one per length (default: default_batch(T))")
    ap.add_argument("--stlcgpp-lengths", type=int, nargs="+", default=[16, 64, 128], help="T of the stlcg++ rows")
    ap.add_argument("--stlcgpp-repeat", type=int, default=3, help="timed calls per measurement (median), after a warm-up")
    ap.add_argument("--stlcgpp-only", action="store_true", help="only the stlcg++ table")
    ap.add_argument("--ours-only", action="store_true",
                    help="in the stlcg++ table, time ours alone (a B too large for stlcg++'s memory)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    rng = np.random.default_rng(args.seed)
    print(f"machine: {platform.machine()} {platform.processor() or ''}, torch {torch.__version__}, 1 thread")
    if not args.stlcgpp_only:
        rows = bench_exact(args.trajectories, args.rtamt_samples, rng) + bench_smooth(rng)
        width = max(len(k) for k, _ in rows)
        for k, v in rows:
            print(f"{k:<{width}}  {v}")
    print("\nsmooth robustness, ours (batched) vs stlcg++ (torch.vmap), seconds (median):", flush=True)
    batches = args.stlcgpp_batch or [default_batch(T) for T in args.stlcgpp_lengths]
    batches = batches * len(args.stlcgpp_lengths) if len(batches) == 1 else batches
    if len(batches) != len(args.stlcgpp_lengths):
        ap.error(f"--stlcgpp-batch: one number or {len(args.stlcgpp_lengths)}, got {len(batches)}")
    table = bench_stlcgpp(args.stlcgpp_lengths, batches, args.stlcgpp_repeat, rng, ours_only=args.ours_only)
    head = ("formula", "T", "B", "ours fwd", "stlcg++ fwd", "stlcg++ / ours", "ours fwd+bwd", "stlcg++ fwd+bwd",
            "stlcg++ / ours")
    print("\n| " + " | ".join(head) + " |\n|" + "---|" * len(head))
    for row in table:
        print("| " + " | ".join(row) + " |")


if __name__ == "__main__":
    main()
