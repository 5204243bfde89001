"""Refinement from several proposals: success after STEPS steps against the number of starts.

    .venv/bin/python benchmarks/bench_refine_starts.py --model RUN [RUN ...] [--starts 1 2 4 8]
        [--samples 48] [--steps 20] [--check-every 10] [--out results/hypotheses/refine_starts]

Each RUN (a checkpoint or a run directory) proposes with its K learned hypotheses plus
``--samples`` sampled ones (:func:`neural.propose.with_sampled_hypotheses`; 0 for none), and
each spec's N best proposals (by exact robustness) are refined side by side for STEPS batched
Adam steps (:func:`neural.refine.refine`, ``RefineConfig(starts=N)``); each spec keeps its best.
On the certified T1-T4 set and each T'1-T'3 group, one torch thread, every N in this process
(the refinement's own seconds, proposal excluded, are comparable between rows). Writes
``refine_starts.csv`` (success and mean exact robustness at every scored step) and prints it.
Nothing here is a test.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy: BLAS on one thread, as torch is

import argparse  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

import pandas as pd  # noqa: E402
import torch  # noqa: E402

from neural.checkpoint import load_checkpoint  # noqa: E402
from neural.data import load_specs  # noqa: E402
from neural.propose import with_sampled_hypotheses  # noqa: E402
from neural.refine import RefineConfig, refine  # noqa: E402
from specs.spec import spec_list


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", nargs="+", required=True, help="checkpoints or run directories")
    ap.add_argument("--set", default="data/test_main.parquet", help="certified T1-T4 set")
    ap.add_argument("--extra", default="data/test_extra.parquet", help="certified T'1-T'3 set ('' to skip)")
    ap.add_argument("--starts", type=int, nargs="+", default=[1, 2, 4, 8])
    ap.add_argument("--samples", type=int, default=0, help="sampled hypotheses beside the learned K")
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--check-every", type=int, default=10)
    ap.add_argument("--out", default="results/hypotheses/refine_starts")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    sets = [("T1-T4", load_specs(args.set))]
    if args.extra:
        extra = load_specs(args.extra)
        sets += [(g, extra.take(idx)) for g, idx in extra.frame.groupby("group", sort=True).indices.items()]
    rows = []
    for path in args.model:
        p = Path(path)
        model, _ = load_checkpoint(p / "checkpoint.pt" if p.is_dir() else p)
        model.eval()
        if args.samples:
            model = with_sampled_hypotheses(model, args.samples)
        for starts in args.starts:
            cfg = RefineConfig(steps=args.steps, check_every=args.check_every, starts=starts)
            for name, specs in sets:
                res = refine(model, spec_list(specs.formulas, specs.regions), cfg, batch_size=1024)
                for step, rho in zip(res.trace_steps, res.trace):
                    rows.append({"model": p.name if p.is_dir() else p.parent.name, "k": model.cfg.hypotheses,
                                 "starts": starts, "set": name, "n": len(specs), "step": step,
                                 "success": float((rho > 0).mean()), "mean_robustness": float(rho.mean()),
                                 "refine_s": res.seconds})
                print(pd.DataFrame(rows[-1:]).to_string(index=False, header=len(rows) <= len(res.trace_steps)),
                      file=sys.stderr, flush=True)
    frame = pd.DataFrame(rows)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    frame.to_csv(out / "refine_starts.csv", index=False, float_format="%.4f")
    last = frame[frame.step == frame.step.max()]
    print(last.pivot_table(index=["starts", "set"], values=["success", "mean_robustness", "refine_s"],
                           aggfunc="mean").to_markdown(floatfmt=".4f"))


if __name__ == "__main__":
    main()
