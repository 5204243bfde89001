"""How the parts scale with the horizon T: a training step, batch-1 inference, the oracle, the until.

    .venv/bin/python -m benchmarks.bench_scaling [--lengths 16 32 64 128] [--oracle-specs 3] --out DIR

One process, one torch thread, CPU. For each T, the paper's unicycle with horizon T (workspace
[0, 5]^2, the templates drawn at horizon T by ``specs.sampler.sampler_for``) and the paper's
tree_attn with its time scale T (untrained: time does not depend on the weights):

* training step: one robustness step of the paper objective (54 template specs, rollout, smooth
  robustness at beta 10, backward, Adam), median of 5 after one warm-up;
* batch 1: ``neural.propose.propose`` on one spec (encoding, rollout, exact check; the compiled
  rollout), median over 20 specs;
* oracle: ``oracle.certify`` to its first witness (``bound=False``, ``best=False``), median over
  ``--oracle-specs`` template specs, with how many it certified;
* until: smooth robustness of ``x[0] > 2 U[0,20] x[1] > 2`` on B = 4096 rollouts, forward and
  forward + backward, median of 3.

Writes ``DIR/scaling.csv`` and ``DIR/scaling.png`` (seconds against T, log-log) and prints a table.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import torch  # noqa: E402

import stl  # noqa: E402
from benchmarks.bench_neural import timed  # noqa: E402
from control.problem import ControlProblem  # noqa: E402
from infra.provenance import git_revision  # noqa: E402
from neural.losses import robustness_terms  # noqa: E402
from neural.model import PAPER_MODELS, STLController  # noqa: E402
from neural.propose import propose  # noqa: E402
from neural.train_config import TrainConfig  # noqa: E402
from oracle.certify import certify  # noqa: E402
from specs import sampler  # noqa: E402
from specs.sampler import sampler_for  # noqa: E402
from stl import smooth_torch  # noqa: E402
from stl.semantics import compile_plan, repeat_plan  # noqa: E402

UNTIL = "x[0] > 2 U[0,20] x[1] > 2"


def _row(T: int, oracle_specs: int) -> dict[str, Any]:
    problem = ControlProblem(T=T)
    cfg = dataclasses.replace(PAPER_MODELS["tree_attn"], time_scale=float(T))
    torch.manual_seed(0)
    model = STLController(cfg, problem)
    rng = np.random.default_rng(T)
    batch = sampler.sample_batch(None, rng, sampler_for(problem))
    opt = torch.optim.Adam(model.parameters(), lr=3e-4)
    tcfg = TrainConfig()

    def step() -> None:
        loss, _ = robustness_terms(model, batch, 10.0, tcfg)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    row: dict[str, Any] = {"T": T, "train_step_s": timed(step, 5)}
    model.eval()
    singles = [[s] for s in sampler.sample_batch(None, rng, sampler_for(problem))[:20]]
    propose(model, singles[0])
    row["batch1_ms"] = 1e3 * float(np.median([timed(lambda s=s: propose(model, s), 3) for s in singles]))
    times, certified = [], 0
    for s in sampler.sample_batch(None, rng, sampler_for(problem))[:oracle_specs]:
        t = time.perf_counter()
        res = certify(s, problem, bound=False, best=False, rng=0)
        times.append(time.perf_counter() - t)
        certified += res.status.value == "feasible"
    row.update(oracle_s=float(np.median(times)), oracle_certified=f"{certified}/{len(times)}")
    plan = repeat_plan(compile_plan([stl.parse(UNTIL)], [{}]), 4096)
    states = torch.randn(4096, T + 1, 3, requires_grad=True)

    def fwd() -> torch.Tensor:
        return smooth_torch.robustness_batch(plan, states, beta=10.0)

    row["until_fwd_s"] = timed(fwd, 3)
    row["until_fwd_bwd_s"] = timed(lambda: fwd().sum().backward(), 3)
    return row


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--lengths", type=int, nargs="+", default=[16, 32, 64, 128])
    p.add_argument("--oracle-specs", type=int, default=3)
    p.add_argument("--out", required=True)
    args = p.parse_args()
    torch.set_num_threads(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    rows = []
    for T in args.lengths:
        rows.append(_row(T, args.oracle_specs))
        print(json.dumps(rows[-1]), flush=True)
    table = pd.DataFrame(rows)
    table.to_csv(out / "scaling.csv", index=False)
    print(table.to_markdown(index=False, floatfmt=".4g"))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for col, label in (("train_step_s", "training step (54 specs)"), ("oracle_s", "oracle, first witness"),
                       ("until_fwd_bwd_s", "until, B = 4096, fwd + bwd")):
        ax.plot(table["T"], table[col], "o-", label=label)
    ax.plot(table["T"], table["batch1_ms"] / 1e3, "o-", label="batch-1 inference")
    ax.set(xscale="log", yscale="log", xlabel="horizon T", ylabel="seconds", xticks=list(table["T"]))
    ax.set_xticklabels([str(t) for t in table["T"]])
    ax.legend(fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "scaling.png", dpi=120)
    (out / "config.json").write_text(json.dumps({"args": vars(args), "revision": git_revision(),
                                                 "wall_s": round(time.perf_counter() - t0, 1)}, indent=2) + "\n")


if __name__ == "__main__":
    main()
