"""The network in closed loop: the decoder reads the measured state at every step.

The plant is x_{t+1} = f(x_t, u_t) + w_t (the problem's system and a disturbance draw); the
network never sees w, only the states it produces. Two controllers:

* :func:`feedback`: one hypothesis, chosen before the first step as :func:`neural.propose.propose`
  chooses it (the best nominal rollout from x_0 by exact robustness), then the decoder runs on
  the measured states;
* :func:`reselect`: every hypothesis's decoder runs on the measured states side by side; at every
  step each one's continuation is predicted on the nominal model (from its own decoder state
  and the measured x_t to T), ranked by the exact robustness of the measured prefix followed by
  that continuation, and the best one's next control is applied. The encoding is computed once
  per episode; each step is one batched pass over the hypotheses, shrinking with the horizon.

Both run B episodes side by side and time every step of the batch (``step_s``); at batch 1 that
is the compute per control step. Two engines give the same choices to float32 rounding: the numpy
decoder of :mod:`neural.fast` (:class:`neural.fast.decode.RowDecoder`, the default on the CPU:
about 4x fewer microseconds per step at batch 1) and the model's own torch steps (``fast=False``,
any device and architecture).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
import torch

import stl
from control.systems import math_for
from neural.fast import FastRollout, fast_rollout
from neural.model import STLController
from stl.regions import check_regions
from stl.semantics import compile_plan, repeat_plan

_NUMPY = math_for("numpy")

#: ``fallback(b, t, states (t+1, n), applied (t, m), plan (T, m)) -> u_t (m,)``
Fallback = Callable[[int, int, np.ndarray, np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class ClosedLoop:
    """B closed-loop episodes. Shapes: controls (B, T, m) applied, states (B, T+1, n) realised,
    robustness (B,) exact, of ``states``; chosen (B, T) the hypothesis applied at each step;
    step_s (T,) wall time of each step for the whole batch."""

    controls: np.ndarray
    states: np.ndarray
    robustness: np.ndarray
    chosen: np.ndarray
    step_s: np.ndarray
    fell_back: np.ndarray | None = None
    """(B, T) bool: the steps whose control came from the fallback (None: no fallback given)"""


def _tensors(model: STLController, x0: np.ndarray, noise: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
    T, n = model.problem.T, model.problem.system.state_dim
    x0, noise = np.asarray(x0, np.float64), np.asarray(noise, np.float64)
    if x0.ndim != 2 or x0.shape[1] != n or noise.shape != (len(x0), T, n):
        raise ValueError(f"x0 must be (B, {n}) and noise (B, {T}, {n}), got {x0.shape} and {noise.shape}")
    dev = model.u_min.device
    return torch.as_tensor(x0, dtype=torch.float32, device=dev), torch.as_tensor(noise, dtype=torch.float32, device=dev)


def _plant(model: STLController, x: torch.Tensor, u: torch.Tensor, w: torch.Tensor | None) -> torch.Tensor:
    """x_{t+1} = f(x_t, u_t) (+ w_t): (R, n), (R, m), (R, n) -> (R, n)."""
    system = model.problem.system
    comps = system.step(tuple(x[:, i] for i in range(system.state_dim)),
                        tuple(u[:, j] for j in range(system.control_dim)), model._math)
    nxt = torch.stack(comps, -1)
    return nxt if w is None else nxt + w


def _take(value: object, rows: torch.Tensor) -> object:
    """A NamedTuple of tensors (nested tuples, None) with every tensor's rows ``rows``."""
    if isinstance(value, torch.Tensor):
        return value[rows]
    if isinstance(value, tuple):
        parts = [_take(v, rows) for v in value]
        return type(value)(*parts) if hasattr(value, "_fields") else tuple(parts)
    return value


def reselect(model: STLController, formulas: Sequence[stl.Formula], regions: Sequence[dict], x0: np.ndarray,
             noise: np.ndarray, hypotheses: int | None = None, every_step: bool = True,
             fast: bool = True, keep: int | None = None, fallback: Fallback | None = None,
             margin: float = 0.0) -> ClosedLoop:
    """B episodes, spec b from x0[b] (B, n) under noise[b] (B, T, n). ``every_step`` False: the
    hypothesis chosen at step 0 is kept to the end (:func:`feedback`). ``fast``: the numpy decoder
    of :mod:`neural.fast` where it serves the model (a CPU model of an architecture it knows; the
    plant stepped in float64), else the model's own torch steps (the same controls to float32
    rounding, so a near tie between two hypotheses may go the other way). ``keep``: after step 0
    only the best ``keep`` hypotheses stay candidates (less compute per step; None: all; the
    numpy engine only). ``fallback(b, t, states, applied, plan)``: where episode b's best predicted
    robustness at step t is below ``margin``, the control u_t (m,) it returns is applied instead
    (an online solver, say), given the measured states (t+1, n), the applied controls (t, m) and
    the best hypothesis's plan (T, m): those controls, then its predicted continuation."""
    x, _ = _tensors(model, x0, noise)
    B = len(formulas)
    if len(regions) != B or x.shape[0] != B:
        raise ValueError(f"{B} formulas, {len(regions)} regions maps and {x.shape[0]} starts")
    runner = _runner(model) if fast else None
    if runner is not None:
        return _reselect_numpy(model, runner, formulas, regions, x0, noise, hypotheses, every_step, keep,
                               fallback, margin)
    if keep is not None or fallback is not None:
        raise ValueError("keep and fallback need the fast engine (a CPU model the fast path knows)")
    return _reselect_torch(model, formulas, regions, x0, noise, hypotheses, every_step)


