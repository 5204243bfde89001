"""Tree encoder: a child-sum Tree-LSTM with relation-typed child sums (paper Appendix, Tai et al.).

    s_j    = W_emb x_j                                   (x_j the node's Table I vector)
    hhat_j = sum_{k in C(j)} W_{r(k)} h_k                r in {plain, until-left, until-right}
    i_j    = sigma(W_i s_j + U_i hhat_j + b_i)
    o_j    = sigma(W_o s_j + U_o hhat_j + b_o)
    u_j    = tanh (W_u s_j + U_u hhat_j + b_u)
    f_jk   = sigma(W_f s_j + U_f h_k + b_f)              one forget gate per child k
    c_j    = i_j * u_j + sum_{k in C(j)} f_jk * c_k
    h_j    = o_j * tanh(c_j)

The paper writes ``sum_r W_r h_k``; we read it as each child's own relation, the only
reading under which the until operands are told apart. Leaves have ``hhat = 0`` and no
cell input. Nodes are processed level by level (leaves first) over the whole batch.
``summary`` is ``h`` at each formula's root; ``memory`` every node's ``h``.

Shapes: features (N, 14) -> summary (B, H), memory (B, N_max, H) (zero on padding),
mask (B, N_max).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
import torch
from torch import nn

from neural.encoders.base import EncoderOutput, FormulaEncoder, boxes_from_vectors, to_tensor
from stl.encoding import (
    DEFAULT_CONFIG, REL_PLAIN, REL_UNTIL_LEFT, REL_UNTIL_RIGHT, VECTOR_DIM, EncodingConfig, RegionsArg, TreeBatch,
    encode_trees,
)

#: Tree relation (``REL_*``) -> row of the stacked ``W_r``; trees have no interval edges.
TREE_RELATIONS = (REL_PLAIN, REL_UNTIL_LEFT, REL_UNTIL_RIGHT)
#: Relation code -> its row of W_r (-1: none); the compiled rollout (``neural.fast.jit``) reads it too.
RELATION_ROW = np.full(max(TREE_RELATIONS) + 1, -1, dtype=np.int64)
RELATION_ROW[list(TREE_RELATIONS)] = np.arange(len(TREE_RELATIONS))


def bad_relations(relation: np.ndarray) -> ValueError:
    """The error for edge relations (E,) that are not tree relations."""
    return ValueError(f"tree relations must be in {TREE_RELATIONS}, got {np.unique(relation)}")


def relation_rows(relation: np.ndarray) -> np.ndarray:
    """Edge relations (E,) -> their rows of W_r (index into TREE_RELATIONS); others refused
    (negative codes and codes past the table included)."""
    if not relation.size:
        return relation
    if relation.min() < 0 or relation.max() >= RELATION_ROW.size:
        raise bad_relations(relation)
    rows = RELATION_ROW[relation]
    if (rows < 0).any():
        raise bad_relations(relation)
    return rows


@dataclass(frozen=True)
class TreeLevel:
    """One height of the batch: its nodes and the edges into them."""

    nodes: torch.Tensor  # (n_h,) global node indices
    child: torch.Tensor  # (e_h,) global index of each edge's child
    parent: torch.Tensor  # (e_h,) global index of each edge's parent
    local_parent: torch.Tensor  # (e_h,) position of the parent within ``nodes``
    relation: torch.Tensor  # (e_h,) row of W_r (index into TREE_RELATIONS)


@dataclass(frozen=True)
class TreeInput:
    features: torch.Tensor  # (N, 14)
    levels: tuple[TreeLevel, ...]  # leaves first
    root: torch.Tensor  # (B,)
    node_index: torch.Tensor  # (B, N_max), padded with 0
    mask: torch.Tensor  # (B, N_max) bool


class TreeLSTMEncoder(FormulaEncoder):
    """``embed_dim`` the size of ``s_j``, ``hidden`` H (of ``h`` and ``c``)."""

    def __init__(self, embed_dim: int = 32, hidden: int = 128) -> None:
        super().__init__()
        self.embed = nn.Linear(VECTOR_DIM, embed_dim)
        self.child_relation = nn.Parameter(torch.empty(len(TREE_RELATIONS), hidden, hidden))  # W_r
        self.input_iou = nn.Linear(embed_dim, 3 * hidden)  # W_i, W_o, W_u and their biases
        self.child_iou = nn.Linear(hidden, 3 * hidden, bias=False)  # U_i, U_o, U_u
        self.input_forget = nn.Linear(embed_dim, hidden)  # W_f, b_f
        self.child_forget = nn.Linear(hidden, hidden, bias=False)  # U_f
        bound = 1.0 / hidden ** 0.5  # nn.Linear's default range
        nn.init.uniform_(self.child_relation, -bound, bound)
        self.hidden = hidden
        self.out_dim = hidden

    def encode(self, items: Sequence[Any], regions: RegionsArg = None, config: EncodingConfig | None = None) -> TreeBatch:
        t = encode_trees(items, regions, config or DEFAULT_CONFIG)
        t.level_edges  # computed here (cached on the batch), the numpy half's work
        return t

    def to_input(self, t: TreeBatch, device: torch.device | str = "cpu") -> TreeInput:
        relation = relation_rows(t.relation)
        position = np.zeros(t.features.shape[0], dtype=np.int64)
        levels = []
        for nodes, edges in zip(t.levels, t.level_edges):
            position[nodes] = np.arange(nodes.size)
            parent = t.parent[edges]
            levels.append(TreeLevel(to_tensor(nodes, device), to_tensor(t.child[edges], device),
                                    to_tensor(parent, device), to_tensor(position[parent], device),
                                    to_tensor(relation[edges], device)))
        return TreeInput(to_tensor(t.features, device), tuple(levels), to_tensor(t.root, device),
                         to_tensor(t.node_index, device), to_tensor(t.node_mask, device))

    def forward(self, batch: TreeInput) -> EncoderOutput:
        s = self.embed(batch.features)
        x_iou = self.input_iou(s)  # (N, 3H), every node at once
        x_f = self.input_forget(s)  # (N, H)
        n, hid = s.shape[0], self.hidden
        h = s.new_zeros(n, hid)
        c = s.new_zeros(n, hid)
        w_rel = self.child_relation.permute(1, 0, 2).reshape(hid, -1)  # (H, R*H): h_k @ W_r for all r
        for lv in batch.levels:
            m = lv.nodes.shape[0]
            h_k, c_k = h[lv.child], c[lv.child]  # children are lower, so already final
            msg = (h_k @ w_rel).view(-1, len(TREE_RELATIONS), hid)
            msg = msg[torch.arange(msg.shape[0], device=msg.device), lv.relation]
            h_hat = s.new_zeros(m, hid).index_add(0, lv.local_parent, msg)
            i, o, u = (x_iou[lv.nodes] + self.child_iou(h_hat)).chunk(3, dim=-1)
            f = torch.sigmoid(x_f[lv.parent] + self.child_forget(h_k))
            fc = s.new_zeros(m, hid).index_add(0, lv.local_parent, f * c_k)
            c_j = torch.sigmoid(i) * torch.tanh(u) + fc
            h_j = torch.sigmoid(o) * torch.tanh(c_j)
            # out of place: earlier levels' gathers keep their own versions for autograd
            h = h.index_copy(0, lv.nodes, h_j)
            c = c.index_copy(0, lv.nodes, c_j)
        mask = batch.mask.unsqueeze(-1)
        return EncoderOutput(h[batch.root], h[batch.node_index] * mask, batch.mask)

    def entry_boxes(self, batch: TreeInput) -> torch.Tensor:
        return boxes_from_vectors(batch.features[batch.node_index], batch.mask)
