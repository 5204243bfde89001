"""Graph encoder: relation-typed message passing over the formula graph (paper Section IV-A).

    h_{0,i}   = W_1 s_i
    hbar_t,i  = [h_{0,i} ; h_{t,i}]                       (h_{0,i} concatenated at every step)
    h_{t,i}   = tanh( W_2 hbar_{t-1,i} + sum_r sum_{j in N_in(i), r(j,i) = r} W_{r,3} hbar_{t-1,j} )
    h_G       = max_i  W_4 hbar_{K,i}                     (element-wise max over the formula's nodes)

``N_in(i)`` are the children (subformulas, interval and predicate nodes) of operator i:
edges run child -> operator only, as in the paper. Relations ``r`` (``neural.encoding``):
0 plain, 1 interval -> temporal operator, 2 left and 3 right operand of until. ``W_2``
and ``W_{r,3}`` are shared over the K steps; ``hbar_{0,i} = [h_{0,i}; h_{0,i}]``.
``summary`` is ``h_G``, ``memory`` the final node embeddings ``h_{K,i}``.

Shapes: features (N, 14), edge_index (2, E), edge_type (E,) -> summary (B, H),
memory (B, N_max, H) (zero on padding), mask (B, N_max).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Sequence

import torch
from torch import nn

from neural.batches import GraphBatch
from neural.encoders.base import EncoderOutput, FormulaEncoder, to_tensor
from neural.encoding import DEFAULT_CONFIG, NUM_RELATIONS, VECTOR_DIM, EncodingConfig, RegionsArg, encode_graphs


@dataclass(frozen=True)
class GraphInput:
    features: torch.Tensor  # (N, 14)
    source: torch.Tensor  # (E,) int64, the child
    target: torch.Tensor  # (E,) int64, its operator
    edge_type: torch.Tensor  # (E,) int64, REL_*
    node_index: torch.Tensor  # (B, N_max) int64, padded with 0
    mask: torch.Tensor  # (B, N_max) bool


class GraphEncoder(FormulaEncoder):
    """``hidden`` H (of ``h_0``, ``h_t`` and ``h_G``: ``hbar_0 = [h_0; h_0]`` needs one size),
    ``steps`` K, ``activation`` sigma (default tanh)."""

    def __init__(self, hidden: int = 128, steps: int = 3,
                 activation: Callable[[torch.Tensor], torch.Tensor] = torch.tanh) -> None:
        super().__init__()
        if steps < 1:
            raise ValueError(f"steps must be at least 1, got {steps}")
        bar = 2 * hidden
        self.embed = nn.Linear(VECTOR_DIM, hidden)  # W_1
        self.self_loop = nn.Linear(bar, hidden)  # W_2 (its bias is the layer's only bias)
        # W_{r,3} for the four relations as one (2H, 4H) matmul: every node's message under
        # every relation, then each edge picks its own relation's row.
        self.relation = nn.Linear(bar, NUM_RELATIONS * hidden, bias=False)
        self.pool = nn.Linear(bar, hidden)  # W_4
        self.steps = steps
        self.activation = activation
        self.hidden = hidden
        self.out_dim = hidden

    def encode(self, items: Sequence[Any], regions: RegionsArg = None, config: EncodingConfig | None = None) -> GraphBatch:
        return encode_graphs(items, regions, config or DEFAULT_CONFIG)

    def to_input(self, g: GraphBatch, device: torch.device | str = "cpu") -> GraphInput:
        return GraphInput(to_tensor(g.features, device), to_tensor(g.edge_index[0], device),
                          to_tensor(g.edge_index[1], device), to_tensor(g.edge_type, device),
                          to_tensor(g.node_index, device), to_tensor(g.node_mask, device))

    def forward(self, batch: GraphInput) -> EncoderOutput:
        h0 = self.embed(batch.features)
        n, hid = h0.shape[0], self.hidden
        h = h0
        for _ in range(self.steps):
            bar = torch.cat([h0, h], dim=-1)
            per_rel = self.relation(bar).view(n, NUM_RELATIONS, hid)
            msg = per_rel[batch.source, batch.edge_type]  # (E, H): W_{r,3} hbar_j
            agg = h0.new_zeros(n, hid).index_add(0, batch.target, msg)
            h = self.activation(self.self_loop(bar) + agg)
        bar = torch.cat([h0, h], dim=-1)
        mask = batch.mask.unsqueeze(-1)
        pooled = self.pool(bar)[batch.node_index].masked_fill(~mask, float("-inf"))
        summary = pooled.amax(dim=1)
        memory = h[batch.node_index] * mask
        return EncoderOutput(summary, memory, batch.mask)