def _runner(model: STLController) -> FastRollout | None:
    """The model's fast path where it can step a closed loop (on the CPU), else None."""
    if model.u_min.device.type != "cpu":
        return None
    try:
        return fast_rollout(model)
    except ValueError:  # an architecture the fast path does not know
        return None


def _scorer(model: STLController, formulas: Sequence[stl.Formula], regions: Sequence[dict],
            k: int) -> Callable[[np.ndarray], np.ndarray]:
    """(B * k, T+1, n) trajectories, row b*k + j for formula b -> (B, k) exact robustness, capped by
    the state-bound margin. One formula: its tree on the k rows (less than compiling a plan)."""
    if len(formulas) == 1:
        f, r = formulas[0], check_regions(regions[0])
        exact = lambda states: np.asarray(stl.robustness(f, states, r), np.float64)  # noqa: E731
    else:
        plan = repeat_plan(compile_plan(list(formulas), [check_regions(r) for r in regions]), k)
        exact = lambda states: stl.robustness_batch(plan, states)  # noqa: E731

    def score(states: np.ndarray) -> np.ndarray:
        rho = exact(states)
        if model.problem.has_state_bounds:
            rho = np.minimum(rho, model.problem.bound_margins(states))
        return rho.reshape(-1, k)
    return score


def _reselect_numpy(model: STLController, runner: FastRollout, formulas: Sequence[stl.Formula],
                    regions: Sequence[dict], x0: np.ndarray, noise: np.ndarray, hypotheses: int | None,
                    every_step: bool, keep: int | None, fallback: Fallback | None = None,
                    margin: float = 0.0) -> ClosedLoop:
    """:func:`reselect` on :class:`neural.fast.decode.RowDecoder`: each step restores the hypotheses'
    carried states, steps them on the measured x_t, then forks them for the continuations."""
    T, system = model.problem.T, model.problem.system
    B = len(formulas)
    dec = runner.row_decoder(runner.prepare(list(formulas), list(regions)), hypotheses)
    k = dec.rows // B
    score = _scorer(model, formulas, regions, k)

    def plant(x: np.ndarray, u: np.ndarray) -> np.ndarray:  # (R, n), (R, m) -> (R, n), float64
        nxt = system.step(tuple(x[:, i] for i in range(x.shape[1])),
                          tuple(u[:, j].astype(np.float64) for j in range(u.shape[1])), _NUMPY)
        return np.stack(nxt, -1)

    x = np.array(x0, np.float64)
    w = np.asarray(noise, np.float64)
    keep = k if keep is None else keep
    if not (isinstance(keep, int) and 1 <= keep):
        raise ValueError(f"keep must be a positive number of hypotheses, got {keep!r}")
    rows, ids = np.arange(B) * k, np.tile(np.arange(k), (B, 1))  # ids: row b*k + j is hypothesis ids[b, j]
    pick, forked, carried = rows, False, None
    prefix, applied, chosen, step_s = [x], [], np.zeros((B, T), np.int64), np.zeros(T)
    fell = np.zeros((B, T), bool)
    for t in range(T):
        t0 = time.perf_counter()
        if forked:  # the continuations moved the rows on: back to the hypotheses' own states
            dec.load(carried)
        xr = np.repeat(x, k, 0) if k > 1 else x
        u_all = dec.step(t, xr)  # every hypothesis reads the measured x_t
        forked = (t == 0 or every_step) and (k > 1 or fallback is not None)  # one hypothesis: nothing to choose
        if forked:
            carried = dec.state()
            xs, us, xp = [], [u_all], plant(xr, u_all)
            xs.append(xp)
            for s in range(t + 1, T):  # each hypothesis's nominal continuation from x_t
                us.append(dec.step(s, xp))
                xp = plant(xp, us[-1])
                xs.append(xp)
            past = np.repeat(np.stack(prefix, 1), k, 0)
            rho = score(np.concatenate([past, np.stack(xs, 1)], 1))
            best = np.argmax(rho, axis=1)  # ties: the lower index
            chosen[:, t:] = ids[np.arange(B), best][:, None]
            pick = rows + best
        u = u_all[pick].astype(np.float64)
        if fallback is not None and every_step:
            for b in np.flatnonzero(rho[np.arange(B), best] < margin):
                done = np.stack(applied, 1)[b] if applied else np.zeros((0, u.shape[1]))
                plan = np.concatenate([done, np.stack(us, 1)[pick[b]].astype(np.float64)])
                u[b] = fallback(int(b), t, np.stack(prefix, 1)[b], done, plan)
                fell[b, t] = True
        if forked and not every_step:  # feedback: the chosen hypothesis's rows alone from here on
            dec = dec.take(pick)
            dec.load(carried, pick)
            pick, k, forked = np.arange(B), 1, False
        elif t == 0 and keep < k:  # the best `keep` at step 0 stay candidates, the rest are dropped
            top = np.argsort(-rho, axis=1, kind="stable")[:, :keep]
            sel = (rows[:, None] + top).ravel()
            dec = dec.take(sel)
            dec.load(carried, sel)
            ids, k, forked = top, keep, False
            rows = np.arange(B) * k
            pick = rows  # the best is each spec's first candidate now
            score = _scorer(model, formulas, regions, k)
        x = plant(x, u) + w[:, t]
        prefix.append(x)
        applied.append(u)
        step_s[t] = time.perf_counter() - t0
    states = np.stack(prefix, 1)
    rho = stl.robustness_batch(compile_plan(list(formulas), [check_regions(r) for r in regions]), states)
    return ClosedLoop(np.stack(applied, 1), states, rho, chosen, step_s, fell if fallback is not None else None)


