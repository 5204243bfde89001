"""Algorithm 1's adaptation: fine-tune a trained controller on one specification."""

from __future__ import annotations

import torch

import stl
from neural.model import STLController
from neural.propose import propose
from specs.spec import Spec
from stl import smooth_torch


def adapt(model: STLController, spec: Spec, c: float = 0.05, max_steps: int = 200, lr: float = 1e-3,
          beta: float = 10.0, decoder_only: bool = True) -> tuple[int, float]:
    """Algorithm 1's adaptation: fine-tune the decoder until exact robustness >= c.

    ``decoder_only=False`` trains every parameter (training on one spec from scratch,
    given a fresh model). Returns (steps used, final exact robustness); the model is
    changed in place. A multi-hypothesis controller adapts the hypothesis it would propose.
    ``spec.x0`` (n,): the start to roll out from (None: the system's x0).
    """
    formula, regions, x0 = spec.formula, spec.regions_dict, spec.x0
    model.problem.check_horizon(formula)
    opt = torch.optim.Adam(model.decoder_parameters() if decoder_only else model.parameters(), lr=lr)
    batch = model.prepare([spec])
    start = {} if x0 is None else {"x0": torch.as_tensor([list(x0)], dtype=model.x0.dtype, device=model.x0.device)}
    pick = propose(model, [spec], batch=batch).chosen if model.cfg.hypotheses > 1 else None

    def exact() -> float:
        with torch.no_grad():
            states = model(batch, pick=pick, **start).states.double().cpu().numpy()[0]
        return float(stl.robustness(formula, states, regions))

    rho = exact()
    steps = 0
    while rho < c and steps < max_steps:
        roll = model(batch, decoder_only_grad=decoder_only, pick=pick, **start)
        loss = -smooth_torch.robustness_batch([formula], roll.states, [regions], beta=beta).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        grads = [q.grad for g in opt.param_groups for q in g["params"] if q.grad is not None]
        if not (torch.isfinite(loss) and all(bool(torch.isfinite(q).all()) for q in grads)):
            raise ValueError(f"adaptation stopped at step {steps}: the smooth robustness (beta {beta}) or its "
                             f"gradient is not finite in float32; are the coordinates very large?")
        opt.step()
        steps += 1
        rho = exact()
    return steps, rho
