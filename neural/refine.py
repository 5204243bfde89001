"""Test-time refinement: the network proposes controls, a few batched gradient steps improve them.

Each specification's control sequence (T, m) is optimised on its own by Adam on the smooth
robustness of its rollout through the torch dynamics, starting from the controller's
controls (or any given ones). The controls stay within bounds through the same tanh map
the decoder uses: ``u = u_min + (u_max - u_min) (tanh(z) + 1) / 2``. Every
``check_every`` steps, and at the end, the rollouts are scored with *exact* robustness
and each specification keeps its best controls so far, so refinement never returns
worse controls than it started from.

All specifications of a batch are refined at once (one smooth-robustness evaluation over
the batch per step), which is why this is cheap next to one NLP per specification.

A problem with state bounds adds them as one more smooth conjunct (the margins to every
finite bound), and the controls kept are those of the best exact robustness capped by the
margin (negative outside the bounds; the trace holds that score); the robustness reported
is the formula's own.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
import torch

import stl
from control.problem import ControlProblem
from control.systems import rollout
from neural.model import STLController
from neural.propose import Proposal, propose
from specs.spec import Spec, starts_of
from stl import smooth_torch
from stl.semantics import compile_plan


@dataclass(frozen=True)
class RefineConfig:
    """How to refine (``study evaluate|control --refine STEPS``)."""

    steps: int = 50
    """Adam steps on every specification's controls (0: the proposal as it is)"""
    lr: float = 0.05
    """Adam learning rate on the pre-tanh controls"""
    beta: float = 10.0
    """smooth-robustness temperature"""
    check_every: int = 10
    """steps between exact scorings (each spec keeps its best controls)"""
    until: float | None = None
    """if set, stop at the first scoring where every spec of the batch has exact robustness
    >= until (0 steps when the proposal already does): certify fast instead of maximising"""
    starts: int = 1
    """refine each spec's ``starts`` best proposals (its best hypotheses by exact robustness)
    side by side, as B * starts rows, and keep the best result (1: the chosen proposal only)"""

    def __post_init__(self) -> None:
        if not (isinstance(self.steps, int) and self.steps >= 0):
            raise ValueError(f"refinement steps must be a non-negative integer, got {self.steps!r}")
        if not (isinstance(self.starts, int) and not isinstance(self.starts, bool) and 1 <= self.starts <= 64):
            raise ValueError(f"refinement starts must be an integer in 1..64, got {self.starts!r}")
        if not (isinstance(self.check_every, int) and self.check_every >= 1):
            raise ValueError(f"check_every must be a positive integer, got {self.check_every!r}")
        if self.until is not None and not (isinstance(self.until, (int, float)) and math.isfinite(self.until)):
            raise ValueError(f"refinement until must be a finite number, got {self.until!r}")
        for name in ("lr", "beta"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"refinement {name} must be a positive finite number, got {value!r}")


@dataclass(frozen=True)
class Refined:
    """Refined controls of B specifications, with their rollouts and exact robustness."""

    controls: np.ndarray
    """(B, T, m) the best controls found"""
    states: np.ndarray
    """(B, T+1, n) their rollouts from x0"""
    robustness: np.ndarray
    """(B,) exact robustness of those rollouts"""
    initial_robustness: np.ndarray
    """(B,) exact robustness of the proposed controls"""
    seconds: float
    """wall-clock time of the refinement (proposal excluded)"""
    trace_steps: tuple[int, ...] = ()
    """the steps at which rollouts were scored: 0, check_every, 2 check_every, ..., steps"""
    trace: np.ndarray | None = None
    """(len(trace_steps), B) each spec's best exact robustness up to each of those steps (None,
    and no trace_steps, when ``until`` stopped batches of :func:`refine` at different steps)"""
    steps: int = 0
    """the steps taken (fewer than asked when ``until`` stopped them)"""
    hypothesis: np.ndarray | None = None
    """(B,) the hypothesis whose proposal was refined into the kept controls (:func:`refine` and
    :func:`refine_proposal` only)"""
    initial_within: np.ndarray | None = None
    """(B,) whether the proposed controls' rollouts keep to the problem's state bounds (None on a
    problem without them)"""


