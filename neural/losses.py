"""Training losses: smooth robustness of the rollouts, and imitation of oracle demonstrations.

Single-hypothesis controllers get the paper's losses unchanged. Over K hypotheses both are
relaxed winner-take-all (:func:`wta_weights`): each spec's best hypothesis (highest smooth
robustness, or nearest to the demonstration) takes weight 1 - eps, every other eps / (K - 1).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable

import numpy as np
import torch

from neural.data import Demonstrations
from neural.model import STLController
from specs import sampler
from specs.spec import starts_of
from stl import smooth_torch
from stl.regions import check_regions
from stl.semantics import Plan, compile_plan, repeat_plan

if TYPE_CHECKING:
    from neural.train_config import TrainConfig


def wta_weights(scores: torch.Tensor, epsilon: float, best: str) -> torch.Tensor:
    """Relaxed winner-take-all weights (B, K) for scores (B, K): 1 - eps on each row's winner
    (``best`` = "max" or "min"), eps / (K - 1) elsewhere; rows sum to 1. No gradient."""
    k = scores.shape[1]
    win = scores.detach().argmax(1) if best == "max" else scores.detach().argmin(1)
    w = torch.full_like(scores, epsilon / (k - 1)).detach()
    return w.scatter(1, win[:, None], 1 - epsilon)


@dataclass(frozen=True)
class EncodedBatch:
    """The numpy half of a :class:`PreparedBatch` (no tensors: what a prefetch process sends)."""

    size: int
    """B, the number of specifications"""
    encoded: Any
    """``model.encode(specs)``"""
    plan: Plan
    """numpy plan, each formula repeated for the model's K hypotheses"""
    starts: np.ndarray | None = None
    """(B, n) each spec's own start (``Specification.x0``, :func:`specs.spec.starts_of`), or None where none has one"""


@dataclass(frozen=True)
class PreparedBatch:
    """A robustness batch with its per-spec Python work done (what :mod:`neural.train_fast` makes
    ahead of time): B specs' encoder input and the compiled plan (K rows per spec)."""

    size: int
    """B, the number of specifications"""
    encoded: Any
    """``model.prepare(specs)``"""
    plan: Plan
    """numpy plan, each formula repeated for the model's K hypotheses"""
    torch_plan: Plan | None = None
    """the same on the model's device (:func:`stl.smooth_torch.plan_to_torch`), for a compiled objective"""
    starts: np.ndarray | None = None
    """(B, n) each spec's own start where every spec has one (:class:`EncodedBatch`), else None"""


def encode_batch(model: STLController, specs: "list[sampler.Specification]") -> EncodedBatch:
    """The numpy half of :func:`prepare_batch`: encode the formulas and compile their plan."""
    plan = repeat_plan(compile_plan([s.formula for s in specs], [check_regions(s.regions_dict) for s in specs]),
                       model.cfg.hypotheses)
    starts = starts_of(specs)
    return EncodedBatch(len(specs), model.encode(specs), plan, None if starts is None else np.array(starts, np.float64))


def finish_batch(model: STLController, batch: EncodedBatch, on_device: bool = False) -> PreparedBatch:
    """The tensor half of :func:`prepare_batch`."""
    return PreparedBatch(batch.size, model.to_input(batch.encoded), batch.plan,
                         smooth_torch.plan_to_torch(batch.plan, model.u_min.device) if on_device else None,
                         batch.starts)


def prepare_batch(model: STLController, specs: "list[sampler.Specification]", on_device: bool = False) -> PreparedBatch:
    """The per-spec work of :func:`robustness_loss`: encode the formulas and compile their plan."""
    return finish_batch(model, encode_batch(model, specs), on_device)


def robustness_loss(model: STLController, batch: "list[sampler.Specification] | PreparedBatch", beta: float,
                    cfg: TrainConfig, smooth: Callable[[Plan, torch.Tensor, float], torch.Tensor] | None = None,
                    ) -> torch.Tensor:
    """Negative mean smooth robustness of the rollouts (scalar); over K hypotheses, relaxed WTA.
    A problem with state bounds adds them as one more smooth conjunct of every spec.

    ``batch``: the specs, or a :class:`PreparedBatch` of them (the same loss). ``smooth``: a
    compiled :func:`stl.smooth_torch.plan_robustness` (the training fast path), given the plan
    on the model's device; None evaluates it eagerly after the usual checks.
    """
    return robustness_terms(model, batch, beta, cfg, smooth)[0]


