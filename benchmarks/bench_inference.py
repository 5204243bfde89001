"""Inference without gradients: the present rollout path against neural.fast, with the oracle for scale.

    .venv/bin/python benchmarks/bench_inference.py [--specs 200] [--oracle-specs 20] [--candidates]

One process, one thread (torch.set_num_threads(1); OpenBLAS limited to one thread before numpy
loads), CPU, untrained weights (time does not depend on their values). Paths:

* present: ``model(model.prepare(specs))`` under ``torch.no_grad()``;
* fast: ``fast(fast.prepare(specs))`` with ``fast = neural.fast.fast_rollout(model)``; for the
  tree models up to ``neural.fast.JIT_ROWS`` rows this is the compiled rollout (numba), whose
  compile time (from an empty cache) is its row's "compile s";
* fast (numpy): the same with ``neural.fast.JIT_ROWS = 0``, the numpy path it replaces there;
* "fast, its calls back to back": tree_attn's fast path timed alone, spec after spec (the other
  rows alternate with the present path, whose torch calls evict the fast path's weights and code
  from the caches between its calls).

The "vs oracle" column is against the NLP alone, to its first witness: the fastest part of the
oracle. A line after the table times the back-to-back fast path once more, beside the whole oracle
call (``oracle.certify``: the NLP, then the MILP relaxation for a proof or a bound, as ``study
solve`` runs it), whose median is the oracle's time to certify.

Batch 1: median over ``--specs`` different specifications (both paths on the same spec, one
after the other, after a warm-up); batch 1000: the best of 3 calls on one batch, per spec.
The NLP oracle's time to a witness (``NLPOracle``, warm cache, its ``solve_time_s`` to the first
witness) is sampled between the network's calls, and each row's ratio to it uses the solves
taken beside that row, so both sides of every ratio see the same machine load.
``--candidates`` adds the alternatives measured for the fast decoder, end to end (fast.prepare
and the numpy encoder in front of each): the fused decoder in eager torch (what the fast path
runs above ``neural.fast.NUMPY_ROWS`` rows), a functional form of it (no in-place writes) in
eager torch, ``torch.jit.trace`` of that, ``torch.compile`` of the fused one (minutes to
compile) and, when installed, onnxruntime on the functional form's ONNX export; compile /
export time is its own column. Ratios compare paths timed in this process; absolute times depend on the machine's load.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy: one thread for both libraries
if "NUMBA_CACHE_DIR" not in os.environ:  # before numba: a fresh cache, so its compile time is measured
    import tempfile as _tempfile

    os.environ["NUMBA_CACHE_DIR"] = _tempfile.mkdtemp(prefix="bench_inference_numba_")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import shutil  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from types import SimpleNamespace  # noqa: E402
from typing import Any, Callable  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

from benchmarks.paired_timing import _Certify, _Oracle, _paired_best_ms, _paired_ms  # noqa: E402
from neural import fast as nf  # noqa: E402
from neural.model import PAPER_MODELS, STLController  # noqa: E402
from specs import sampler, templates  # noqa: E402


def _model(cfg: Any) -> STLController:
    torch.manual_seed(0)
    return STLController(cfg).eval()


def _paths(model: STLController) -> dict[str, Callable[[list], Any]]:
    fast = nf.fast_rollout(model)

    def present(specs: list) -> Any:
        with torch.no_grad():
            return model(model.prepare(specs))

    def numpy_path(specs: list) -> Any:
        with nf.numpy_path():
            return fast(fast.prepare(specs))

    paths = {"present": present, "fast": lambda specs: fast(fast.prepare(specs))}
    if fast._jit:
        paths["fast (numpy)"] = numpy_path
    return paths


def _jit_compile_s(model: STLController, spec: Any) -> float:
    """Seconds of the compiled rollout's first call (numba compiling, or loading its cache)."""
    fast = nf.fast_rollout(model)
    if not fast._jit:
        return 0.0
    t0 = time.perf_counter()
    fast(fast.prepare([spec]))
    return time.perf_counter() - t0


# ---- candidates for the fast decoder (the numpy encoder in front of each) ----

def _sinc_export(z: torch.Tensor) -> torch.Tensor:
    small = z.abs() < 1e-4  # ONNX has no sinc
    return torch.where(small, 1 - z * z / 6, torch.sin(z) / torch.where(small, torch.ones_like(z), z))


