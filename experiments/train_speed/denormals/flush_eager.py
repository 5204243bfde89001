import dataclasses
import time

import numpy as np
import torch

torch.set_num_threads(1)
from neural.losses import prepare_batch, robustness_loss
from neural.model import PAPER_MODELS, STLController
from neural.train_config import TrainConfig
from specs import sampler, templates

torch.manual_seed(0)
m = STLController(dataclasses.replace(PAPER_MODELS["tree_attn"], hypotheses=16))
variants = templates.variants(templates.TRAIN_TEMPLATES)
rng = np.random.default_rng(0)
specs = [sampler.sample_spec(v, rng) for v in variants]
prep = prepare_batch(m, specs)
cfg = TrainConfig()
for flush in (False, True):
    torch.set_flush_denormal(flush)
    for beta in (10.0, 40.0, 80.0):
        ts = []
        for _ in range(6):
            t0 = time.perf_counter()
            loss = robustness_loss(m, prep, beta, cfg, None); m.zero_grad(); loss.backward()
            ts.append(time.perf_counter() - t0)
        print(f"flush {flush} beta {beta}: {sorted(ts)[2]*1e3:.1f} ms  loss {float(loss):.6f}")
