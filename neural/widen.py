"""A trained controller with a wider decoder that computes exactly what it computed.

    .venv/bin/python -m neural.widen RUN OUT.pt --decoder-hidden 64 [--seed 0]

The new hidden units of every decoder layer get small random incoming weights (their gates and
cell states move) and zero outgoing ones: nothing that the controls depend on reads them (the
next layer, the recurrence, the attention's query, the output map), so the rollouts are the old
model's to float rounding (``tests/neural/test_widen.py``). Their outgoing weights still get
gradients (the units' outputs are non-zero), so training from the widened checkpoint
(``study train --init-from OUT.pt --decoder-hidden 64 ...``) can use the new capacity.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import torch

from neural.checkpoint import load_checkpoint, save_checkpoint
from neural.model import STLController


def _grow(old: torch.Tensor, shape: tuple[int, ...], scale: float, gen: torch.Generator) -> torch.Tensor:
    """``old`` in the leading corner of a tensor of ``shape``, the rest N(0, scale^2)."""
    new = torch.randn(shape, generator=gen, dtype=old.dtype) * scale
    new[tuple(slice(0, n) for n in old.shape)] = old
    return new


def _gate_rows(w: torch.Tensor, old_h: int, new_h: int, scale: float, gen: torch.Generator) -> torch.Tensor:
    """An LSTM weight or bias (4 H_old, ...) -> (4 H_new, ...): each gate's old rows first, then new
    random rows (torch's gate order i, f, g, o is kept block by block)."""
    blocks = [w[g * old_h:(g + 1) * old_h] for g in range(4)]
    return torch.cat([_grow(b, (new_h,) + tuple(w.shape[1:]), scale, gen) for b in blocks], 0)


def _zero_cols(w: torch.Tensor, at: int, count: int) -> torch.Tensor:
    """``count`` zero columns inserted into ``w`` (rows, cols) before column ``at``."""
    return torch.cat([w[:, :at], w.new_zeros(w.shape[0], count), w[:, at:]], 1)


def widen_decoder(model: STLController, hidden: int, seed: int = 0, scale: float = 0.05) -> STLController:
    """A copy of ``model`` whose decoder layers have ``hidden`` units (>= its own), computing the
    same controls and rollouts (the new units' outgoing weights are zero)."""
    cfg, old = model.cfg, model.cfg.decoder_hidden
    if not (isinstance(hidden, int) and hidden >= old):
        raise ValueError(f"the decoder can only grow: {hidden!r} < {old}")
    if cfg.relative_attention or cfg.steer:
        raise ValueError("widening knows the decoder without relative_attention and steer")
    gen = torch.Generator().manual_seed(seed)
    wide = STLController(dataclasses.replace(cfg, decoder_hidden=hidden), model.problem)
    state = {k: v.detach().clone() for k, v in model.state_dict().items()}
    grow = hidden - old
    with torch.no_grad():
        for i in range(cfg.decoder_layers):
            p = f"cells.{i}."
            w_ih = _gate_rows(state[p + "weight_ih"], old, hidden, scale, gen)
            if i > 0:  # the layer below's new units feed nothing here
                w_ih = _zero_cols(w_ih, old, grow)
            state[p + "weight_ih"] = w_ih
            state[p + "weight_hh"] = _zero_cols(_gate_rows(state[p + "weight_hh"], old, hidden, scale, gen), old, grow)
            for b in ("bias_ih", "bias_hh"):
                state[p + b] = _gate_rows(state[p + b], old, hidden, scale, gen)
        state["out.weight"] = _zero_cols(state["out.weight"], old, grow)  # [h_top, context]: h_top first
        if model.attention is not None:
            state["attention.w3.weight"] = _zero_cols(state["attention.w3.weight"], old, grow)
    wide.load_state_dict(state)  # strict: a tensor of a module this does not widen fails on its shape
    return wide.train(model.training)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", help="a checkpoint, or a run directory holding checkpoint.pt")
    ap.add_argument("out", help="where to write the widened checkpoint")
    ap.add_argument("--decoder-hidden", type=int, required=True)
    ap.add_argument("--seed", type=int, default=0, help="seeds the new units' incoming weights")
    args = ap.parse_args(argv)
    src = Path(args.run)
    model, _ = load_checkpoint(src / "checkpoint.pt" if src.is_dir() else src)
    try:
        wide = widen_decoder(model, args.decoder_hidden, args.seed)
    except ValueError as e:
        ap.exit(2, f"neural.widen: {e}\n")
    save_checkpoint(Path(args.out), wide, None, {})
    print(f"{args.out}: decoder {model.cfg.decoder_hidden} -> {args.decoder_hidden} units")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
