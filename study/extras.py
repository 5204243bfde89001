"""The study's comparisons that use both halves: warm starts, adaptation, attention.

* :func:`warm_start` - the controller's controls as the NLP's initial guess against the
  oracle's own default guess: time to certify and final robustness (the network
  proposes, the solver certifies).
* :func:`adaptation` - on specifications the controller failed: decoder-only fine-tuning
  steps to reach robustness c (Algorithm 1) against training a fresh controller on that
  one specification from scratch.
* :func:`attention_heatmap` - attention weights over the formula's tokens per time step.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch

import stl
from neural.adapt import adapt
from neural.data import SpecSet
from neural.model import STLController
from neural.propose import propose
from neural.sequences import token_texts
from oracle.nlp import NLPOracle
from specs.spec import Spec
from study.plots import save_figure


def warm_start(model: STLController, specs: SpecSet, limit: int) -> pd.DataFrame:
    """One row per spec and start: certified, exact robustness, solve time."""
    oracle = NLPOracle()
    n = min(limit, len(specs))
    batch = specs.specs[:n]  # each from its own x0 where the set has them
    guesses = propose(model, batch).controls  # a multi-hypothesis controller: its best hypothesis
    for spec in batch:  # build every structure's NLP first: time solves, not builds
        oracle.solve(spec, model.problem, starts=1)
    rows = []
    for i, spec in enumerate(batch):
        for start, init in (("oracle default guess", None), ("neural controls", guesses[i])):
            for mode, best in (("certify", False), ("near-optimal", True)):
                res = oracle.solve(spec, model.problem, init_controls=init, best=best, starts=1 if best else None)
                rows.append({"spec": i, "start": start, "mode": mode, "certified": res.certified,
                             "robustness": res.robustness, "solve_time_s": res.solve_time_s})
    return pd.DataFrame(rows)


def summarize_warm_start(df: pd.DataFrame) -> pd.DataFrame:
    return df.groupby(["mode", "start"], as_index=False).agg(
        certified=("certified", "mean"), median_time_s=("solve_time_s", "median"),
        mean_robustness=("robustness", "mean"))


def adaptation(model_path: str, load: Any, specs: SpecSet, failed: np.ndarray, limit: int, c: float,
               max_steps: int, seed: int = 0) -> pd.DataFrame:
    """Steps to robustness >= c: adapting the trained decoder vs a fresh controller from scratch."""
    rows = []
    for i in np.flatnonzero(failed)[:limit]:
        spec = Spec(specs.formulas[i], specs.regions[i])
        model, _ = load(model_path)
        t0 = time.perf_counter()
        steps, rho = adapt(model, spec, c=c, max_steps=max_steps)
        t_adapt = time.perf_counter() - t0
        torch.manual_seed(seed)
        fresh = STLController(model.cfg, model.problem)
        t0 = time.perf_counter()
        s_steps, s_rho = adapt(fresh, spec, c=c, max_steps=max_steps, decoder_only=False)
        rows.append({"spec": int(i), "formula": spec.text, "adapt_steps": steps, "adapt_reached": rho >= c,
                     "adapt_s": t_adapt, "scratch_steps": s_steps, "scratch_reached": s_rho >= c,
                     "scratch_s": time.perf_counter() - t0})
    return pd.DataFrame(rows)


def attention_heatmap(model: STLController, f: stl.Formula, r: dict, path: Path) -> bool:
    """Attention over tokens (sequential encoder) per time step, as a PNG; False if n/a."""
    if model.attention is None or model.cfg.encoder != "seq":
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with torch.no_grad():
        w = model(model.prepare([f], [r])).attention[0].numpy()  # (T, N)
    labels = token_texts(f)
    fig, ax = plt.subplots(figsize=(8, max(3, 0.25 * len(labels))))
    im = ax.imshow(w[:, : len(labels)].T, aspect="auto", cmap="viridis")
    ax.set_yticks(range(len(labels)), labels, fontsize=7)
    ax.set_xlabel("time step t")
    ax.set_title(str(f), fontsize=7)
    fig.colorbar(im, ax=ax, label="attention weight")
    save_figure(fig, path)
    return True
