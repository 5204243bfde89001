"""Multi-hypothesis controllers: success and latency against the number of hypotheses used.

    .venv/bin/python benchmarks/bench_hypotheses.py --model RUN [RUN ...] [--out results/hypotheses]

Each RUN is a checkpoint (or a run directory holding ``checkpoint.pt``) of a controller
trained with K hypotheses; it is evaluated with its first k = 1, 2, 4, ... K hypotheses
(the network alone: one forward pass + exact selection, no gradient steps) on the certified
T1-T4 and T'1-T'3 sets. Latency is the wall time of :func:`neural.propose.propose` (encode,
roll out k hypotheses, score them exactly, pick the best): one spec at a time (median over
``--latency-specs`` specs, after a warm-up) and per spec in one batch of ``--batch`` specs.
One torch thread and one BLAS thread (``OPENBLAS_NUM_THREADS``, unless set); every (model, k) is
timed interleaved with all others at the end, in the same process, so ratios between rows are
comparable (``latency_vs_k1``: against the mean of the single-hypothesis models' batch-1 latency;
``latency_b1_numpy_ms`` and ``latency_vs_k1_numpy``:
the same with ``neural.fast.JIT_ROWS = 0``, the numpy path, timed beside it). Those calls take turns
with every other variant's, which evict each other's weights and code from the caches;
``latency_b1_alone_ms`` (and ``latency_vs_k1_alone``) times each variant on its own instead, spec
after spec, as a controller serving one specification at a time runs (the variants' turns
alternate over two rounds, the lower median kept). The latency specs are spread evenly over the
set (every template type, not the first rows of one). ``--early E ...`` adds, for each
multi-hypothesis model, its K hypotheses with ``propose(..., early=E)``: the first E rolled out,
all K only for the specs none of those satisfies (the same success as all K; ``early`` column).
``--samples S ...`` adds, for each
multi-hypothesis model, S hypotheses drawn around its learned ones (k = K + S), and with ``--early``
each E below K + S too (E = K: the learned ones first, the samples only where none of them
succeeds). With
``--refine STEPS``, each model's best proposal among its widest variant's is also refined by
STEPS batched Adam steps (:mod:`neural.refine`) on both sets (``--refine-starts N``: its N best
proposals side by side, the best kept). Writes
``sweep.csv``, ``per_type.csv`` (each model at its trained K), ``margins.csv`` (the same
rows' success by the oracle's robustness on the spec, in :data:`MARGIN_BINS`: whether the
failures are tight specifications or not), ``refined.csv`` and ``hypotheses_sweep.png`` to
``--out``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy: BLAS on one thread, as torch is

import argparse  # noqa: E402
import contextlib  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import torch  # noqa: E402

import neural.fast as nf  # noqa: E402
from neural.checkpoint import load_checkpoint  # noqa: E402
from neural.data import load_specs  # noqa: E402
from neural.evaluation import evaluate  # noqa: E402
from neural.propose import propose, win_shares, with_sampled_hypotheses  # noqa: E402
from specs.spec import Spec, spec_list


#: bins of the oracle's robustness of a spec (the most a 1.5 x 1.5 region allows is 0.75)
MARGIN_BINS = (0.0, 0.1, 0.3, 0.5, 0.7, 1.0)


def _margins(frame: pd.DataFrame, oracle_rho: pd.Series) -> pd.DataFrame:
    """Success by oracle-robustness bin, over all specs and per group: group, margin, success, specs."""
    tagged = frame.assign(margin=pd.cut(oracle_rho.to_numpy(), MARGIN_BINS).astype(str))
    parts = [tagged.assign(group="all"), tagged]
    both = pd.concat(parts).groupby(["group", "margin"], sort=True).success
    return both.agg(success="mean", specs="size").reset_index()


def _ks(trained: int) -> list[int]:
    ks, k = [], 1
    while k < trained:
        ks.append(k)
        k *= 2
    return ks + [trained]


def _latencies(variants: list, specs, n: int, batch: int,  # noqa: ANN001
                rounds: int = 2) -> list[tuple[float, float, float, float]]:
    """(median seconds for one spec, the same on the numpy path, seconds per spec in one batch,
    median seconds for one spec with the variant's calls back to back) of each (model, k), all
    timed interleaved: every spec is proposed for by every variant back to back, on the default
    fast path (the compiled rollout where it applies) and with ``neural.fast.JIT_ROWS = 0``; the
    batched calls and the back-to-back runs alternate over ``rounds`` (best kept), so a machine
    whose load drifts shifts them all alike."""
    spread = np.linspace(0, len(specs) - 1, num=min(n + 5, len(specs))).round().astype(int)
    fs, rs = [specs.formulas[i] for i in spread], [specs.regions[i] for i in spread]  # every type, not row01's
    n = len(fs) - 5
    for model, k, early in variants:  # warm-up (the fast path's weights are built, and compiled, on a first call)
        for i in range(5):
            propose(model, [Spec(fs[i], rs[i])], k, early=early)
    one: list[list[float]] = [[] for _ in variants]
    plain: list[list[float]] = [[] for _ in variants]
    for i in range(5, 5 + n):
        for j, (model, k, early) in enumerate(variants):
            for path, times in ((contextlib.nullcontext, one[j]), (nf.numpy_path, plain[j])):
                with path():
                    t0 = time.perf_counter()
                    propose(model, [Spec(fs[i], rs[i])], k, early=early)
                    times.append(time.perf_counter() - t0)
    alone = [float("inf")] * len(variants)
    for r in range(rounds):
        for j in (range(len(variants)) if r % 2 == 0 else reversed(range(len(variants)))):
            model, k, early = variants[j]
            times = []
            for i in range(n + 5):  # the first 5: this variant's weights and code back in the caches
                t0 = time.perf_counter()
                propose(model, [Spec(fs[i], rs[i])], k, early=early)
                times.append(time.perf_counter() - t0)
            alone[j] = min(alone[j], statistics.median(times[5:]))
    b = min(batch, len(specs))
    best = [float("inf")] * len(variants)
    for _ in range(rounds):
        for j, (model, k, early) in enumerate(variants):
            t0 = time.perf_counter()
            propose(model, spec_list(specs.formulas[:b], specs.regions[:b]), k, early=early)
            best[j] = min(best[j], (time.perf_counter() - t0) / b)
    return [(statistics.median(o), statistics.median(p), bt, a) for o, p, bt, a in zip(one, plain, best, alone)]


def _labels(ckpts: list[Path]) -> list[str]:
    """Each checkpoint's run directory name, with as many of its parents as make the names distinct
    (seed1/7_pool and seed2/7_pool, not 7_pool twice)."""
    for depth in range(1, max(len(c.parts) for c in ckpts)):
        labels = ["/".join(c.parent.parts[-depth:]) for c in ckpts]
        if len(set(labels)) == len(labels):
            return labels
    return [str(c) for c in ckpts]


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", nargs="+", required=True, help="checkpoints or run directories")
    ap.add_argument("--set", default="data/test_main.parquet", help="certified T1-T4 set")
    ap.add_argument("--extra", default="data/test_extra.parquet", help="certified T'1-T'3 set ('' to skip)")
    ap.add_argument("--latency-specs", type=int, default=100)
    ap.add_argument("--batch", type=int, default=1024)
    ap.add_argument("--refine", type=int, default=0, metavar="STEPS", help="also refine the proposals (0: no)")
    ap.add_argument("--refine-starts", type=int, default=1, metavar="N",
                    help="refine each spec's N best proposals side by side, keep the best (default 1)")
    ap.add_argument("--early", type=int, nargs="*", default=[], metavar="E",
                    help="also evaluate each multi-hypothesis model at its K with propose(..., early=E) for E < K, "
                         "and with each --samples S for E < K + S")
    ap.add_argument("--samples", type=int, nargs="*", default=[], metavar="S",
                    help="also evaluate each multi-hypothesis model with S sampled hypotheses beside its K "
                         "(neural.propose.with_sampled_hypotheses): rows with k = K + S")
    ap.add_argument("--small-products", choices=("auto", "yes", "no"), default="auto",
                    help="the compiled rollout's products of a few rows: the host's choice by its BLAS core (auto), its "
                         "own kernels (yes) or BLAS (no); neural.fast.SMALL_PRODUCTS")
    ap.add_argument("--out", default="results/hypotheses")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    nf.SMALL_PRODUCTS = {"auto": None, "yes": True, "no": False}[args.small_products]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    main_set = load_specs(args.set)
    extra = load_specs(args.extra) if args.extra else None
    rows, per_type, margins, refined, timed = [], [], [], [], []
    ckpts = [Path(m) / "checkpoint.pt" if Path(m).is_dir() else Path(m) for m in args.model]
    for ckpt, label in zip(ckpts, _labels(ckpts)):
        trained_model, _ = load_checkpoint(ckpt)
        trained_model.eval()
        trained = trained_model.cfg.hypotheses
        variants = [(0, trained_model, k, None) for k in _ks(trained)]
        if trained > 1:
            variants += [(0, trained_model, trained, e) for e in args.early if 1 <= e < trained]
            for S in args.samples:  # all K + S, and each early E below K + S (the first E are the learned ones)
                sampled = with_sampled_hypotheses(trained_model, S)
                variants += [(S, sampled, trained + S, e) for e in [None] + [e for e in args.early if 1 <= e < trained + S]]
        for samples, model, k, early in variants:
            frame = evaluate(model, main_set, hypotheses=k, early=early)
            row = {"model": label, "trained_k": trained, "samples": samples, "k": k, "early": early or k,
                   "success": frame.success.mean(), "mean_robustness": frame.robustness.mean()}
            if trained > 1:
                shares = win_shares(frame["hypothesis"].to_numpy(), model.cfg.hypotheses)[:k]
                row["live_hypotheses"] = int((shares >= 0.05).sum())
            if extra is not None:
                ex = evaluate(model, extra, hypotheses=k, early=early)
                for g, grp in ex.groupby("group", sort=True):
                    row[f"success_{g}"] = grp.success.mean()
            rows.append(row)
            timed.append((model, k, early))
            print(pd.DataFrame([row]).to_string(index=False, header=len(rows) == 1), file=sys.stderr, flush=True)
            if k >= trained and early is None:
                t = frame.groupby(["group", "type"], sort=True).success.mean().rename("success").reset_index()
                per_type.append(t.assign(model=label, samples=samples, k=k))
                if "robustness" in main_set.frame:  # the oracle's, as the certified sets record it
                    margins.append(_margins(frame, main_set.frame["robustness"]).assign(model=label, samples=samples, k=k))
        widest = max(variants, key=lambda v: v[2])[1]  # refined from every proposal: the widest variant's
        if args.refine:
            from neural.refine import RefineConfig

            for set_name, specs in (("T1-T4", main_set), ("T'1-T'3", extra)):
                if specs is None:
                    continue
                fr = evaluate(widest, specs, refine=RefineConfig(steps=args.refine, starts=args.refine_starts),
                              batch_size=1024)
                parts = [(set_name, fr)] if set_name == "T1-T4" else list(fr.groupby("group", sort=True))
                for g, grp in parts:
                    refined.append({"model": label, "trained_k": trained, "k": widest.cfg.hypotheses, "set": g,
                                    "steps": args.refine, "starts": args.refine_starts,
                                    "network_success": float(grp.network_success.mean()),
                                    "refined_success": float(grp.success.mean()),
                                    "refined_mean_robustness": float(grp.robustness.mean())})
                print(pd.DataFrame(refined[-1:]).to_string(index=False), file=sys.stderr, flush=True)
    for row, (b1, b1_numpy, batched, b1_alone) in zip(rows, _latencies(timed, main_set, args.latency_specs, args.batch)):
        row["latency_b1_ms"], row["latency_b1_numpy_ms"], row["per_spec_batched_ms"] = 1e3 * b1, 1e3 * b1_numpy, 1e3 * batched
        row["latency_b1_alone_ms"] = 1e3 * b1_alone
        row["small_products"] = nf.small_products()
    sweep = pd.DataFrame(rows)
    if (sweep.trained_k == 1).any():  # against the single-hypothesis controllers' batch-1 latency in this run
        single = sweep.trained_k == 1
        sweep["latency_vs_k1"] = sweep.latency_b1_ms / sweep[single].latency_b1_ms.mean()
        sweep["latency_vs_k1_numpy"] = sweep.latency_b1_numpy_ms / sweep[single].latency_b1_numpy_ms.mean()
        sweep["latency_vs_k1_alone"] = sweep.latency_b1_alone_ms / sweep[single].latency_b1_alone_ms.mean()
    sweep.to_csv(out / "sweep.csv", index=False, float_format="%.4f")
    pd.concat(per_type).to_csv(out / "per_type.csv", index=False, float_format="%.4f")
    if margins:
        pd.concat(margins).to_csv(out / "margins.csv", index=False, float_format="%.4f")
    if refined:
        pd.DataFrame(refined).to_csv(out / "refined.csv", index=False, float_format="%.4f")
    from study.plots import plot_hypotheses_sweep

    plot_hypotheses_sweep(sweep[sweep.early == sweep.k], out / "hypotheses_sweep.png")  # the early rows: the csv
    print(sweep.to_string(index=False))


if __name__ == "__main__":
    main()