@torch.no_grad()
def _reselect_torch(model: STLController, formulas: Sequence[stl.Formula], regions: Sequence[dict],
                    x0: np.ndarray, noise: np.ndarray, hypotheses: int | None, every_step: bool) -> ClosedLoop:
    """:func:`reselect` on the model's own decoder steps (torch)."""
    T = model.problem.T
    x, w = _tensors(model, x0, noise)
    B = len(formulas)
    batch = model.prepare(list(formulas), list(regions))
    spec, memory, mask, emb, boxes, k = model.decoder_inputs(batch, hypotheses)
    plan = model.decoder_plan(spec, memory, mask, emb, boxes)
    carry = model.decoder_carry(plan)
    plan_1 = compile_plan(list(formulas), [check_regions(r) for r in regions])  # the formulas, once
    score = _scorer(model, formulas, regions, k)
    prefix, applied, chosen = [x], [], np.zeros((B, T), np.int64)
    rows = torch.arange(B, device=x.device) * k
    step_s = np.zeros(T)
    for t in range(T):
        t0 = time.perf_counter()
        xr = x.repeat_interleave(k, 0)
        u_all, carry, _ = model.decoder_step(plan, carry, t, xr)  # every hypothesis reads the measured x_t
        if t == 0 or every_step:
            # ---- each hypothesis's nominal continuation from x_t, ranked with the measured prefix ----
            xs, c, xp = [], carry, _plant(model, xr, u_all, None)
            xs.append(xp)
            for s in range(t + 1, T):
                u_s, c, _ = model.decoder_step(plan, c, s, xp)
                xp = _plant(model, xp, u_s, None)
                xs.append(xp)
            past = torch.stack(prefix, 1).repeat_interleave(k, 0)
            traj = torch.cat([past, torch.stack(xs, 1)], 1).double().cpu().numpy()
            best = np.argmax(score(traj), axis=1)  # ties: the lower index
            chosen[:, t:] = best[:, None]
            pick = rows + torch.as_tensor(best, device=x.device)
        u = u_all[pick]
        if t == 0 and not every_step and k > 1:  # feedback: the chosen hypothesis's rows alone from here on
            plan, carry, k = _take(plan, pick), _take(carry, pick), 1
            pick = torch.arange(B, device=x.device)
        x = _plant(model, x, u, w[:, t])
        prefix.append(x)
        applied.append(u)
        step_s[t] = time.perf_counter() - t0
    states = torch.stack(prefix, 1).double().cpu().numpy()
    rho = stl.robustness_batch(plan_1, states)
    return ClosedLoop(torch.stack(applied, 1).double().cpu().numpy(), states, rho, chosen, step_s)


def feedback(model: STLController, formulas: Sequence[stl.Formula], regions: Sequence[dict], x0: np.ndarray,
             noise: np.ndarray, hypotheses: int | None = None, fast: bool = True) -> ClosedLoop:
    """B episodes of the hypothesis chosen at step 0 (by its nominal rollout from x0), the
    decoder reading the measured state at every step."""
    return reselect(model, formulas, regions, x0, noise, hypotheses, every_step=False, fast=fast)
