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

from neural.batches import TreeBatch
from neural.encoders.base import EncoderOutput, FormulaEncoder, boxes_from_vectors, to_tensor
from neural.encoding import (
    DEFAULT_CONFIG, REL_PLAIN, REL_UNTIL_LEFT, REL_UNTIL_RIGHT, VECTOR_DIM, EncodingConfig, RegionsArg, encode_trees,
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
class OrderedLevel:
    """One height in :class:`LevelOrder`: its edges sorted by their child's height, ``pieces``
    the rows of the lower heights that are their children, in that order, as (height, start,
    stop) slices of those heights' rows."""

    pieces: tuple[tuple[int, int, int], ...]
    local_parent: torch.Tensor  # (e_h,) the parent's row within this height
    relation: torch.Tensor  # (e_h,) row of W_r


@dataclass(frozen=True)
class LevelOrder:
    """The batch's nodes renumbered height by height (:attr:`neural.batches.TreeBatch.level_order`),
    as the hoisted Tree-LSTM reads them (:meth:`TreeLSTMEncoder._forward_hoisted`): every height's
    children are a few contiguous slices of the lower heights' rows, so nothing is gathered or
    scattered across the batch but the last read of root and memory."""

    features: torch.Tensor  # (N, 14), height by height
    sizes: tuple[int, ...]  # nodes per height, leaves first
    levels: tuple[OrderedLevel, ...]  # heights 1, 2, ...
    root: torch.Tensor  # (B,) in the new numbering
    node_index: torch.Tensor  # (B, N_max) in the new numbering, padded with 0


@dataclass(frozen=True)
class TreeInput:
    features: torch.Tensor  # (N, 14)
    levels: tuple[TreeLevel, ...]  # leaves first
    root: torch.Tensor  # (B,)
    node_index: torch.Tensor  # (B, N_max), padded with 0
    mask: torch.Tensor  # (B, N_max) bool
    ordered: LevelOrder | None = None  # the same batch for the hoisted form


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
        #: whether :meth:`encode` and :meth:`to_input` also lay the batch out by height
        #: (:class:`LevelOrder`, for the hoisted form; set by the compiled training step)
        self.level_order = False

    def encode(self, items: Sequence[Any], regions: RegionsArg = None, config: EncodingConfig | None = None) -> TreeBatch:
        t = encode_trees(items, regions, config or DEFAULT_CONFIG)
        t.level_edges  # computed here (cached on the batch), the numpy half's work
        if self.level_order:
            t.level_order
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
        ordered = None
        if self.level_order:
            lo = t.level_order
            ordered = LevelOrder(
                to_tensor(t.features[lo.order], device), tuple(int(lv.size) for lv in t.levels),
                tuple(OrderedLevel(p, to_tensor(lo.local[t.parent[e]], device), to_tensor(relation[e], device))
                      for e, p in zip(lo.edges, lo.pieces)),
                to_tensor(lo.position[t.root], device), to_tensor(lo.position[t.node_index], device))
        return TreeInput(to_tensor(t.features, device), tuple(levels), to_tensor(t.root, device),
                         to_tensor(t.node_index, device), to_tensor(t.node_mask, device), ordered)

    def forward(self, batch: TreeInput, hoist: bool = False) -> EncoderOutput:
        """``hoist``: :meth:`_forward_hoisted`, the training fast path's form of the same function."""
        if hoist:
            return self._forward_hoisted(batch)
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

    def _forward_hoisted(self, batch: TreeInput) -> EncoderOutput:
        """:meth:`forward` summed in another order, with fewer multiply-adds and no gathers or
        scatters over the batch (the compiled training step, :func:`neural.train_fast.compile_for_training`),
        on the batch's :class:`LevelOrder`. The embedding is folded into the input projections,
        one (N, 14) by (14, 4H) product; each height's gates and states are its own rows, and
        its children's states a few slices of the lower heights'; the leaves (height 0) skip the
        children's products, whose input is zero there; and each parent's children are summed
        per relation before W_r, (m, R H) by (R H, H), rather than every child multiplied by all
        R relations and one kept."""
        lo = batch.ordered
        if lo is None:
            raise ValueError("the hoisted Tree-LSTM needs the batch's level order (set level_order before to_input)")
        hid, n_rel = self.hidden, len(TREE_RELATIONS)
        w_in = torch.cat([self.input_iou.weight, self.input_forget.weight])  # (4H, E)
        b_in = torch.cat([self.input_iou.bias, self.input_forget.bias])
        x_in = torch.addmm(torch.addmv(b_in, w_in, self.embed.bias), lo.features, (w_in @ self.embed.weight).t())
        w_rel = self.child_relation.reshape(n_rel * hid, hid)
        hs: list[torch.Tensor] = []
        cs: list[torch.Tensor] = []
        for depth, x_h in enumerate(x_in.split(lo.sizes)):
            x_iou, x_f = x_h.split([3 * hid, hid], 1)
            if depth == 0:  # the leaves: h_hat and the forget terms are zero
                i, o, u = x_iou.chunk(3, dim=-1)
                c_j = torch.sigmoid(i) * torch.tanh(u)
            else:
                lv, m = lo.levels[depth - 1], x_h.shape[0]
                h_k = torch.cat([hs[j][a:b] for j, a, b in lv.pieces])
                c_k = torch.cat([cs[j][a:b] for j, a, b in lv.pieces])
                per_rel = h_k.new_zeros(m * n_rel, hid).index_add(0, lv.local_parent * n_rel + lv.relation, h_k)
                i, o, u = (x_iou + self.child_iou(per_rel.view(m, n_rel * hid) @ w_rel)).chunk(3, dim=-1)
                f = torch.sigmoid(x_f[lv.local_parent] + self.child_forget(h_k))
                c_j = torch.sigmoid(i) * torch.tanh(u) + h_k.new_zeros(m, hid).index_add(0, lv.local_parent, f * c_k)
            hs.append(torch.sigmoid(o) * torch.tanh(c_j))
            cs.append(c_j)
        h = torch.cat(hs)
        mask = batch.mask.unsqueeze(-1)
        return EncoderOutput(h[lo.root], h[lo.node_index] * mask, batch.mask)

    def entry_boxes(self, batch: TreeInput) -> torch.Tensor:
        return boxes_from_vectors(batch.features[batch.node_index], batch.mask)
