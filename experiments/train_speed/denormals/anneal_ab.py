"""The compiled training step with beta annealed per step: the smooth robustness compiled (now) against eager (before), one process, interleaved."""
import copy
import statistics
import time

import numpy as np
import torch

torch.set_num_threads(1)
import dataclasses

from neural.losses import prepare_batch, robustness_loss
from neural.model import PAPER_MODELS, STLController
from neural.train_config import TrainConfig
from neural.train_fast import adam, compile_for_training
from specs import sampler, templates

cfgm = dataclasses.replace(PAPER_MODELS["tree_attn"], hypotheses=16)
torch.manual_seed(0)
base = STLController(cfgm)
cfg = TrainConfig(compile=True, lr=3e-4, beta_start=10.0, beta_end=40.0)
runs = {}
for name in ("eager robustness", "compiled robustness"):
    m = copy.deepcopy(base)
    smooth = compile_for_training(m)
    runs[name] = (m, smooth if name.startswith("compiled") else None, adam(m.parameters(), cfg))
variants = templates.variants(templates.TRAIN_TEMPLATES)
rng = np.random.default_rng(0)
ts = {k: [] for k in runs}
for it in range(60):
    specs = [sampler.sample_spec(v, rng) for v in variants]
    beta = 10.0 + 30.0 * it / 60
    for name, (m, smooth, opt) in runs.items():
        prep = prepare_batch(m, specs, on_device=smooth is not None)
        t0 = time.perf_counter()
        loss = robustness_loss(m, prep, beta, cfg, smooth)
        opt.zero_grad(set_to_none=True); loss.backward()
        torch.nn.utils.clip_grad_norm_(m.parameters(), 1.0); opt.step()
        if it >= 15:
            ts[name].append(time.perf_counter() - t0)
med = {k: statistics.median(v) * 1e3 for k, v in ts.items()}
print(" | ".join(f"{k}: {v:.1f} ms" for k, v in med.items()), f"| ratio {med['eager robustness'] / med['compiled robustness']:.2f}x")
