"""Formula encoders (neural/encoders): one contract every encoder passes, then each
encoder against a naive per-node loop and its own structural properties."""

from __future__ import annotations

from typing import Callable

import numpy as np
import pytest
import torch

from neural.encoders import (
    EncoderOutput, FormulaEncoder, GraphEncoder, SequentialEncoder, TreeLSTMEncoder, build_encoder,
)
from neural.encoding import encode_graphs, encode_trees
from neural.sequences import encode_sequences
from specs.sampler import Specification, sample_batch, specification

REGIONS = {"A": (0.5, 2.0, 1.0, 2.5), "B": (3.0, 4.5, 0.0, 1.5), "C": (2.0, 3.5, 3.0, 4.5)}
#: Formulas the templates lack: until (both relations), negation, a deep chain, a lone leaf.
EXTRA = ("(!in(C)) U[0,12] (F[1,2] in(A))", "(in(A) & in(B)) U[2,9] G[0,3] in(C)",
         "F[0,2] G[0,3] !F[1,2] G[0,1] in(A)", "in(B)")
SMALL = {"seq": dict(embed_dim=8, hidden=12), "gnn": dict(hidden=12, steps=3),
         "tree": dict(embed_dim=8, hidden=12)}
#: kind -> number of memory entries of each formula.
COUNTS: dict[str, Callable[[list], np.ndarray]] = {
    "seq": lambda items: encode_sequences(items).lengths,
    "gnn": lambda items: encode_graphs(items).sizes,
    "tree": lambda items: encode_trees(items).sizes,
}
KINDS = tuple(SMALL)


def _specs(seed: int = 0) -> list[Specification]:
    """The 54-variant training batch plus the extra formulas."""
    return sample_batch(None, np.random.default_rng(seed)) + [specification(f, REGIONS) for f in EXTRA]


def _encoder(kind: str, seed: int = 0, **sizes: int) -> FormulaEncoder:
    torch.manual_seed(seed)
    return build_encoder(kind, **(sizes or SMALL[kind])).double()


def _encode(enc: FormulaEncoder, items: list) -> EncoderOutput:
    batch = enc.prepare(items)
    batch = type(batch)(**{k: (v.double() if torch.is_tensor(v) and v.is_floating_point() else v)
                           for k, v in vars(batch).items()})
    return enc(batch)


@pytest.fixture(scope="module")
def specs() -> list[Specification]:
    return _specs()


# ----------------------------------------------------------- contract ----


@pytest.mark.parametrize("kind", KINDS)
def test_shapes_and_mask(kind: str, specs) -> None:
    enc = _encoder(kind)
    out = _encode(enc, specs)
    counts = torch.as_tensor(COUNTS[kind](specs))
    b, n_max, h = len(specs), int(counts.max()), enc.out_dim
    assert out.summary.shape == (b, h) and out.memory.shape == (b, n_max, h) and out.mask.shape == (b, n_max)
    assert out.mask.dtype == torch.bool
    assert torch.equal(out.mask.sum(1), counts)
    assert torch.equal(out.mask, torch.arange(n_max) < counts[:, None])  # real entries first
    assert torch.isfinite(out.summary).all() and torch.isfinite(out.memory).all()
    assert (out.memory[~out.mask] == 0).all()  # padding carries nothing


@pytest.mark.parametrize("kind", KINDS)
def test_batch_equals_items_one_at_a_time(kind: str, specs) -> None:
    enc = _encoder(kind)
    out = _encode(enc, specs)
    for i, spec in enumerate(specs):
        one = _encode(enc, [spec])
        n = int(one.mask.sum())
        assert one.mask.all() and int(out.mask[i].sum()) == n
        torch.testing.assert_close(out.summary[i], one.summary[0], atol=1e-5, rtol=0)
        torch.testing.assert_close(out.memory[i, :n], one.memory[0], atol=1e-5, rtol=0)


@pytest.mark.parametrize("kind", KINDS)
def test_items_are_independent_and_order_does_not_matter(kind: str, specs) -> None:
    enc = _encoder(kind)
    out = _encode(enc, specs)
    # perturb one formula (a different, longer one): the others do not move
    changed = [specification(EXTRA[2], REGIONS)] + specs[1:]
    moved = _encode(enc, changed)
    assert not torch.allclose(moved.summary[0], out.summary[0])
    torch.testing.assert_close(moved.summary[1:], out.summary[1:], atol=1e-12, rtol=0)
    for i in range(1, len(specs)):
        n = int(out.mask[i].sum())
        torch.testing.assert_close(moved.memory[i, :n], out.memory[i, :n], atol=1e-12, rtol=0)
    # permuting the batch permutes the outputs
    perm = torch.randperm(len(specs), generator=torch.Generator().manual_seed(1))
    shuffled = _encode(enc, [specs[int(j)] for j in perm])
    torch.testing.assert_close(shuffled.summary, out.summary[perm], atol=1e-12, rtol=0)
    n = shuffled.memory.shape[1]
    torch.testing.assert_close(shuffled.memory, out.memory[perm, :n], atol=1e-12, rtol=0)


