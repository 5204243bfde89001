"""The compiled training step (K = 16 and K = 1), flush-to-zero off/on interleaved, at beta 10 and 40.

    .venv/bin/python -m experiments.train_speed.denormals.flush_ab K   # from the repository root
"""
import dataclasses
import statistics
import sys
import time

import numpy as np
import torch

torch.set_num_threads(1)
from neural.losses import prepare_batch, robustness_loss
from neural.model import PAPER_MODELS, STLController
from neural.train_config import TrainConfig
from neural.train_fast import adam, compile_for_training
from specs import sampler, templates

K = int(sys.argv[1])
torch.manual_seed(0)
m = STLController(dataclasses.replace(PAPER_MODELS["tree_attn"], hypotheses=K))
cfg = TrainConfig(compile=True, lr=1e-4)
smooth = compile_for_training(m)
opt = adam(m.parameters(), cfg)
variants = templates.variants(templates.TRAIN_TEMPLATES)
rng = np.random.default_rng(0)
for beta in (10.0, 40.0):
    ts = {False: [], True: []}
    for it in range(24):
        specs = [sampler.sample_spec(v, rng) for v in variants]
        prep = prepare_batch(m, specs, on_device=True)
        for flush in (False, True):
            torch.set_flush_denormal(flush)
            t0 = time.perf_counter()
            loss = robustness_loss(m, prep, beta, cfg, smooth)
            opt.zero_grad(set_to_none=True); loss.backward(); opt.step()
            if it >= 4:
                ts[flush].append(time.perf_counter() - t0)
    torch.set_flush_denormal(False)
    a, b = statistics.median(ts[False]) * 1e3, statistics.median(ts[True]) * 1e3
    print(f"K={K} beta {beta}: off {a:.1f} ms, flush {b:.1f} ms, {a / b:.2f}x")
