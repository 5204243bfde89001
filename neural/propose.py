"""The network alone: one forward pass, K proposals per specification, the best by exact robustness.

A multi-hypothesis controller (``ModelConfig.hypotheses = K``) rolls out K trajectories for
each specification from one encoding; :func:`propose` scores every rollout with the exact
robustness (:func:`stl.robustness_batch`, one compiled plan repeated K times) and returns
each specification's best. There are no gradient steps: this is what "the network alone"
means for such a controller. A single-hypothesis controller is scored the same way.
On a problem with state bounds the rollouts are ranked by their exact robustness capped by
their bound margin (negative outside the bounds), as refinement keeps them; the robustness
reported is the formula's own.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch
from torch import nn

import stl
from neural.fast import fast_rollout
from neural.model import MAX_HYPOTHESES, STLController
from specs.spec import Spec, starts_of
from stl.semantics import compile_plan, repeat_plan

#: the default spread of :func:`with_sampled_hypotheses`, chosen on the training specifications
#: (``benchmarks/bench_hypotheses.py --samples``; results/hypotheses/README.md)
SAMPLE_SPREAD = 0.5


@dataclass(frozen=True)
class Proposal:
    """The chosen rollouts of B specifications."""

    controls: np.ndarray
    """(B, T, m) float64"""
    states: np.ndarray
    """(B, T+1, n) float64, the model's own torch rollout"""
    robustness: np.ndarray
    """(B,) exact robustness of the chosen rollouts"""
    chosen: np.ndarray
    """(B,) int, the hypothesis each spec keeps"""
    all_robustness: np.ndarray
    """(B, k) exact robustness of every hypothesis rolled out"""
    ranked: np.ndarray | None = None
    """(B, top) int, each spec's ``top`` best hypotheses, best first (ties: lower index first);
    ``ranked[:, 0]`` is ``chosen``"""
    ranked_controls: np.ndarray | None = None
    """(B, top, T, m) float64, their controls"""


def propose(model: STLController, specs: Sequence[Spec], hypotheses: int | None = None,
            batch: object | None = None, fast: bool = True, top: int = 1, early: int | None = None) -> Proposal:
    """Roll out the first ``hypotheses`` (default all) of each spec, keep the best; no gradient.

    ``batch``: the already prepared encoder input of these specs (skips :meth:`prepare`).
    ``fast``: the rollout by :mod:`neural.fast` (the same numbers to 1e-5, several times
    faster) where it knows the architecture (any system: the unicycle's step and features written
    out, another system's its own), from the problem's x0; False: the model's own torch forward pass.
    ``top``: also rank each spec's ``top`` best hypotheses (``Proposal.ranked``; at most k are).
    ``early``: roll out the first ``early`` hypotheses, and all k only for the specs none of them
    satisfies (score <= 0): every spec succeeds exactly where it does with all k, at the cost of
    ``early`` rollouts where one of those succeeds, but a satisfied spec keeps the best of the first
    ``early``, not of all k. ``all_robustness`` is NaN for the hypotheses not rolled out; ``top``
    must then be at most ``early``. None (or ``early >= k``): all k for every spec.
    Each spec's ``x0`` is its start (a set's ``x0`` column; every spec has one or none); None: the
    system's x0. Given, the fast path runs its numpy (or torch) decoder from them, not the compiled one.
    """
    if not specs:
        raise ValueError("nothing to propose for: no specifications")
    x0 = starts_of(specs)
    k = model.cfg.hypotheses if hypotheses is None else hypotheses
    if not (isinstance(top, int) and not isinstance(top, bool) and top >= 1):
        raise ValueError(f"top must be a positive integer, got {top!r}")
    if early is not None and not (isinstance(early, int) and not isinstance(early, bool) and 1 <= early):
        raise ValueError(f"early must be a positive integer or None, got {early!r}")
    if early is not None and early < k and top > early:
        raise ValueError(f"top ({top}) must be at most early ({early}): a spec may have only early rollouts")
    for s in specs:
        model.problem.check_horizon(s.formula)
    B = len(specs)
    if x0 is not None:
        x0 = np.asarray(x0, dtype=np.float64)
        if x0.shape != (B, model.problem.system.state_dim) or not np.isfinite(x0).all():
            raise ValueError(f"x0 must be ({B}, {model.problem.system.state_dim}) finite starts, got {x0.shape}")
    if early is None or early >= k:
        controls, states, rho, score = _scored(model, specs, k, batch, fast, x0)
    else:
        first = _scored(model, specs, early, batch, fast, x0)
        controls, states, rho, score = (np.full((B, k) + a.shape[2:], np.nan) for a in first)
        for full, part in zip((controls, states, rho, score), first):
            full[:, :early] = part
        rest = np.flatnonzero(first[3].max(axis=1) <= 0)  # no rollout satisfies: all k for these
        if rest.size:
            more = _scored(model, [specs[i] for i in rest], k, None, fast, None if x0 is None else x0[rest])
            for full, part in zip((controls, states, rho, score), more):
                full[rest] = part
    ranked = np.argsort(-score, axis=1, kind="stable")[:, :min(top, k)]  # ties -> the lower index first; NaN last
    chosen = ranked[:, 0]  # so hypothesis 0 wins a tie
    spec = np.arange(B)
    return Proposal(controls[spec, chosen], states[spec, chosen], rho[spec, chosen], chosen, rho,
                    ranked, controls[spec[:, None], ranked])