def _functional_decoder(w: Any, tw: Any, system: Any) -> Callable[..., Any]:
    """neural.fast's fused decoder without in-place writes into views (what tracing and ONNX
    export need); K = 1, attention, the unicycle, no time input (tree_attn)."""
    assert w.time_col is None and w.attention and w.unicycle
    H, T, m, A, L = w.H, w.T, w.m, w.A, w.L
    math_ns = SimpleNamespace(sin=torch.sin, cos=torch.cos, sinc=_sinc_export)

    def dec(summary: torch.Tensor, nodes: torch.Tensor, index: torch.Tensor, mask: torch.Tensor) -> Any:
        base = torch.addmm(tw.b0, summary, tw.w_spec)
        ones = torch.ones_like(base[:, :1])
        proj = torch.addmm(tw.b_mem, nodes, tw.w_mem)
        keys = proj[:, :A][index]
        maskf = mask.to(proj.dtype)
        memaug = torch.cat([proj[:, A:][index] * maskf[..., None], maskf[..., None]], -1)
        x = tw.x0.expand(base.shape[0], w.n)
        hs = [torch.zeros_like(base[:, :H]) for _ in range(L)]
        cs = [torch.zeros_like(base[:, :H]) for _ in range(L)]
        hq = torch.zeros_like(base[:, :tw.w_top.shape[1]])
        controls, states = [], [x]
        for _ in range(T):
            phi = torch.cat([x[:, :2], torch.sin(x[:, 2:3]), torch.cos(x[:, 2:3])], 1)
            for i, (_, _, wmat, add) in enumerate(tw.layers):
                if i == 0:
                    g = torch.addmm(base, torch.cat([ones, phi, hs[0]], 1), wmat)
                elif i == L - 1:
                    g = torch.cat([hs[i - 1], hs[i], ones], 1) @ wmat
                else:
                    g = torch.addmm(add, torch.cat([hs[i - 1], hs[i]], 1), wmat)
                g = torch.tanh(g)
                sig = g[:, :3 * H] * 0.5 + 0.5
                cs[i] = sig[:, 2 * H:] * cs[i] + sig[:, H:2 * H] * g[:, 3 * H:]
                hs[i] = sig[:, :H] * torch.tanh(cs[i])
            e = torch.exp(torch.tanh(keys + hq[:, None, m:]) @ tw.w_score)
            nd = torch.bmm(e[:, None, :], memaug)[:, 0]
            hq = torch.cat([hs[-1], ones], 1) @ tw.w_top
            u = tw.u_mid + tw.u_scale * torch.tanh(hq[:, :m] + nd[:, :m] / nd[:, m:])
            x = torch.stack(system.step(tuple(x[:, j] for j in range(w.n)), (u[:, 0], u[:, 1]), math_ns), -1)
            controls.append(u)
            states.append(x)
        return torch.stack(controls, 1), torch.stack(states, 1)

    return dec


