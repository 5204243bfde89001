"""Scoring controllers: exact robustness of their rollouts on a set of specifications."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pandas as pd

from neural.data import SpecSet, check_starts
from neural.model import STLController
from neural.propose import propose
from neural.refine import RefineConfig
from neural.refine import refine as refine_batch


def evaluate(model: STLController, specs: SpecSet, batch_size: int = 512, with_states: bool = False,
             refine: RefineConfig | None = None, hypotheses: int | None = None,
             early: int | None = None, progress: bool = False) -> pd.DataFrame:
    """Exact robustness of the controller's rollouts: one row per spec (robustness, success).

    A multi-hypothesis controller rolls out its first ``hypotheses`` (default all) and keeps
    each spec's best (:func:`neural.propose.propose`); the frame then gains ``hypothesis``,
    the one chosen. ``with_states``: add ``neural_states``, each rollout (T+1, n) as JSON
    text (rounded to 1e-4). ``refine``: score the controls after test-time refinement
    (:mod:`neural.refine`) from that proposal instead, and add ``network_robustness``, the
    proposal's own, and ``network_success`` (with ``refine.starts`` > 1, ``hypothesis`` is the one
    whose refined controls were kept). A problem with state bounds adds ``within_bounds``, and
    success (the network's too) needs it. ``early``: :func:`neural.propose.propose`'s (the first
    ``early`` hypotheses, all only where none of them succeeds); not with ``refine``. A set with
    its own starts (``specs.x0``) rolls each spec out from its x0 (:func:`neural.data.check_starts`
    refuses them for a controller trained without a start distribution).
    ``progress``: a bar of the refinement's steps on stderr (with ``refine``).
    """
    if early is not None and refine is not None:
        raise ValueError("early applies to the network alone, not with refine")
    check_starts(specs, model.problem)
    was_training = model.training
    model.eval()
    bounded = model.problem.has_state_bounds
    out, first, first_ok, picked, texts, within = [], [], [], [], [], []
    bar = _refine_bar(refine.steps * -(-len(specs) // batch_size)) if progress and refine is not None else None
    for lo in range(0, len(specs), batch_size):
        part = list(specs.specs[lo:lo + batch_size])
        if refine is not None:
            res = refine_batch(model, part, refine, batch_size=batch_size, hypotheses=hypotheses,
                               on_step=None if bar is None else lambda: bar.update(1))
            states = res.states
            out.append(res.robustness)
            first.append(res.initial_robustness)
            first_ok.append(res.initial_robustness > 0 if res.initial_within is None
                            else (res.initial_robustness > 0) & res.initial_within)
            picked.append(res.hypothesis)
        else:
            prop = propose(model, part, hypotheses, early=early)
            states = prop.states
            out.append(prop.robustness)
            picked.append(prop.chosen)
        if with_states:
            texts += [json.dumps(x.round(4).tolist()) for x in states]
        if bounded:
            within += [model.problem.admits(x) for x in states]
    model.train(was_training)
    if bar is not None:
        bar.close()
    rho = np.concatenate(out) if out else np.zeros(0)
    frame = specs.frame.assign(robustness=rho, success=rho > 0)
    if bounded:
        frame = frame.assign(within_bounds=np.array(within, dtype=bool), success=(rho > 0) & np.array(within, bool))
    if model.cfg.hypotheses > 1:
        frame = frame.assign(hypothesis=np.concatenate(picked) if picked else np.zeros(0, dtype=int))
    if refine is not None:
        frame = frame.assign(network_robustness=np.concatenate(first) if first else np.zeros(0),
                             network_success=np.concatenate(first_ok) if first_ok else np.zeros(0, dtype=bool))
    return frame.assign(neural_states=texts) if with_states else frame


def _refine_bar(total: int) -> Any:
    import sys

    from tqdm import tqdm

    return tqdm(total=total, unit="step", desc="refining", file=sys.stderr, dynamic_ncols=True)


def summarize(frame: pd.DataFrame) -> dict[str, Any]:
    """``study evaluate``'s object: success rate, mean robustness, n, per type (and hypothesis shares)."""
    per = {}
    if "type" in frame:
        for key, g in frame.groupby("type", sort=True):
            per[str(key)] = {"success_rate": float(g.success.mean()), "mean_robustness": float(g.robustness.mean()),
                             "n": int(len(g))}
    out = {"success_rate": float(frame.success.mean()) if len(frame) else float("nan"),
           "mean_robustness": float(frame.robustness.mean()) if len(frame) else float("nan"),
           "n": int(len(frame)), "per_template": per}
    if "hypothesis" in frame:  # a multi-hypothesis controller: how often each hypothesis was chosen
        counts = frame["hypothesis"].value_counts().sort_index()
        out["hypothesis_shares"] = {str(int(k)): float(v / len(frame)) for k, v in counts.items()}
    return out
