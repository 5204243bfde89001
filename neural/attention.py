"""The decoder's additive attention over the encoder's memory (paper Section IV-A)."""

from __future__ import annotations

import torch
from torch import nn


class Attention(nn.Module):
    """Additive attention: alpha_tj = softmax_j(w^T tanh(W3 q + W4 h_j)), padding masked.

    Shapes: query (B, Dq), keys (B, N, Dk) projected once by :meth:`project`, mask (B, N)
    -> weights (B, N) summing to 1 with zeros on padding, context (B, Dv).
    """

    def __init__(self, query_dim: int, key_dim: int, dim: int) -> None:
        super().__init__()
        self.w3 = nn.Linear(query_dim, dim, bias=False)
        self.w4 = nn.Linear(key_dim, dim)
        self.w = nn.Linear(dim, 1, bias=False)

    def project(self, memory: torch.Tensor) -> torch.Tensor:
        return self.w4(memory)

    def forward(self, query: torch.Tensor, keys: torch.Tensor, memory: torch.Tensor,
                mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        scores = self.w(torch.tanh(self.w3(query).unsqueeze(1) + keys)).squeeze(-1)
        weights = self._weights(scores, mask)
        return weights, torch.bmm(weights.unsqueeze(1), memory).squeeze(1)

    def attend(self, projected: torch.Tensor, keys: torch.Tensor, values: torch.Tensor,
               mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`forward` summed in another order (the decoder's ``hoist``), with the query given
        through W3, projected (B, A): the score layer and the context are elementwise sums, which
        a compiler fuses, not matrix products. values (B, N, Dv) -> weights (B, N), context (B, Dv)."""
        scores = (torch.tanh(projected.unsqueeze(1) + keys) * self.w.weight[0]).sum(-1)
        weights = self._weights(scores, mask)
        return weights, (weights.unsqueeze(-1) * values).sum(1)

    @staticmethod
    def _weights(scores: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        scores = scores.masked_fill(~mask, -1e9)  # large finite, not -inf (no NaN rows)
        weights = torch.softmax(scores, dim=-1) * mask
        return weights / weights.sum(-1, keepdim=True).clamp_min(1e-12)