def _scored(model: STLController, specs: Sequence[Spec], k: int, batch: object | None, fast: bool,
            x0: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """controls (B, k, T, m), states (B, k, T+1, n) float64 of the first k hypotheses, their exact
    robustness (B, k) and their score (B, k): the robustness capped by the bound margin where the
    problem has state bounds (< 0 outside them)."""
    runner = None
    if fast:
        try:
            runner = fast_rollout(model)
        except ValueError:  # an architecture the fast path does not know (a new encoder): the model's own pass
            runner = None
    if runner is not None:
        roll = runner(runner.prepare(specs) if batch is None else batch, hypotheses=k, numpy=True, x0=x0)
        states, controls = roll.states.astype(np.float64), roll.controls.astype(np.float64)
    else:
        start = None if x0 is None else torch.as_tensor(x0, dtype=model.x0.dtype, device=model.x0.device)
        with torch.no_grad():
            roll = model(model.prepare(specs) if batch is None else batch, hypotheses=k,
                         **({} if start is None else {"x0": start}))
        states = roll.states.double().cpu().numpy()
        controls = roll.controls.double().cpu().numpy()
    B = len(specs)
    if B == 1:  # one formula: its tree on the k rollouts costs less than compiling a plan
        rho = np.asarray(stl.robustness(specs[0].formula, states, specs[0].regions_dict),
                         dtype=np.float64).reshape(1, k)
    else:
        plan = repeat_plan(compile_plan([s.formula for s in specs], [s.regions_dict for s in specs]), k)
        rho = stl.robustness_batch(plan, states).reshape(B, k)
    score = rho if not model.problem.has_state_bounds else \
        np.minimum(rho, model.problem.bound_margins(states).reshape(B, k))  # < 0 outside the bounds
    return controls.reshape((B, k) + controls.shape[1:]), states.reshape((B, k) + states.shape[1:]), rho, score


def with_sampled_hypotheses(model: STLController, samples: int, spread: float = SAMPLE_SPREAD,
                            seed: int = 0) -> STLController:
    """The same controller with ``samples`` more hypotheses, drawn around its learned ones.

    Sample s is the learned embedding ``s mod K`` plus Gaussian noise of standard deviation
    ``spread`` times the learned embeddings' own (one number, over all their entries), from a
    generator seeded by ``seed``, so the proposals are reproducible. Every other weight is
    shared (not copied); hypotheses 0..K-1 stay the trained ones, so ``hypotheses=K`` gives
    the trained model's proposals. The network alone is still one forward pass and an exact
    check, over K + samples rollouts. Needs a multi-hypothesis model (K >= 2).
    """
    K = model.cfg.hypotheses
    if K < 2:
        raise ValueError("sampled hypotheses need a multi-hypothesis controller (hypotheses >= 2)")
    if not (isinstance(samples, int) and not isinstance(samples, bool) and 0 <= samples <= MAX_HYPOTHESES - K):
        raise ValueError(f"samples must be an integer in 0..{MAX_HYPOTHESES - K} for this model, got {samples!r}")
    if not (isinstance(spread, (int, float)) and 0 <= spread < math.inf):
        raise ValueError(f"spread must be a finite number >= 0, got {spread!r}")
    if samples == 0:
        return model
    learned = model.hypothesis_embedding.detach()
    gen = torch.Generator().manual_seed(seed)
    noise = torch.randn(samples, learned.shape[1], generator=gen).to(learned)
    extra = learned[torch.arange(samples) % K] + spread * learned.std() * noise
    wide = copy.copy(model)  # a shallow copy: the same modules and parameters
    wide._parameters = dict(model._parameters)
    wide.hypothesis_embedding = nn.Parameter(torch.cat([learned, extra]), requires_grad=False)
    wide.cfg = dataclasses.replace(model.cfg, hypotheses=K + samples)
    return wide


def win_shares(chosen: np.ndarray, k: int) -> np.ndarray:
    """(k,) fraction of specifications each hypothesis wins."""
    return np.bincount(np.asarray(chosen, dtype=np.int64), minlength=k)[:k] / max(len(chosen), 1)
