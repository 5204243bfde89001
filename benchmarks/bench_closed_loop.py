"""Closed loop under disturbance: a controller against the oracle on the same draws.

The study's closed-loop stage (:func:`study.closed_loop.closed_loop_table`) on any checkpoint,
dataset and problem: scale 0 and the disturbance scales where the oracle's replayed plans lose
about ``--drops`` of their success, four controllers (feedback, reselect, open_loop, mpc) on
common random numbers. Writes ``closed_loop.csv``, ``closed_loop.png`` and ``config.json``
(the arguments, the code revision and the machine) into ``--out``.

    .venv/bin/python benchmarks/bench_closed_loop.py --model CKPT --dataset data/test_main.parquet \\
        --per-type 5 --episodes 3 --out results/closed_loop/paper
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import torch

from infra.provenance import git_revision, write_json
from neural.checkpoint import load_checkpoint
from neural.data import load_specs
from neural.propose import with_sampled_hypotheses
from study.closed_loop import ClosedLoopConfig, closed_loop_table, plans_of
from study.io import read_problem
from study.plots import plot_closed_loop


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", required=True, help="checkpoint")
    ap.add_argument("--dataset", required=True, help="a certified set (with the oracle's controls)")
    ap.add_argument("--problem", default=None, help="the plant: a problem file (default the checkpoint's problem)")
    ap.add_argument("--per-type", type=int, default=5, help="pairs per type (or group) of the set, spread evenly")
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--drops", type=float, nargs="+", default=[0.1, 0.3, 0.5])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--controllers", default="feedback,reselect,open_loop,mpc", help="comma-separated (default all four)")
    ap.add_argument("--samples", type=int, default=0,
                    help="network controllers: also S hypotheses drawn around the learned ones (neural.propose.with_sampled_hypotheses)")
    ap.add_argument("--hybrid-margin", type=float, default=0.1,
                    help="hybrid: the MPC re-plans a step whose best predicted robustness is below this (default 0.1)")
    ap.add_argument("--timing-pairs", type=int, default=20,
                    help="network controllers: pairs also run (and timed) one episode at batch 1 (default 20)")
    ap.add_argument("--reselect-keep", type=int, default=None, help="reselect: candidates kept after step 0 (default all)")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    revision = git_revision()  # before this run's outputs (tracked files) change the tree
    model, _ = load_checkpoint(args.model)
    if args.samples:
        model = with_sampled_hypotheses(model, args.samples)
    problem = read_problem(args.problem) if args.problem else model.problem
    specs = load_specs(args.dataset, state_dim=problem.system.state_dim)
    by = "type" if "type" in specs.frame else "group"
    keep = specs.frame.reset_index().groupby(by, sort=False).head(args.per_type).index
    specs = specs.take(keep)
    cfg = ClosedLoopConfig(episodes=args.episodes, seed=args.seed, keep=args.reselect_keep, hybrid_margin=args.hybrid_margin,
                           timing_pairs=args.timing_pairs,
                           controllers=tuple(args.controllers.split(",")))
    t0 = time.perf_counter()
    table = closed_loop_table(model, specs, problem, cfg, args.drops, x0=specs.x0, plans=plans_of(specs.frame),
                              progress=print)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    table.insert(0, "model", args.model)
    table.to_csv(out / "closed_loop.csv", index=False)
    plot_closed_loop(table, out / "closed_loop.png", f"{Path(args.model).parent.name}: success under disturbance")
    write_json(out / "config.json", {"args": vars(args), "pairs": len(specs), "revision": revision,
                                     "machine": f"{platform.processor() or platform.machine()}, {platform.system()}",
                                     "wall_s": round(time.perf_counter() - t0, 1), "mpc": cfg.mpc.__dict__})
    print(table.to_string(index=False))
    print(json.dumps({"out": str(out), "pairs": len(specs)}))


if __name__ == "__main__":
    main()