@pytest.mark.parametrize("kind", KINDS)
def test_gradients_reach_every_parameter(kind: str, specs) -> None:
    enc = _encoder(kind)
    out = _encode(enc, specs)
    loss = out.summary.sum() + (out.memory * out.mask.unsqueeze(-1)).sum()
    loss.backward()
    for name, p in enc.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all(), name
        assert p.grad.abs().sum() > 0, name


@pytest.mark.parametrize("kind", KINDS)
def test_deterministic_under_manual_seed(kind: str, specs) -> None:
    a = _encode(_encoder(kind, seed=3), specs)
    b = _encode(_encoder(kind, seed=3), specs)
    c = _encode(_encoder(kind, seed=4), specs)
    assert all(torch.equal(x, y) for x, y in zip(a, b))
    assert not torch.equal(a.summary, c.summary)


@pytest.mark.parametrize("kind", KINDS)
def test_default_sizes_on_the_training_batch(kind: str) -> None:
    torch.manual_seed(0)
    enc = build_encoder(kind)
    train = sample_batch(None, np.random.default_rng(5))
    assert len(train) == 54
    out = enc(enc.prepare(train))
    assert enc.out_dim == 128 and out.summary.shape == (54, 128) and out.memory.shape[-1] == 128
    assert torch.isfinite(out.summary).all()


def test_build_encoder_kinds_and_sizes() -> None:
    assert isinstance(build_encoder("seq"), SequentialEncoder)
    assert isinstance(build_encoder("gnn", steps=2), GraphEncoder)
    assert isinstance(build_encoder("tree", embed_dim=16, hidden=8), TreeLSTMEncoder)
    with pytest.raises(ValueError, match="unknown encoder kind 'lstm'"):
        build_encoder("lstm")
    with pytest.raises(ValueError, match="not \\['steps'\\]"):
        build_encoder("tree", steps=3)
    with pytest.raises(ValueError, match="not \\['embed_dim'\\]"):
        build_encoder("gnn", embed_dim=3)


# ---------------------------------------------------------------- GNN ----


def _gnn_naive(enc: GraphEncoder, item) -> tuple[torch.Tensor, torch.Tensor]:
    """The paper's equations node by node, edge by edge, for one formula."""
    g = encode_graphs([item])
    x = torch.as_tensor(g.features, dtype=torch.float64)
    hid, n = enc.hidden, x.shape[0]
    w3 = [enc.relation.weight[r * hid:(r + 1) * hid] for r in range(4)]
    h0 = [enc.embed(x[i]) for i in range(n)]
    h = list(h0)
    for _ in range(enc.steps):
        bar = [torch.cat([h0[i], h[i]]) for i in range(n)]
        new = []
        for i in range(n):
            z = enc.self_loop(bar[i])
            for (j, p), r in zip(g.edge_index.T.tolist(), g.edge_type.tolist()):
                if p == i:
                    z = z + w3[r] @ bar[j]
            new.append(torch.tanh(z))
        h = new
    pooled = torch.stack([enc.pool(torch.cat([h0[i], h[i]])) for i in range(n)]).max(0).values
    return pooled, torch.stack(h)


def test_gnn_equals_naive_loop(specs) -> None:
    enc = _encoder("gnn")
    items = specs[:3] + specs[-4:]
    out = _encode(enc, items)
    with torch.no_grad():
        for i, item in enumerate(items):
            summary, nodes = _gnn_naive(enc, item)
            torch.testing.assert_close(out.summary[i], summary, atol=1e-10, rtol=0)
            torch.testing.assert_close(out.memory[i, :nodes.shape[0]], nodes, atol=1e-10, rtol=0)


def test_gnn_tells_until_left_from_right_by_its_relation_weights() -> None:
    left, right = specification("in(A) U[0,5] in(B)", REGIONS), specification("in(B) U[0,5] in(A)", REGIONS)
    enc = _encoder("gnn")
    out = _encode(enc, [left, right])
    assert (out.summary[0] - out.summary[1]).abs().max() > 1e-6
    # with W_{2,3} = W_{3,3} the two graphs are the same up to node order: same summary
    hid = enc.hidden
    with torch.no_grad():
        enc.relation.weight[3 * hid:] = enc.relation.weight[2 * hid:3 * hid]
    tied = _encode(enc, [left, right])
    torch.testing.assert_close(tied.summary[0], tied.summary[1], atol=1e-12, rtol=0)