def refine_controls(problem: ControlProblem, specs: Sequence[Spec], controls: np.ndarray | torch.Tensor,
                    cfg: RefineConfig = RefineConfig(), on_step: Callable[[], None] | None = None) -> Refined:
    """Refine proposed controls (B, T, m) for B specifications, all at once; see the module.
    ``on_step``: called after every gradient step (a progress bar). Each spec's ``x0`` is its start
    (every spec has one or none; none: the system's x0)."""
    system = problem.system
    starts = starts_of(specs)
    x0 = None if starts is None else np.asarray(starts, dtype=np.float64)
    u0 = torch.as_tensor(np.asarray(controls, dtype=np.float64) if not isinstance(controls, torch.Tensor)
                         else controls.detach().double())
    if u0.ndim != 3 or u0.shape[0] != len(specs) or u0.shape[1:] != (problem.T, system.control_dim):
        raise ValueError(f"controls must have shape ({len(specs)}, {problem.T}, {system.control_dim}), "
                         f"got {tuple(u0.shape)}")
    if not bool(torch.isfinite(u0).all()):
        raise ValueError("proposed controls must be finite")
    if x0 is not None and x0.shape != (len(specs), system.state_dim):
        raise ValueError(f"x0 must be ({len(specs)}, {system.state_dim}) finite starts, got {x0.shape}")
    x0_torch = None if x0 is None else torch.as_tensor(x0, dtype=torch.float32)
    for s in specs:
        problem.check_horizon(s.formula)
    lo = torch.tensor(system.u_min, dtype=torch.float32)
    hi = torch.tensor(system.u_max, dtype=torch.float32)
    scaled = ((u0.float() - lo) / (hi - lo) * 2 - 1).clamp(-1 + 1e-4, 1 - 1e-4)
    z = torch.atanh(scaled).requires_grad_(True)

    def bounded(zz: torch.Tensor) -> torch.Tensor:
        return lo + (hi - lo) / 2 * (torch.tanh(zz) + 1)

    # compile the batch's formulas once for the exact and the smooth semantics
    plan = compile_plan([s.formula for s in specs], [s.regions_dict for s in specs])
    smooth_plan = smooth_torch.plan_to_torch(plan)

    has_bounds = problem.has_state_bounds

    def score() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The current controls (B, T, m), their rollouts and exact robustness (float64); with state
        bounds, the robustness is capped by the bound margin (< 0 outside them) for the choice."""
        u = bounded(z).detach().double().numpy()
        x = rollout(system, u, x0)
        r = stl.robustness_batch(plan, x)
        return u, x, np.minimum(r, problem.bound_margins(x)) if has_bounds else r

    t0 = time.perf_counter()
    best_u, best_x, best_rho = score()
    first = stl.robustness_batch(plan, best_x) if has_bounds else best_rho.copy()
    first_within = np.array([problem.admits(x) for x in best_x]) if has_bounds else None
    trace_steps, trace = [0], [best_rho.copy()]
    opt = torch.optim.Adam([z], lr=cfg.lr)
    for k in range(1, cfg.steps + 1):
        if cfg.until is not None and bool((best_rho >= cfg.until).all()):
            break
        states = rollout(system, bounded(z), x0_torch)
        rho = smooth_torch.robustness_batch(smooth_plan, states, beta=cfg.beta)
        if has_bounds:  # the state bounds as one more conjunct, smoothly
            rho = problem.smooth_within_bounds(rho, states, cfg.beta)
        loss = -rho.sum()  # a sum: every spec's controls get their own gradient, unscaled by B
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if not bool(torch.isfinite(z.grad).all()):
            raise ValueError(f"refinement stopped at step {k}: the smooth robustness gradient is not finite")
        opt.step()
        if on_step is not None:
            on_step()
        if k % cfg.check_every == 0 or k == cfg.steps:
            u, x, r = score()
            better = r > best_rho
            best_rho = np.where(better, r, best_rho)
            best_u[better], best_x[better] = u[better], x[better]
            trace_steps.append(k)
            trace.append(best_rho.copy())
    seconds = time.perf_counter() - t0
    if has_bounds:  # report the formula's own exact robustness of what was kept
        best_rho = stl.robustness_batch(plan, best_x)
    return Refined(best_u, best_x, best_rho, first, seconds, tuple(trace_steps), np.stack(trace), trace_steps[-1],
                   initial_within=first_within)


def refine_proposal(problem: ControlProblem, specs: Sequence[Spec], proposal: Proposal,
                    cfg: RefineConfig = RefineConfig(), on_step: Callable[[], None] | None = None) -> Refined:
    """Refine a :class:`~neural.propose.Proposal` of B specs: its chosen controls, or with
    ``cfg.starts`` > 1 each spec's best ``starts`` proposals side by side (``proposal.ranked``,
    from ``propose(..., top=starts)``), each spec keeping the best of its refined starts.

    With several starts, ``initial_robustness`` is the best-ranked proposal's, the trace is each spec's
    best over its starts, and ``until`` waits for every start of the batch. Each spec's ``x0``
    is its start (none: the system's x0).
    """
    B = len(specs)
    s = 1 if cfg.starts == 1 or proposal.ranked is None else proposal.ranked.shape[1]
    if s == 1:
        out = refine_controls(problem, specs, proposal.controls, cfg, on_step=on_step)
        return dataclasses.replace(out, hypothesis=proposal.chosen)
    if proposal.ranked_controls is None or proposal.ranked_controls.shape[0] != B:
        raise ValueError(f"the proposal ranks no controls for {B} specifications")
    rep = [i for i in range(B) for _ in range(s)]  # row b * s + j: spec b's j-th best proposal
    out = refine_controls(problem, [specs[i] for i in rep],
                          proposal.ranked_controls.reshape(B * s, *proposal.ranked_controls.shape[2:]), cfg,
                          on_step=on_step)
    trace = out.trace.reshape(len(out.trace), B, s)  # best so far per row, capped by any bound margin
    pick = trace[-1].argmax(axis=1)  # the score refine_controls kept by; ties -> the better-ranked start
    rows = np.arange(B) * s + pick
    return Refined(out.controls[rows], out.states[rows], out.robustness[rows], out.initial_robustness.reshape(B, s)[:, 0],
                   out.seconds, out.trace_steps, trace.max(axis=2), out.steps,
                   hypothesis=proposal.ranked[np.arange(B), pick],
                   initial_within=None if out.initial_within is None else out.initial_within.reshape(B, s)[:, 0])


def refine(model: STLController, specs: Sequence[Spec], cfg: RefineConfig = RefineConfig(),
           batch_size: int = 1024, hypotheses: int | None = None,
           on_step: Callable[[], None] | None = None) -> Refined:
    """The controller proposes (no gradient; the best of its first ``hypotheses``, default all,
    by exact robustness; with ``cfg.starts`` > 1 its best ``starts``), then
    :func:`refine_proposal`, in batches of ``batch_size`` specs (``on_step``: after every step);
    each spec's ``x0`` is its start."""
    parts: list[Refined] = []
    was_training = model.training
    model.eval()
    try:
        for start in range(0, len(specs), batch_size):
            part = list(specs[start:start + batch_size])
            proposal = propose(model, part, hypotheses, top=cfg.starts)
            parts.append(refine_proposal(model.problem, part, proposal, cfg, on_step=on_step))
    finally:
        model.train(was_training)
    if not parts:
        raise ValueError("nothing to refine: no specifications")
    same_steps = len({p.trace_steps for p in parts}) == 1  # `until` may stop batches at different steps
    return Refined(*(np.concatenate([getattr(p, f) for p in parts]) for f in
                     ("controls", "states", "robustness", "initial_robustness")),
                   seconds=sum(p.seconds for p in parts), trace_steps=parts[0].trace_steps if same_steps else (),
                   trace=np.concatenate([p.trace for p in parts], axis=1) if same_steps else None,
                   steps=max(p.steps for p in parts),
                   hypothesis=np.concatenate([p.hypothesis for p in parts]),
                   initial_within=None if parts[0].initial_within is None
                   else np.concatenate([p.initial_within for p in parts]))