def robustness_terms(model: STLController, batch: "list[sampler.Specification] | PreparedBatch", beta: float,
                     cfg: TrainConfig, smooth: Callable[[Plan, torch.Tensor, float], torch.Tensor] | None = None,
                     x0: torch.Tensor | None = None, noise: torch.Tensor | None = None
                     ) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`robustness_loss` and each spec's best smooth robustness over its K rollouts (B,),
    detached. ``x0`` (B, n): each spec's start (None: the system's x0); ``noise`` (B, T, n): a
    disturbance after each step, read back by the decoder (None: none)."""
    k = model.cfg.hypotheses
    prep = batch if isinstance(batch, PreparedBatch) else prepare_batch(model, batch, on_device=smooth is not None)
    if x0 is None and noise is None:  # the paper's path, exactly as it was
        roll = model(prep.encoded)
    else:
        roll = model(prep.encoded, **({"x0": x0} if x0 is not None else {}),
                     **({"noise": noise} if noise is not None else {}))
    if smooth is None:
        rho = smooth_torch.robustness_batch(prep.plan, roll.states, beta=beta)
    else:
        plan = prep.torch_plan if prep.torch_plan is not None else smooth_torch.plan_to_torch(prep.plan, roll.states.device)
        rho = smooth(plan, roll.states, beta)
    if model.problem.has_state_bounds:  # the bounds as one more smooth conjunct (none on the paper's problem)
        rho = model.problem.smooth_within_bounds(rho, roll.states, beta)
    capped = rho if cfg.rho_cap is None else rho.clamp(max=cfg.rho_cap)
    b = prep.size
    best = rho.detach().view(b, k).amax(1)
    if k == 1:
        return -capped.mean(), best
    return -(wta_weights(rho.view(b, k), cfg.wta_epsilon, "max") * capped.view(b, k)).sum(1).mean(), best


def imitation_loss(model: STLController, demo: Demonstrations, rng: np.random.Generator,
                   cfg: TrainConfig) -> torch.Tensor:
    """Mean squared imitation error on a random batch of demonstrations (scalar).

    teacher: the decoder is fed the demonstrated states (B, T+1, n) and its controls are
    matched, scaled by the control range. free: the controller rolls out on its own and its
    state features (positions / workspace, sin and cos of the heading) are matched. Over K
    hypotheses, each demonstration pulls its nearest hypothesis (relaxed WTA). On a problem with
    a start distribution each rollout starts where its demonstration does (its first state).
    """
    idx = rng.choice(len(demo.specs), size=min(cfg.imitation_batch, len(demo.specs)), replace=False)
    batch = model.prepare([demo.specs.formulas[i] for i in idx], [demo.specs.regions[i] for i in idx])
    k, b = model.cfg.hypotheses, len(idx)
    start = {} if model.problem.start is None else {"x0": demo.states[idx][:, 0]}  # the oracle's own x0
    if cfg.imitation_mode == "teacher":
        roll = model(batch, teacher_states=demo.states[idx], **start)
        scale = (model.u_max - model.u_min) / 2
        err = ((roll.controls.view(b, k, *roll.controls.shape[1:]) - demo.controls[idx][:, None]) / scale) ** 2
    else:
        roll = model(batch, **start)
        n = roll.states.shape[-1]
        mine = model.features(roll.states[:, 1:].reshape(-1, n)).view(b, k, -1)
        theirs = model.features(demo.states[idx][:, 1:].reshape(-1, n)).view(b, 1, -1)
        err = (mine - theirs) ** 2
    if k == 1:
        return err.mean()
    per = err.flatten(2).mean(2)  # (B, K)
    return (wta_weights(per, cfg.wta_epsilon, "min") * per).sum(1).mean()