def test_gnn_trains_a_weight_per_relation(specs) -> None:
    enc = _encoder("gnn")
    out = _encode(enc, specs)
    out.summary.sum().backward()
    hid = enc.hidden
    for r in range(4):
        assert enc.relation.weight.grad[r * hid:(r + 1) * hid].abs().sum() > 0, r


# ----------------------------------------------------------- Tree-LSTM ----


def _tree_naive(enc: TreeLSTMEncoder, item) -> tuple[torch.Tensor, torch.Tensor]:
    """Child-sum Tree-LSTM by recursion from the root, for one formula."""
    t = encode_trees([item])
    x = torch.as_tensor(t.features, dtype=torch.float64)
    hid = enc.hidden
    rel_row = {0: 0, 2: 1, 3: 2}
    kids: dict[int, list[tuple[int, int]]] = {}
    for c, p, r in zip(t.child.tolist(), t.parent.tolist(), t.relation.tolist()):
        kids.setdefault(p, []).append((c, rel_row[r]))
    hs: dict[int, torch.Tensor] = {}

    def node(j: int) -> tuple[torch.Tensor, torch.Tensor]:
        s = enc.embed(x[j])
        states = [(node(k), r) for k, r in kids.get(j, [])]
        h_hat = sum((enc.child_relation[r].T @ hk for (hk, _), r in states), torch.zeros(hid, dtype=x.dtype))
        i, o, u = (enc.input_iou(s) + enc.child_iou(h_hat)).chunk(3)
        c = torch.sigmoid(i) * torch.tanh(u)
        for (hk, ck), _ in states:
            c = c + torch.sigmoid(enc.input_forget(s) + enc.child_forget(hk)) * ck
        h = torch.sigmoid(o) * torch.tanh(c)
        hs[j] = h
        return h, c

    root, _ = node(0)
    return root, torch.stack([hs[j] for j in range(x.shape[0])])


def test_tree_equals_naive_recursion(specs) -> None:
    enc = _encoder("tree")
    items = specs[:3] + specs[-4:]
    out = _encode(enc, items)
    with torch.no_grad():
        for i, item in enumerate(items):
            summary, nodes = _tree_naive(enc, item)
            torch.testing.assert_close(out.summary[i], summary, atol=1e-10, rtol=0)
            torch.testing.assert_close(out.memory[i, :nodes.shape[0]], nodes, atol=1e-10, rtol=0)


def test_tree_leaf_by_hand() -> None:
    enc = _encoder("tree")
    out = _encode(enc, [specification("in(A)", REGIONS)])
    p = {k: v.detach().numpy() for k, v in enc.state_dict().items()}
    x = np.zeros(14)
    x[10:14] = np.asarray(REGIONS["A"]) / 5.0  # Table I box, scaled by the workspace side
    s = p["embed.weight"] @ x + p["embed.bias"]
    i, o, u = np.split(p["input_iou.weight"] @ s + p["input_iou.bias"], 3)
    sig = lambda z: 1.0 / (1.0 + np.exp(-z))  # noqa: E731
    h = sig(o) * np.tanh(sig(i) * np.tanh(u))
    np.testing.assert_allclose(out.summary[0].detach().numpy(), h, atol=1e-12)
    np.testing.assert_allclose(out.memory[0, 0].detach().numpy(), h, atol=1e-12)


def test_tree_root_depends_on_its_deepest_leaf() -> None:
    enc = _encoder("tree")
    chain = "F[0,2] G[0,3] !F[1,2] G[0,1] in(A)"  # six levels; in(A) the only leaf
    moved = dict(REGIONS, A=(1.0, 2.0, 1.0, 2.5))
    out = _encode(enc, [specification(chain, REGIONS), specification(chain, moved)])
    assert len(enc.prepare([specification(chain, REGIONS)]).levels) == 6
    assert (out.summary[0] - out.summary[1]).abs().max() > 1e-8


def test_tree_tells_until_left_from_right() -> None:
    enc = _encoder("tree")
    out = _encode(enc, [specification("in(A) U[0,5] in(B)", REGIONS), specification("in(B) U[0,5] in(A)", REGIONS)])
    assert (out.summary[0] - out.summary[1]).abs().max() > 1e-6
    out.summary.sum().backward()
    for r in range(3):  # plain rows get no gradient here (no plain edges); until rows do
        assert (enc.child_relation.grad[r].abs().sum() > 0) == (r > 0), r
