"""Refinement's beta (10 default, 40, 80: the models' last training beta) on the committed and independent sets.

    .venv/bin/python -m experiments.hypotheses.refine_beta.run   # writes results/hypotheses/refine_beta/refine_beta.csv
"""
import sys
from pathlib import Path

import pandas as pd
import torch

from neural.checkpoint import load_checkpoint
from neural.data import load_specs
from neural.propose import with_sampled_hypotheses
from neural.refine import RefineConfig, refine
from specs.spec import spec_list

torch.set_num_threads(1)
sets = []
for tag, main, extra in [("committed", "data/test_main.parquet", "data/test_extra.parquet"),
                         ("independent", "results/hypotheses/independent/main_s7.parquet", "results/hypotheses/independent/extra_s7.parquet")]:
    sets.append((tag, "T1-T4", load_specs(main)))
    ex = load_specs(extra)
    sets += [(tag, g, ex.take(idx)) for g, idx in ex.frame.groupby("group", sort=True).indices.items()]
rows = []
for seed in (0, 1, 2):
    p = Path(f"results/hypotheses/runs/tree_attn_h16_d300_im6000_cont48000_pool_oracle_s{seed}/checkpoint.pt")
    model = with_sampled_hypotheses(load_checkpoint(p)[0].eval(), 48)
    for beta in (10.0, 40.0, 80.0):
        cfg = RefineConfig(steps=20, check_every=10, starts=4, beta=beta)
        for tag, name, specs in sets:
            res = refine(model, spec_list(specs.formulas, specs.regions), cfg, batch_size=1024)
            rho = res.trace[-1]
            rows.append(dict(seed=seed, beta=beta, sets=tag, set=name, n=len(specs), success=float((rho > 0).mean()),
                             mean_robustness=float(rho.mean())))
            print(rows[-1], file=sys.stderr, flush=True)
f = pd.DataFrame(rows)
f.to_csv("results/hypotheses/refine_beta/refine_beta.csv", index=False)
print(f.pivot_table(index=["sets", "set"], columns="beta", values="success", aggfunc="mean").to_markdown(floatfmt=".4f"))
print(f.pivot_table(index=["sets", "set"], columns="beta", values="mean_robustness", aggfunc="mean").to_markdown(floatfmt=".4f"))
