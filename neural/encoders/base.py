"""What every formula encoder provides (the decoder only sees :class:`EncoderOutput`)."""

from __future__ import annotations

from typing import Any, NamedTuple, Sequence

import torch
from torch import nn

from neural.encoding import COL_BOX, COL_TAU, EncodingConfig, RegionsArg


class EncoderOutput(NamedTuple):
    """Shapes: ``summary`` (B, H) the specification vector; ``memory`` (B, N, H) the
    per-token / per-node states attention reads; ``mask`` (B, N) bool, True on real
    entries (padding is False and must get zero attention)."""

    summary: torch.Tensor
    memory: torch.Tensor
    mask: torch.Tensor


class FormulaEncoder(nn.Module):
    """A formula encoder: :meth:`prepare` turns formulas into tensors (:meth:`encode`, then
    :meth:`to_input`), :meth:`forward` encodes.

    ``prepare`` does the (numpy) bookkeeping once per batch; ``forward`` must be a few
    batched tensor operations over all formulas at once, never a Python loop over
    formulas or nodes. ``out_dim`` is H.
    """

    out_dim: int

    def prepare(self, items: Sequence[Any], regions: RegionsArg = None, config: EncodingConfig | None = None,
                device: torch.device | str = "cpu") -> Any:
        """The encoder's input for these formulas: :meth:`to_input` of :meth:`encode`."""
        return self.to_input(self.encode(items, regions, config), device)

    def encode(self, items: Sequence[Any], regions: RegionsArg = None, config: EncodingConfig | None = None) -> Any:
        """The numpy half of :meth:`prepare`: ``neural.encoding``'s batch (no tensors, so it pickles
        cheaply, e.g. from a prefetch process)."""
        raise NotImplementedError

    def to_input(self, encoded: Any, device: torch.device | str = "cpu") -> Any:
        """The tensor half of :meth:`prepare`: :meth:`encode`'s batch as this encoder's input."""
        raise NotImplementedError

    def forward(self, batch: Any) -> EncoderOutput:  # pragma: no cover - abstract
        raise NotImplementedError

    def entry_boxes(self, batch: Any) -> torch.Tensor:
        """(B, N, 5): for each memory entry that is a box predicate its centre (x, y) and half-sizes
        in encoding units, then 1; zeros elsewhere (``ModelConfig.relative_attention``)."""
        raise ValueError(f"{type(self).__name__} gives no entry boxes (relative_attention)")


def boxes_from_vectors(vectors: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Table I vectors (..., 14) and their mask (...) -> (..., 5) as :meth:`FormulaEncoder.entry_boxes`:
    an entry is a box predicate when no operator column is set and it is not padding."""
    a, b, c, d = vectors[..., COL_BOX].unbind(-1)
    is_box = (mask & (vectors[..., :COL_TAU].abs().sum(-1) == 0)).to(vectors.dtype)  # no operator one-hot
    out = torch.stack([(a + b) / 2, (c + d) / 2, (b - a) / 2, (d - c) / 2, torch.ones_like(a)], -1)
    return out * is_box.unsqueeze(-1)


def to_tensor(arr: Any, device: torch.device | str, dtype: torch.dtype | None = None) -> torch.Tensor:
    """A numpy array as a tensor on ``device`` (float arrays as float32 unless ``dtype``)."""
    t = torch.as_tensor(arr)
    if dtype is None and t.is_floating_point():
        dtype = torch.float32
    return t.to(device=device, dtype=dtype) if dtype is not None else t.to(device)
