"""Training losses: smooth robustness of the rollouts, and imitation of oracle demonstrations.

Single-hypothesis controllers get the paper's losses unchanged. Over K hypotheses both are
relaxed winner-take-all (:func:`wta_weights`): each spec's best hypothesis (highest smooth
robustness, or nearest to the demonstration) takes weight 1 - eps, every other eps / (K - 1).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import torch

from neural.data import Demonstrations
from neural.model import STLController
from stl import smooth_torch, templates
from stl.semantics import compile_plan, repeat_plan
from stl.syntax import check_regions

if TYPE_CHECKING:
    from neural.train import TrainConfig


def wta_weights(scores: torch.Tensor, epsilon: float, best: str) -> torch.Tensor:
    """Relaxed winner-take-all weights (B, K) for scores (B, K): 1 - eps on each row's winner
    (``best`` = "max" or "min"), eps / (K - 1) elsewhere; rows sum to 1. No gradient."""
    k = scores.shape[1]
    win = scores.detach().argmax(1) if best == "max" else scores.detach().argmin(1)
    w = torch.full_like(scores, epsilon / (k - 1)).detach()
    return w.scatter(1, win[:, None], 1 - epsilon)


def robustness_loss(model: STLController, batch: "list[templates.Specification]", beta: float, cfg: TrainConfig) -> torch.Tensor:
    """Negative mean smooth robustness of the rollouts (scalar); over K hypotheses, relaxed WTA."""
    k = model.cfg.hypotheses
    formulas, regions = [s.formula for s in batch], [s.regions_dict for s in batch]
    roll = model(model.prepare(batch))
    if k == 1:
        rho = smooth_torch.robustness_batch(formulas, roll.states, regions, beta=beta)
        return -(rho if cfg.rho_cap is None else rho.clamp(max=cfg.rho_cap)).mean()
    plan = repeat_plan(compile_plan(formulas, [check_regions(r) for r in regions]), k)
    rho = smooth_torch.robustness_batch(plan, roll.states, beta=beta).view(len(batch), k)
    capped = rho if cfg.rho_cap is None else rho.clamp(max=cfg.rho_cap)
    return -(wta_weights(rho, cfg.wta_epsilon, "max") * capped).sum(1).mean()


def imitation_loss(model: STLController, demo: Demonstrations, rng: np.random.Generator,
                   cfg: TrainConfig) -> torch.Tensor:
    """Mean squared imitation error on a random batch of demonstrations (scalar).

    teacher: the decoder is fed the demonstrated states (B, T+1, n) and its controls are
    matched, scaled by the control range. free: the controller rolls out on its own and its
    state features (positions / workspace, sin and cos of the heading) are matched. Over K
    hypotheses, each demonstration pulls its nearest hypothesis (relaxed WTA).
    """
    idx = rng.choice(len(demo.specs), size=min(cfg.imitation_batch, len(demo.specs)), replace=False)
    batch = model.prepare([demo.specs.formulas[i] for i in idx], [demo.specs.regions[i] for i in idx])
    k, b = model.cfg.hypotheses, len(idx)
    if cfg.imitation_mode == "teacher":
        roll = model(batch, teacher_states=demo.states[idx])
        scale = (model.u_max - model.u_min) / 2
        err = ((roll.controls.view(b, k, *roll.controls.shape[1:]) - demo.controls[idx][:, None]) / scale) ** 2
    else:
        roll = model(batch)
        n = roll.states.shape[-1]
        mine = model.features(roll.states[:, 1:].reshape(-1, n)).view(b, k, -1)
        theirs = model.features(demo.states[idx][:, 1:].reshape(-1, n)).view(b, 1, -1)
        err = (mine - theirs) ** 2
    if k == 1:
        return err.mean()
    per = err.flatten(2).mean(2)  # (B, K)
    return (wta_weights(per, cfg.wta_epsilon, "min") * per).sum(1).mean()