def _candidates(model: STLController, one: list, big: list) -> dict[str, tuple[Callable[[list], Any], float]]:
    """name -> (specs -> rollout, compile/export seconds) for each decoder candidate, end to end
    (fast.prepare and the numpy encoder in front of each), checked against model.forward."""
    fast = nf.fast_rollout(model)
    w, system = fast._w, model.problem.system
    tw = nf._TorchWeights(w, torch.device("cpu"))
    tmath = nf.math_for("torch")

    def encoded(specs: list) -> tuple[torch.Tensor, ...]:
        enc = nf._ENCODERS[w.encoder](w, fast.prepare(specs))
        return tuple(torch.from_numpy(np.ascontiguousarray(a)) for a in enc)

    def fused(*enc: torch.Tensor) -> Any:
        return nf._decode_torch(w, tw, system, tmath, *enc, 1)

    functional = _functional_decoder(w, tw, system)
    with torch.no_grad():
        ref = model(model.prepare(one[:7])).states.numpy()
    out: dict[str, tuple[Callable[[list], Any], float]] = {}

    def add(name: str, dec: Callable[..., Any], build: float) -> None:
        def call(specs: list) -> Any:
            with torch.no_grad():
                return dec(*encoded(specs))

        err = float(np.abs(np.asarray(call(one[:7])[1]) - ref).max())
        if err > 1e-5:
            print(f"{name}: differs from model.forward by {err:.1e}")
        out[name] = (call, build)

    add("cand: fused decoder in eager torch", fused, 0.0)
    add("cand: functional decoder in eager torch", functional, 0.0)
    try:
        t0 = time.perf_counter()
        with torch.no_grad():
            traced = torch.jit.trace(functional, encoded(one[:7]), check_trace=False)
            traced(*encoded(one[:7]))
        add("cand: torch.jit.trace (functional)", traced, time.perf_counter() - t0)
    except Exception as exc:  # noqa: BLE001 - a benchmark reports what fails
        print(f"torch.jit.trace failed: {type(exc).__name__}: {str(exc).splitlines()[-1][:160]}")
    # a fresh inductor cache: the compile time a first use pays (one for batch 1, one for larger)
    os.environ["TORCHINDUCTOR_CACHE_DIR"] = tempfile.mkdtemp(prefix="bench_inference_inductor_")
    try:
        compiled = torch.compile(fused, dynamic=True)
        t0 = time.perf_counter()
        with torch.no_grad():
            compiled(*encoded(one[:1]))
            compiled(*encoded(one[:7]))
        add("cand: torch.compile (fused, dynamic)", compiled, time.perf_counter() - t0)
    except Exception as exc:  # noqa: BLE001
        print(f"torch.compile failed: {type(exc).__name__}: {str(exc).splitlines()[-1][:160]}")
    try:
        import onnxruntime as ort  # optional: measured when installed
    except ImportError:
        print("onnxruntime not installed: its candidate skipped")
        return out
    import io
    import warnings

    class Decoder(torch.nn.Module):
        def forward(self, *enc: torch.Tensor) -> Any:
            return functional(*enc)

    names = ["summary", "nodes", "index", "mask"]
    t0 = time.perf_counter()
    buf = io.BytesIO()
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")
        torch.onnx.export(Decoder(), encoded(one[:1]), buf, dynamo=False, input_names=names,
                          dynamic_axes={"summary": {0: "B"}, "nodes": {0: "M"}, "index": {0: "B", 1: "N"},
                                        "mask": {0: "B", 1: "N"}})
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = opts.inter_op_num_threads = 1
    sess = ort.InferenceSession(buf.getvalue(), opts, providers=["CPUExecutionProvider"])
    build = time.perf_counter() - t0
    feeds = [i.name for i in sess.get_inputs()]
    add("cand: onnxruntime (functional export)", lambda *enc: sess.run(
        None, {n: t.numpy() for n, t in zip(names, enc) if n in feeds}), build)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--specs", type=int, default=200, help="specs timed one at a time (median)")
    ap.add_argument("--big", type=int, default=1000, help="specs in the batched call")
    ap.add_argument("--oracle-specs", type=int, default=20, help="specs timed with the oracle (0 to skip)")
    ap.add_argument("--candidates", action="store_true", help="also time the fast decoder's alternatives")
    args = ap.parse_args()
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    variants = templates.variants()
    one = [sampler.sample_spec(variants[i % len(variants)], rng) for i in range(args.specs)]
    big = [sampler.sample_spec(variants[i % len(variants)], rng) for i in range(args.big)]
    # the oracle's specs: its own draws, after 54 that warm its parametric NLPs
    oracle = None
    if args.oracle_specs:
        warm = [sampler.sample_spec(v, rng) for v in variants]
        oracle = _Oracle(warm, [sampler.sample_spec(variants[i % len(variants)], rng)
                                for i in range(args.oracle_specs)])
    every = max(1, len(one) // max(args.oracle_specs, 1))
    # path, batch, ms per spec, ratio to present, ratio to the oracle, compile s
    rows: list[tuple[str, int, float, float | None, float | None, float]] = []

    def add(model_name: str, paths: dict[str, Callable[[list], Any]], batches: tuple[int, ...],
            build: dict[str, float] | None = None) -> None:
        build = build or {}
        if 1 in batches:
            ms, o = _paired_ms({k: (lambda s, f=f: f([s])) for k, f in paths.items()}, one, oracle, every)
            for k, v in ms.items():
                rows.append((f"{model_name}: {k}", 1, v, ms["present"] / v, o / v if o else None, build.get(k, 0.0)))
        if args.big in batches:
            total, o = _paired_best_ms({k: (lambda f=f: f(big)) for k, f in paths.items()}, oracle=oracle)
            ms = {k: v / len(big) for k, v in total.items()}
            for k, v in ms.items():
                rows.append((f"{model_name}: {k}", args.big, v, ms["present"] / v, o / v if o else None,
                             build.get(k, 0.0)))

    # ---- tree_attn: batch 1 and batched (with the candidates, timed side by side) ----
    model = _model(PAPER_MODELS["tree_attn"])
    t0 = time.perf_counter()
    fast = nf.fast_rollout(model)
    build_s = time.perf_counter() - t0
    jit_s = _jit_compile_s(model, one[0])
    paths = _paths(model)
    cand = _candidates(model, one, big) if args.candidates else {}
    add("tree_attn", {**paths, **{k: f for k, (f, _) in cand.items()}}, (1, args.big),
        {"fast": jit_s, **{k: b for k, (_, b) in cand.items()}})
    # the fast path on its own, spec after spec (a controller serving one spec at a time): no
    # present call in between to evict its weights and code from the caches; the oracle as above
    alone, o = _paired_ms({"fast": lambda s: fast(fast.prepare([s]))}, one, oracle, every)
    rows.append(("tree_attn: fast, its calls back to back", 1, alone["fast"], None, o / alone["fast"] if o else None,
                 0.0))
    certified = None  # the same, against the whole oracle call (certify)
    if oracle:
        cert = _Certify(oracle)
        by_cert, oc = _paired_ms({"fast": lambda s: fast(fast.prepare([s]))}, one, cert, every)
        certified = (by_cert["fast"], oc, len(cert.times))
    with torch.no_grad():
        pieces, _ = _paired_ms({"prepare": lambda s: model.prepare([s]),
                             "prepare+encoder": lambda s: model.encoder(model.prepare([s])),
                             "present": lambda s: model(model.prepare([s])),
                             "fast.prepare": lambda s: fast.prepare([s]),
                             "fast": lambda s: fast(fast.prepare([s]))}, one)
        big_pieces = {k: v / len(big) for k, v in _paired_best_ms({
            "prepare": lambda: model.prepare(big), "present": lambda: model(model.prepare(big)),
            "fast.prepare": lambda: fast.prepare(big), "fast": lambda: fast(fast.prepare(big))})[0].items()}
    # ---- hypotheses K = 4 ----
    k4 = _model(dataclasses.replace(PAPER_MODELS["tree_attn"], hypotheses=4))
    add("tree_attn K=4", _paths(k4), (1, args.big))
    # ---- the other five, batch 1 ----
    for name, cfg in PAPER_MODELS.items():
        if name != "tree_attn":
            add(name, _paths(_model(cfg)), (1,))
    oracle_ms = oracle.median_ms(0) if oracle else None
    print(f"inference without gradients, CPU, 1 thread; batch 1: median over {len(one)} specs, "
          f"batch {args.big}: best of 3, per spec; rows of one model and batch timed side by side")
    print(f"{'path':<50} {'batch':>5} {'ms/spec':>9} {'vs present':>10} {'vs oracle':>9} {'compile s':>9}")
    for path, b, v, ratio, vs_oracle, build in rows:
        vs = f"{vs_oracle:8.1f}x" if vs_oracle else f"{'-':>9}"
        vp = f"{ratio:>9.1f}x" if ratio else f"{'-':>10}"
        print(f"{path:<50} {b:>5} {v:>9.4f} {vp} {vs} {build:>9.2f}")
    if oracle_ms:
        print(f"{'oracle (NLP, warm cache, to first witness)':<50} {1:>5} {oracle_ms:>9.4f} {'':>10} "
              f"{1.0:>8.1f}x {'':>9}")
        print(f"(oracle: {len(oracle.times)} solves of {len(oracle.specs)} specs taken between the rows' calls; "
              f"each row's 'vs oracle' uses the solves beside it)")
    if certified:
        f_ms, c_ms, n_c = certified
        print(f"tree_attn, batch 1, fast with its calls back to back against the whole oracle call (certify: the "
              f"NLP, then the MILP relaxation; the {n_c} of its calls taken between the network's that certify): "
              f"fast {f_ms:.4f} ms, certify median {c_ms:.2f} ms: {c_ms / f_ms:.1f}x")
    p, bp = pieces, big_pieces
    print(f"\ntree_attn, batch 1 (ms): present {p['present']:.3f} = prepare {p['prepare']:.3f} + encoder "
          f"{p['prepare+encoder'] - p['prepare']:.3f} + decoder (prepare + encoder "
          f"{100 * p['prepare+encoder'] / p['present']:.0f}%); fast {p['fast']:.3f}, of which fast.prepare "
          f"(neural.encoding) {p['fast.prepare']:.3f} ({100 * p['fast.prepare'] / p['fast']:.0f}%)")
    forward = (bp['present'] - bp['prepare']) / (bp['fast'] - bp['fast.prepare'])
    print(f"tree_attn, batch {args.big} (ms per spec): present {bp['present']:.4f} (prepare {bp['prepare']:.4f}), "
          f"fast {bp['fast']:.4f} (fast.prepare {bp['fast.prepare']:.4f}); without the preparing {forward:.1f}x")
    print(f"fast path build (weights rearranged once per model): {build_s * 1e3:.1f} ms")
    if "TORCHINDUCTOR_CACHE_DIR" in os.environ and "bench_inference_inductor_" in os.environ["TORCHINDUCTOR_CACHE_DIR"]:
        shutil.rmtree(os.environ["TORCHINDUCTOR_CACHE_DIR"], ignore_errors=True)  # the candidates' fresh cache
    if "bench_inference_numba_" in os.environ.get("NUMBA_CACHE_DIR", ""):
        shutil.rmtree(os.environ["NUMBA_CACHE_DIR"], ignore_errors=True)  # the compiled rollout's fresh cache


if __name__ == "__main__":
    main()
