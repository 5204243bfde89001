"""Table I vectors, sequences, trees and graphs (neural/encoding.py)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import neural.encoding as enc
import stl
from neural.encoding import (
    REL_INTERVAL, REL_PLAIN, REL_UNTIL_LEFT, REL_UNTIL_RIGHT, TOK_PAD, EncodingConfig, encode_graphs, encode_trees,
)
from neural.sequences import encode_sequences, token_texts
from specs.sampler import sample_batch
from specs.templates import variants
from stl.parser import tokenize

RAW = EncodingConfig(time_scale=1.0, space_scale=1.0)
EXAMPLE = "(F[0,2] in(A)) & (G[4,7] in(B))"
REGIONS = {"A": (0.5, 2.0, 1.0, 2.5), "B": (3.0, 4.5, 0.0, 1.5), "C": (2.0, 3.5, 3.0, 4.5)}
UNTIL = "(!in(C)) U[0,12] (F[1,2] in(A))"


def _row(*, onehot: int | None = None, iv: tuple = (0, 0), box: tuple = (0, 0, 0, 0)) -> list[float]:
    r = [0.0] * 14
    if onehot is not None:
        r[onehot] = 1.0
    r[8:10] = iv
    r[10:14] = box
    return r


# ------------------------------------------------------------ sequences ----


def test_table_i_vectors_by_hand() -> None:
    enc = encode_sequences(stl.parse(EXAMPLE), REGIONS, RAW)  # A = (0.5, 2, 1, 2.5), B = (3, 4.5, 0, 1.5)
    expected = np.array([
        [0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0],          # (
        [0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0],          # F
        [0, 0, 0, 0, 0, 0, 0, 0, 0, 2, 0, 0, 0, 0],          # [0,2]
        [0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0.5, 2.0, 1.0, 2.5],  # in(A)
        [0, 0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0],          # )
        [0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0],          # &
        [0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0],          # (
        [0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0],          # G
        [0, 0, 0, 0, 0, 0, 0, 0, 4, 7, 0, 0, 0, 0],          # [4,7]
        [0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 3.0, 4.5, 0.0, 1.5],  # in(B)
        [0, 0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0],          # )
    ], dtype=np.float32)
    assert enc.features.shape == (1, 11, 14) and enc.features.dtype == np.float32
    np.testing.assert_array_equal(enc.features[0], expected)
    assert enc.lengths.tolist() == [11] and enc.mask.all()
    assert token_texts(stl.parse(EXAMPLE)) == ["(", "F", "[0,2]", "in(A)", ")", "&", "(", "G", "[4,7]",
                                               "in(B)", ")"]


def test_not_or_until_and_literal_boxes() -> None:
    phi = stl.parse("!in(1, 2, 3, 4) | (in(A) U[3,5] F[0,1] G[2,6] in(A))")
    assert str(phi) == "(!in(1.0, 2.0, 3.0, 4.0)) | (in(A) U[3,5] (F[0,1] G[2,6] in(A)))"
    f = encode_sequences(phi, REGIONS, RAW).features[0]
    A = REGIONS["A"]
    expected = [
        _row(onehot=6), _row(onehot=0), _row(box=(1, 2, 3, 4)), _row(onehot=7), _row(onehot=2),
        _row(onehot=6), _row(box=A), _row(onehot=5), _row(iv=(3, 5)), _row(onehot=6), _row(onehot=3),
        _row(iv=(0, 1)), _row(onehot=4), _row(iv=(2, 6)), _row(box=A), _row(onehot=7), _row(onehot=7),
    ]
    np.testing.assert_array_equal(f, np.array(expected, dtype=np.float32))


def test_default_scaling() -> None:
    raw = encode_sequences(EXAMPLE, REGIONS, RAW).features
    scaled = encode_sequences(EXAMPLE, REGIONS).features
    np.testing.assert_allclose(scaled[..., :8], raw[..., :8])
    np.testing.assert_allclose(scaled[..., 8:10], raw[..., 8:10] / 16.0)
    np.testing.assert_allclose(scaled[..., 10:], raw[..., 10:] / 5.0)
    custom = encode_trees(EXAMPLE, REGIONS, EncodingConfig(time_scale=2.0, space_scale=0.5)).features
    np.testing.assert_allclose(custom[3, 8:10], [2.0, 3.5])  # G[4,7] / 2
    np.testing.assert_allclose(custom[4, 10:], np.array(REGIONS["B"]) / 0.5)
    specs = sample_batch(variants(("T1", "T2", "T3", "T4", "T'1", "T'2", "T'3")), 0)
    f = encode_graphs(specs).features
    assert f.min() >= 0.0 and f.max() <= 1.0  # the default scales map the paper's specs into [0, 1]
    with pytest.raises(ValueError, match="positive"):
        EncodingConfig(time_scale=0.0)


def _text_tokens(text: str, regions: dict) -> list[tuple]:
    """An independent reading of the canonical text into Table I elements."""
    toks = [t.text for t in tokenize(text) if t.kind != "end"]
    out: list[tuple] = []
    i = 0
    while i < len(toks):
        t = toks[i]
        if t == "in":
            j = toks.index(")", i)
            args = [a for a in toks[i + 2:j] if a != ","]
            box = tuple(regions[args[0]]) if len(args) == 1 else tuple(float(a) for a in args)
            out.append(("box", tuple(float(np.float32(v)) for v in box)))  # features are float32
            i = j + 1
        elif t == "[":
            assert toks[i + 2] == "," and toks[i + 4] == "]"
            out.append(("iv", (float(toks[i + 1]), float(toks[i + 3]))))
            i += 5
        else:
            out.append((t, None))
            i += 1
    return out


def _seq_elements(features: np.ndarray) -> list[tuple]:
    names = ["!", "&", "|", "F", "G", "U", "(", ")"]
    out: list[tuple] = []
    for r in features:
        hot = np.flatnonzero(r[:8])
        if hot.size:
            assert hot.size == 1 and not r[8:].any()
            out.append((names[hot[0]], None))
        elif r[10:].any():
            assert not r[8:10].any()
            out.append(("box", tuple(float(v) for v in r[10:])))
        else:
            out.append(("iv", (float(r[8]), float(r[9]))))
    return out


_atom = st.one_of(st.sampled_from(["in(A)", "in(B)", "in(C)"]),
                  st.builds(lambda x, y: f"in({x}, {x + 1.5}, {y}, {y + 1.5})",
                            st.integers(0, 3), st.integers(0, 3)))
_interval = st.builds(lambda a, d: f"[{a},{a + d}]", st.integers(0, 9), st.integers(0, 6))
_text = st.recursive(_atom, lambda kids: st.one_of(
    st.builds(lambda k: f"!({k})", kids),
    st.builds(lambda o, i, k: f"{o}{i} ({k})", st.sampled_from("FG"), _interval, kids),
    st.builds(lambda a, o, b: f"({a}) {o} ({b})", kids, st.sampled_from(["&", "|"]), kids),
    st.builds(lambda a, i, b: f"({a}) U{i} ({b})", kids, _interval, kids)), max_leaves=10)


@settings(max_examples=150, deadline=None)
@given(_text)
def test_tokens_follow_the_canonical_text(text: str) -> None:
    phi = stl.parse(text)
    enc = encode_sequences(phi, REGIONS, RAW)
    assert _seq_elements(enc.features[0]) == _text_tokens(str(phi), REGIONS)


def test_tokens_follow_the_canonical_text_for_every_variant() -> None:
    specs = sample_batch(variants(("T1", "T2", "T3", "T4", "T'1", "T'2", "T'3")), 4)
    enc = encode_sequences(specs, config=RAW)
    for b, spec in enumerate(specs):
        n = int(enc.lengths[b])
        assert _seq_elements(enc.features[b, :n]) == _text_tokens(spec.text, spec.regions_dict)
        assert len(token_texts(spec.formula)) == n


# ---------------------------------------------------------------- trees ----


def test_tree_by_hand() -> None:
    t = encode_trees(EXAMPLE, REGIONS, RAW)
    expected = np.array([
        _row(onehot=1),                  # 0 &
        _row(onehot=3, iv=(0, 2)),       # 1 F[0,2]
        _row(box=REGIONS["A"]),          # 2 in(A)
        _row(onehot=4, iv=(4, 7)),       # 3 G[4,7]
        _row(box=REGIONS["B"]),          # 4 in(B)
    ], dtype=np.float32)
    np.testing.assert_array_equal(t.features, expected)
    assert t.child.tolist() == [1, 2, 3, 4] and t.parent.tolist() == [0, 1, 0, 3]
    assert t.relation.tolist() == [REL_PLAIN] * 4
    assert t.height.tolist() == [2, 1, 0, 1, 0]
    assert [lv.tolist() for lv in t.levels] == [[2, 4], [1, 3], [0]]
    assert [e.tolist() for e in t.level_edges] == [[], [1, 3], [0, 2]]
    assert t.root.tolist() == [0] and t.sizes.tolist() == [5] and t.batch.tolist() == [0] * 5
    assert t.node_index.tolist() == [[0, 1, 2, 3, 4]] and t.node_mask.all()


def test_until_tree_and_graph_relations() -> None:
    phi = stl.parse(UNTIL)
    t = encode_trees(phi, REGIONS, RAW)
    # nodes: 0 U[0,12], 1 !, 2 in(C), 3 F[1,2], 4 in(A)
    assert t.kinds.tolist() == [5, 0, 9, 3, 9]
    np.testing.assert_array_equal(t.features[0], _row(onehot=5, iv=(0, 12)))
    assert list(zip(t.child.tolist(), t.parent.tolist(), t.relation.tolist())) == [
        (1, 0, REL_UNTIL_LEFT), (2, 1, REL_PLAIN), (3, 0, REL_UNTIL_RIGHT), (4, 3, REL_PLAIN)]
    g = encode_graphs(phi, REGIONS, RAW)
    # nodes: 0 U, 1 [0,12], 2 !, 3 in(C), 4 F, 5 [1,2], 6 in(A)
    assert g.kinds.tolist() == [5, 8, 0, 9, 3, 8, 9]
    assert g.edge_index.T.tolist() == [[1, 0], [2, 0], [3, 2], [4, 0], [5, 4], [6, 4]]
    assert g.edge_type.tolist() == [REL_INTERVAL, REL_UNTIL_LEFT, REL_PLAIN, REL_UNTIL_RIGHT,
                                    REL_INTERVAL, REL_PLAIN]
    np.testing.assert_array_equal(g.features[0], _row(onehot=5))
    np.testing.assert_array_equal(g.features[1], _row(iv=(0, 12)))
    np.testing.assert_array_equal(g.features[3], _row(box=REGIONS["C"]))


def test_graph_by_hand() -> None:
    g = encode_graphs(EXAMPLE, REGIONS, RAW)
    expected = np.array([
        _row(onehot=1),            # 0 &
        _row(onehot=3),            # 1 F
        _row(iv=(0, 2)),           # 2 [0,2]
        _row(box=REGIONS["A"]),    # 3 in(A)
        _row(onehot=4),            # 4 G
        _row(iv=(4, 7)),           # 5 [4,7]
        _row(box=REGIONS["B"]),    # 6 in(B)
    ], dtype=np.float32)
    np.testing.assert_array_equal(g.features, expected)
    assert g.edge_index.tolist() == [[1, 2, 3, 4, 5, 6], [0, 1, 1, 0, 4, 4]]
    assert g.edge_type.tolist() == [0, 1, 0, 0, 1, 0]
    assert g.root.tolist() == [0] and g.batch.tolist() == [0] * 7
    assert g.node_index.shape == (1, 7) and g.node_mask.all()


def _specs() -> list:
    return sample_batch(variants(("T1", "T2", "T3", "T4", "T'1", "T'2", "T'3")), 21)


def test_sequence_batch_equals_one_at_a_time() -> None:
    specs = _specs()
    batch = encode_sequences(specs)
    assert batch.features.shape == (len(specs), int(batch.lengths.max()), 14)
    for b, spec in enumerate(specs):
        one = encode_sequences(spec)
        n = int(one.lengths[0])
        assert batch.lengths[b] == n
        np.testing.assert_array_equal(batch.features[b, :n], one.features[0])
        assert not batch.features[b, n:].any()
        assert batch.mask[b].tolist() == [True] * n + [False] * (batch.mask.shape[1] - n)
        assert batch.kinds[b, :n].tolist() == one.kinds[0].tolist()
        assert (batch.kinds[b, n:] == TOK_PAD).all()


@pytest.mark.parametrize("encode", [encode_trees, encode_graphs])
def test_tree_and_graph_batches_equal_one_at_a_time(encode) -> None:
    specs = _specs()
    batch = encode(specs)
    edges = (np.stack([batch.child, batch.parent]) if encode is encode_trees else batch.edge_index)
    rel = batch.relation if encode is encode_trees else batch.edge_type
    for b, spec in enumerate(specs):
        one = encode(spec)
        nodes = batch.node_index[b][batch.node_mask[b]]
        assert nodes.tolist() == np.flatnonzero(batch.batch == b).tolist()
        assert batch.root[b] == nodes[0] == batch.offsets[b] and batch.sizes[b] == nodes.size
        np.testing.assert_array_equal(batch.features[nodes], one.features)
        np.testing.assert_array_equal(batch.kinds[nodes], one.kinds)
        mine = batch.batch[edges[0]] == b
        assert (batch.batch[edges[1][mine]] == b).all()
        one_edges = np.stack([one.child, one.parent]) if encode is encode_trees else one.edge_index
        np.testing.assert_array_equal(edges[:, mine] - batch.offsets[b], one_edges)
        one_rel = one.relation if encode is encode_trees else one.edge_type
        np.testing.assert_array_equal(rel[mine], one_rel)
        if encode is encode_trees:
            np.testing.assert_array_equal(batch.height[nodes], one.height)


@pytest.mark.parametrize("encode", [encode_sequences, encode_trees, encode_graphs])
def test_small_batches_rows_in_python_equal_numpys(monkeypatch: pytest.MonkeyPatch, encode) -> None:
    specs = _specs() + [stl.parse(UNTIL), stl.parse("F[0,3] in(0.25, 1e30, -3, 2)")]
    monkeypatch.setattr(enc, "SMALL_FEATURES", 10**9)
    python = [encode(s, REGIONS).features for s in specs] + [encode(specs, REGIONS).features]
    monkeypatch.setattr(enc, "SMALL_FEATURES", 0)
    numpy = [encode(s, REGIONS).features for s in specs] + [encode(specs, REGIONS).features]
    for a, b in zip(python, numpy):
        assert a.dtype == b.dtype == np.float32
        np.testing.assert_array_equal(a, b)
    for limit in (10**9, 0):  # a coordinate beyond float32 after scaling: the same error either way
        monkeypatch.setattr(enc, "SMALL_FEATURES", limit)
        with pytest.raises(ValueError, match="too large to encode"):
            encode(stl.parse("F[0,3] in(0, 1e300, 0, 1)"))


def test_tree_levels_allow_bottom_up_order() -> None:
    specs = _specs()
    t = encode_trees(specs)
    n, n_b = t.features.shape[0], len(specs)
    assert t.child.size == n - n_b
    # every node but the roots has exactly one parent; roots have none
    parents = np.bincount(t.child, minlength=n)
    assert parents[t.root].sum() == 0 and (np.delete(parents, t.root) == 1).all()
    assert (t.height[t.child] < t.height[t.parent]).all()
    assert np.array_equal(np.sort(np.concatenate(t.levels)), np.arange(n))
    for h, (lv, ed) in enumerate(zip(t.levels, t.level_edges)):
        assert (t.height[lv] == h).all() and (t.height[t.parent[ed]] == h).all()
        # a node's height is one more than its highest child's
        for p in lv:
            kids = t.child[t.parent == p]
            assert t.height[p] == (t.height[kids].max() + 1 if kids.size else 0)
    assert (t.kinds[t.levels[0]] == 9).all()  # leaves are predicates


@pytest.mark.parametrize("extra", [[], [stl.parse("!in(1, 2, 1, 2) U[0,4] (in(3, 4, 3, 4) | F[0,2] in(0, 1, 0, 1))")]])
def test_the_level_order_makes_every_heights_children_runs_of_lower_heights(extra: list) -> None:
    t = encode_trees(_specs() + extra)
    lo = t.level_order
    n = t.features.shape[0]
    assert np.array_equal(np.sort(lo.order), np.arange(n)) and np.array_equal(lo.position[lo.order], np.arange(n))
    assert (np.diff(t.height[lo.order]) >= 0).all()  # height by height, leaves first
    rows = [lo.order[lo.position[nodes].min():lo.position[nodes].max() + 1] for nodes in t.levels]  # each height's rows
    for h, (edges, pieces) in enumerate(zip(lo.edges, lo.pieces), start=1):
        assert np.array_equal(np.sort(edges), np.sort(t.level_edges[h]))  # the same edges, reordered
        assert np.array_equal(np.concatenate([rows[j][a:b] for j, a, b in pieces]), t.child[edges])
        assert np.array_equal(rows[h][lo.local[t.parent[edges]]], t.parent[edges])


def test_regions_per_item_and_specifications_bring_their_own() -> None:
    phi = stl.parse("F[0,3] in(A)")
    r1, r2 = {"A": (0, 1, 0, 1)}, {"A": (2, 3, 2, 3)}
    enc = encode_sequences([phi, phi], [r1, r2], RAW)
    np.testing.assert_array_equal(enc.features[0, 2, 10:], [0, 1, 0, 1])
    np.testing.assert_array_equal(enc.features[1, 2, 10:], [2, 3, 2, 3])
    spec = sample_batch(variants(["T'1"]), 0)[0]
    from_spec = encode_graphs(spec, config=RAW).features
    box = spec.regions_dict["A"]
    np.testing.assert_allclose(from_spec[-1, 10:], box)
    with pytest.raises(ValueError, match="2 regions maps for 1 formulas"):
        encode_trees([phi], [r1, r2])


@pytest.mark.parametrize("text, match", [
    ("F[0,2] (x[0] > 1)", "outside the paper's vocabulary"),
    ("G[0,2] true", "outside the paper's vocabulary"),
    ("false | in(A)", "outside the paper's vocabulary"),
    ("F[0,2] in(Z)", "region 'Z' is not in the regions map"),
])
@pytest.mark.parametrize("encode", [encode_sequences, encode_trees, encode_graphs])
def test_unsupported_input_raises_value_error(text: str, match: str, encode) -> None:
    with pytest.raises(ValueError, match=match):
        encode(stl.parse(text), REGIONS)


def test_deep_formula_is_encoded_without_recursion() -> None:
    phi = stl.parse("!" * 99 + "in(A)")
    assert stl.depth(phi) == 100
    assert encode_sequences(phi, REGIONS).lengths.tolist() == [100]
    t = encode_trees(phi, REGIONS)
    assert len(t.levels) == 100 and t.height[0] == 99
    assert encode_graphs(phi, REGIONS).edge_index.shape == (2, 99)


def test_encoding_does_not_import_torch() -> None:
    code = "import sys, neural.encoding; sys.exit('torch' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def test_one_tree_takes_the_short_path_with_the_batch_paths_arrays() -> None:
    texts = [UNTIL, EXAMPLE, "F[0,3] in(0.25, 1e30, -3, 2)", "in(A)", "!(in(A) | G[2,5] !in(B))"]
    items = [(stl.parse(t), REGIONS) for t in texts] + [(s.formula, s.regions_dict) for s in _specs()]
    for config in (enc.DEFAULT_CONFIG, RAW):
        for phi, regions in items:
            short = enc._tree_single(phi, regions, config)
            general = enc._common_batch([(phi, regions)], False, config)
            assert len(short) == len(general) == 10
            for a, b in zip(short, general):
                assert a.dtype == b.dtype and a.shape == b.shape
                np.testing.assert_array_equal(a, b)
            assert short[2].base is short[1].base  # the integer arrays share one buffer, in slices
    t = encode_trees(stl.parse(UNTIL), REGIONS)
    assert t.root.tolist() == t.offsets.tolist() == [0] and t.sizes.tolist() == [t.features.shape[0]]
    t.root[0] = 5  # root and offsets are separate arrays, as from the batch path
    assert t.offsets[0] == 0
