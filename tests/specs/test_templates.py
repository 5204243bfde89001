"""Templates, variants, type keys, the paper's tables and the sampler (specs/templates.py)."""

from __future__ import annotations

import collections
import json
import random

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import stl
from specs import type_keys
from specs.paper_tables import (
    PAPER_MODELS, PAPER_ROW_BY_KEY, PAPER_TABLE_II, PAPER_TABLE_VI, PAPER_TABLE_VII, PAPER_TYPES, label_formula,
    paper_type,
)
from specs.sampler import (
    SamplerConfig, Specification, interval_pairs, sample_batch, sample_regions, sample_spec, specification,
)
from specs.templates import Variant, variant_by_id, variants
from specs.type_keys import count_classes, equivalence_counts, type_key
from stl.syntax import Always, And, Eventually, Formula, InRegion, Not, Or, Until

ALL = ("T1", "T2", "T3", "T4", "T'1", "T'2", "T'3")


# ---------------------------------------------------------------- variants ----


@pytest.mark.parametrize("template, n", [("T1", 24), ("T2", 24), ("T3", 3), ("T4", 3),
                                         ("T'1", 2), ("T'2", 8), ("T'3", 12)])
def test_variant_counts(template: str, n: int) -> None:
    vs = variants([template])
    assert len(vs) == n
    assert len({v.id for v in vs}) == n
    assert all(v.template == template for v in vs)


def test_default_variants_are_the_54_of_t1_to_t4_and_aliases_work() -> None:
    assert len(variants()) == 54
    assert variants(["Tp2"]) == variants(["T'2"])
    assert variants(["Tp2"])[0].template == "T'2" and variants(["T'2"])[0].template_alias == "Tp2"
    with pytest.raises(ValueError, match="unknown template"):
        variants(["T5"])


def test_ids_round_trip_and_look_as_documented() -> None:
    ids = [v.id for v in variants(ALL)]
    assert "T1/F,G,F/and,or" in ids and "T'1/G" in ids and "T'3/FG,F,G/or,and" in ids
    assert "T3/FG,FG,FG/or,or" in ids
    for v in variants(ALL):
        assert variant_by_id(v.id) == v


def test_op_pairs_follow_the_paper_rule() -> None:
    """'If the former is and, the latter is automatically or': never (and, and)."""
    pairs = {v.ops for v in variants(("T1", "T2", "T3", "T4", "T'3"))}
    assert pairs == {("and", "or"), ("or", "and"), ("or", "or")}


def test_instantiate_gives_the_canonical_text() -> None:
    v = variant_by_id("T1/F,G,F/and,or")
    phi = v.instantiate([(1, 2), (3, 4), (5, 6)])
    assert str(phi) == "((F[1,2] in(A)) & (G[3,4] in(B))) | (F[5,6] in(C))"
    w = variant_by_id("T4/FG,FG,FG/or,and")
    assert str(w.instantiate([1, 2, 8])) == (
        "(F[0,15] G[0,1] in(A)) | ((F[0,14] G[0,2] in(B)) & (F[0,8] G[0,8] in(C)))")
    p = variant_by_id("T'3/FG,G,F/or,or")
    assert str(p.instantiate([3, (0, 5), (2, 16)], names=["X", "Y", "Z"])) == (
        "((F[0,13] G[0,3] in(X)) | (G[0,5] in(Y))) | (F[2,16] in(Z))")
    with pytest.raises(ValueError, match="3 leaves"):
        v.instantiate([(1, 2)])
    with pytest.raises(ValueError, match="pair"):
        v.instantiate([(1, 2), 3, (5, 6)])


def test_all_variants_print_and_parse_back() -> None:
    rng = np.random.default_rng(5)
    for v in variants(ALL):
        spec = sample_spec(v, rng)
        assert stl.parse(str(spec.formula)) == spec.formula
        assert spec.text == str(spec.formula)


# ----------------------------------------------------------- type keys ----


def test_54_variants_map_onto_the_19_paper_types() -> None:
    keys = [type_keys.variant_key(v) for v in variants()]
    assert set(keys) == {t.key for t in PAPER_TYPES}
    assert len(PAPER_TYPES) == 19 and [t.row for t in PAPER_TYPES] == list(range(1, 20))
    assert len(PAPER_ROW_BY_KEY) == 19
    # Per row, by hand: an (F, G) multiset placed in the two shapes that give each type,
    # e.g. row 4 F&(F|G) is T2 (and,or) F,{F,G} (2) plus T1 (or,and) {F,G},F (2).
    counts = collections.Counter(PAPER_ROW_BY_KEY[k] for k in keys)
    assert [counts[r] for r in range(1, 20)] == [2, 2, 2, 4, 2, 2, 4, 6, 2, 4, 4, 2, 6, 2, 2, 2, 2, 2, 2]


@pytest.mark.parametrize("variant_id, row", [
    ("T2/F,F,F/and,or", 1), ("T1/F,F,F/or,and", 1), ("T1/F,F,F/and,or", 2), ("T2/F,F,F/or,and", 2),
    ("T1/F,F,F/or,or", 3), ("T2/F,F,F/or,or", 3), ("T1/G,F,F/or,and", 4), ("T1/F,F,G/or,and", 6),
    ("T2/F,F,G/or,and", 7), ("T2/G,F,F/or,or", 8), ("T1/F,G,G/and,or", 10), ("T2/G,F,G/and,or", 11),
    ("T2/F,G,G/or,and", 12), ("T1/G,G,F/or,or", 13), ("T2/G,G,G/and,or", 14), ("T1/G,G,G/or,or", 16),
    ("T3/FG,FG,FG/or,and", 17), ("T4/FG,FG,FG/and,or", 17), ("T3/FG,FG,FG/and,or", 18),
    ("T4/FG,FG,FG/or,or", 19),
])
def test_variants_land_in_the_paper_row(variant_id: str, row: int) -> None:
    assert paper_type(type_keys.variant_key(variant_by_id(variant_id))).row == row


def test_paper_examples_of_collectively_displayed_types() -> None:
    """The four formulas the paper names as one Table VII row (row 4)."""
    texts = ["(F[0,3] in(A)) & ((F[1,5] in(B)) | (G[2,9] in(C)))",
             "((G[0,3] in(A)) | (F[1,5] in(B))) & (F[2,9] in(C))",
             "(F[0,3] in(A)) & ((G[1,5] in(B)) | (F[2,9] in(C)))",
             "((F[0,3] in(A)) | (G[1,5] in(B))) & (F[2,9] in(C))"]
    assert {paper_type(stl.parse(t)).row for t in texts} == {4}


def test_paper_row_keys_by_hand() -> None:
    assert PAPER_TYPES[0].key == "&(F(in),|(F(in),F(in)))"
    assert PAPER_TYPES[5].label == "(F∨F)∧G" and PAPER_TYPES[5].key == "&(G(in),|(F(in),F(in)))"
    assert PAPER_TYPES[15].key == "|(G(in),G(in),G(in))"
    assert PAPER_TYPES[16].key == "&(FG(in),|(FG(in),FG(in)))"
    assert str(label_formula("F∨(F∧G)")) == "(F[0,1] in(A)) | ((F[0,1] in(A)) & (G[0,1] in(A)))"


def test_extra_templates_type_counts() -> None:
    assert len({type_keys.variant_key(v) for v in variants(["T'1"])}) == 2
    assert len({type_keys.variant_key(v) for v in variants(["T'2"])}) == 6  # the paper's 6
    assert len({type_keys.variant_key(v) for v in variants(["T'3"])}) == 11
    with pytest.raises(ValueError, match="not one of the paper's 19"):
        paper_type(type_keys.variant_key(variants(["T'1"])[0]))


def test_type_key_examples_and_distinctions() -> None:
    k = type_key(stl.parse("(F[0,2] in(A)) & ((G[1,5] in(B)) | (F[3,9] in(C)))"))
    assert k == "&(F(in),|(F(in),G(in)))"
    differ = ["F[0,1] in(A)", "G[0,1] in(A)", "F[0,8] G[0,8] in(A)", "!F[0,1] in(A)",
              "in(A) & in(B)", "in(A) | in(B)", "in(A) U[0,3] F[0,2] in(B)", "F[0,2] in(B) U[0,3] in(A)",
              "(in(A) & in(B)) | in(C)", "in(A) & (in(B) | in(C))", "x[0] > 1", "x[1] > 1", "x[0] < 1",
              "true", "false"]
    keys = [type_key(stl.parse(t)) for t in differ]
    assert len(set(keys)) == len(keys)
    same = ["in(A) & (in(B) & in(C))", "(in(C) & in(A)) & in(B)", "in(0, 1, 0, 1) & in(Q) & in(A)"]
    assert len({type_key(stl.parse(t)) for t in same}) == 1


# Random formulas over and/or/not/until with F/G/FG leaves, and AC-rewrites of them.
_leaf = st.builds(lambda k, a, d, n: (k, a, a + d, n), st.sampled_from(["F", "G", "FG"]),
                  st.integers(0, 5), st.integers(1, 5), st.sampled_from("ABCD"))
_tree = st.recursive(_leaf, lambda kids: st.one_of(
    st.tuples(st.sampled_from(["&", "|"]), kids, kids),
    st.tuples(st.just("!"), kids),
    st.tuples(st.just("U"), kids, kids)), max_leaves=8)


def _build(t: tuple, rename: dict[str, str] | None = None, shift: int = 0) -> Formula:
    if t[0] in ("F", "G", "FG"):
        kind, a, b, name = t
        r = InRegion((rename or {}).get(name, name))
        a, b = a + shift, b + 2 * shift
        if kind == "FG":
            return Eventually(a, b, Always(0, b - a, r))
        return Eventually(a, b, r) if kind == "F" else Always(a, b, r)
    if t[0] == "!":
        return Not(_build(t[1], rename, shift))
    left, right = _build(t[1], rename, shift), _build(t[2], rename, shift)
    if t[0] == "U":
        return Until(1 + shift, 4 + shift, left, right)
    return (And if t[0] == "&" else Or)(left, right)


def _ac_rewrite(phi: Formula, rnd: random.Random) -> Formula:
    """Random commutations and re-bracketings of &/| chains (semantics-preserving)."""
    if isinstance(phi, (And, Or)):
        op = type(phi)
        left, right = _ac_rewrite(phi.left, rnd), _ac_rewrite(phi.right, rnd)
        if rnd.random() < 0.5:
            left, right = right, left
        if isinstance(left, op) and rnd.random() < 0.5:  # (a o b) o c -> a o (b o c)
            return op(left.left, op(left.right, right))
        if isinstance(right, op) and rnd.random() < 0.5:  # a o (b o c) -> (a o b) o c
            return op(op(left, right.left), right.right)
        return op(left, right)
    if isinstance(phi, Not):
        return Not(_ac_rewrite(phi.arg, rnd))
    if isinstance(phi, Until):
        return Until(phi.a, phi.b, _ac_rewrite(phi.left, rnd), _ac_rewrite(phi.right, rnd))
    return phi


@settings(max_examples=150, deadline=None)
@given(_tree, st.randoms(use_true_random=False), st.permutations("ABCD"), st.integers(0, 3))
def test_type_key_invariant_under_ac_renaming_and_bounds(t: tuple, rnd: random.Random,
                                                          perm: list[str], shift: int) -> None:
    phi = _build(t)
    psi = _ac_rewrite(_build(t, dict(zip("ABCD", perm)), shift), rnd)
    assert type_key(psi) == type_key(phi)
    assert type_key(stl.parse(str(psi))) == type_key(phi)


@settings(max_examples=100, deadline=None)
@given(_tree)
def test_type_key_sees_a_changed_leaf_kind(t: tuple) -> None:
    """Turning every F leaf into G (and back) changes the key unless there is no F/G leaf."""
    def flip(u: tuple) -> tuple:
        if u[0] in ("F", "G"):
            return ("G" if u[0] == "F" else "F",) + u[1:]
        if u[0] == "FG":
            return u
        return (u[0],) + tuple(flip(c) for c in u[1:])

    def n_fg(u: tuple) -> int:
        return int(u[0] in ("F", "G")) if u[0] in ("F", "G", "FG") else sum(n_fg(c) for c in u[1:])

    def n_f(u: tuple) -> int:
        return int(u[0] == "F") if u[0] in ("F", "G", "FG") else sum(n_f(c) for c in u[1:])

    if n_fg(t) and 2 * n_f(t) != n_fg(t):  # counts of F leaves differ, so keys must too
        assert type_key(_build(flip(t))) != type_key(_build(t))


# --------------------------------------------------- equivalence counts ----


def test_equivalence_counts_of_the_paper_templates() -> None:
    c = equivalence_counts()
    assert c["literal"] == 54
    assert c["comm={} assoc={or} across"] == 45  # T1 (or,or) == T2 (or,or)
    assert c["comm={and,or} assoc={} per-template"] == 42
    assert c["comm={and,or} assoc={and,or} per-template"] == 38
    assert c["comm={and,or} assoc={} across"] == 21
    assert c["comm={and,or} assoc={and,or} across"] == 19
    assert len(c) == 33
    # 50 (the paper's number) arises only when 'and' alone commutes, per template ...
    fifty = [k for k, n in c.items() if n == 50]
    assert fifty and all(k.startswith("comm={and} ") and k.endswith("per-template") for k in fifty)
    # ... and no single equivalence gives the paper's 50 for T1-T4 and 6 for T'2 together.
    c2 = equivalence_counts(variants(["T'2"]))
    c3 = equivalence_counts(variants(["T'3"]))
    assert not [k for k in c if c[k] == 50 and c2[k] == 6]
    assert [k for k in c if c2[k] == 6 and c3[k] == 12] == [
        "comm={and,or} assoc={} per-template", "comm={and,or} assoc={and} per-template",
        "comm={and,or} assoc={} across", "comm={and,or} assoc={and} across"]


@pytest.mark.parametrize("templates", [("T1", "T2", "T3", "T4"), ("T'2",), ("T'3",), ALL])
def test_skeleton_counting_agrees_with_type_keys(templates: tuple[str, ...]) -> None:
    """Two implementations of 'up to commutativity and associativity' give the same classes."""
    vs = variants(templates)
    assert count_classes(vs, ("and", "or"), ("and", "or")) == len({type_keys.variant_key(v) for v in vs})
    assert count_classes(vs, (), ()) == len(vs)  # no equivalence: one class per variant


# ------------------------------------------------------- paper numbers ----


def test_paper_tables() -> None:
    assert set(PAPER_TABLE_VII) == set(PAPER_MODELS) == set(PAPER_TABLE_II)
    for cells in PAPER_TABLE_VII.values():
        assert len(cells) == 19
        assert all(0.0 <= c.success <= 1.0 for c in cells)
        assert all(c.robustness == -c.negative_robustness for c in cells)
    # spot checks against the paper: row 14 of LSTM, row 9 of Attention Tree LSTM
    assert PAPER_TABLE_VII["seq"][13].negative_robustness == 0.397373
    assert PAPER_TABLE_VII["seq"][13].robustness == -0.397373
    assert PAPER_TABLE_VII["tree_attn"][8].success == 0.56
    assert PAPER_TABLE_VII["gnn"][15].success == 0.882353
    assert PAPER_TABLE_II["tree_attn"] == (0.52, 0.93) and PAPER_TABLE_II["seq"] == (0.23, 0.62)
    assert PAPER_TABLE_VI["tree_attn"]["T'1"] == (-0.35, 0.32)
    # Row 2 ((F&F)|F) is easy: every model reaches success >= 0.995 there.
    assert all(PAPER_TABLE_VII[m][1].success >= 0.995 for m in PAPER_MODELS)


# ------------------------------------------------------------- sampler ----


def _leaves(phi: Formula, T: int = 16) -> list[tuple]:
    """("FG", tau) for F[0,T-tau] G[0,tau] in(R) (checking that shape), (kind, a, b) for F/G."""
    out: list[tuple] = []
    stack = [phi]
    while stack:
        node = stack.pop()
        if isinstance(node, Eventually) and isinstance(node.arg, Always):
            assert node.a == 0 and node.arg.a == 0 and node.b + node.arg.b == T
            assert isinstance(node.arg.arg, InRegion)
            out.append(("FG", node.arg.b))
        elif isinstance(node, (Eventually, Always)):
            assert isinstance(node.arg, InRegion)
            out.append(("F" if isinstance(node, Eventually) else "G", node.a, node.b))
        else:
            stack.extend(reversed(node.children))
    return out


def _check_spec(spec: Specification, cfg: SamplerConfig = SamplerConfig()) -> None:
    T = cfg.horizon
    assert spec.formula.horizon <= T
    v = variant_by_id(spec.variant)
    assert spec.template == v.template and spec.type == type_keys.variant_key(v) == type_key(spec.formula)
    assert [n for n, _ in spec.regions] == list(v.region_names) == stl.region_names(spec.formula)
    lo, hi = cfg.workspace
    boxes = [b for _, b in spec.regions]
    for x0, x1, y0, y1 in boxes:
        assert x1 - x0 == pytest.approx(cfg.side) and y1 - y0 == pytest.approx(cfg.side)
        assert lo <= x0 and x1 <= hi and lo <= y0 and y1 <= hi
    for i in range(len(boxes)):
        for j in range(i + 1, len(boxes)):
            a, b = boxes[i], boxes[j]
            overlap_x = min(a[1], b[1]) - max(a[0], b[0])
            overlap_y = min(a[3], b[3]) - max(a[2], b[2])
            assert overlap_x <= 0 or overlap_y <= 0, (a, b)
    leaves = _leaves(spec.formula, T)
    assert tuple(leaf[0] for leaf in leaves) == v.leaves
    for leaf in leaves:
        if leaf[0] == "FG":
            assert cfg.fg_tau_min <= leaf[1] <= cfg.fg_tau_hi
        else:
            assert 0 <= leaf[1] < leaf[2] <= T


def test_sampler_constraints_over_many_draws() -> None:
    rng = np.random.default_rng(123)
    pair_counts: collections.Counter = collections.Counter()
    fg_taus: collections.Counter = collections.Counter()
    for _ in range(120):
        for spec in sample_batch(variants(ALL), rng):
            _check_spec(spec)
            for leaf in _leaves(spec.formula):
                if leaf[0] == "FG":
                    fg_taus[leaf[1]] += 1
                else:
                    pair_counts[leaf[1:]] += 1
    pairs = {tuple(p) for p in interval_pairs(16)}
    assert len(pairs) == 136 and set(pair_counts) == pairs  # every valid pair occurs, nothing else
    expected = sum(pair_counts.values()) / 136
    assert min(pair_counts.values()) > 0.5 * expected and max(pair_counts.values()) < 1.6 * expected
    assert set(fg_taus) == set(range(1, 9))


def test_regions_are_uniform_enough() -> None:
    rng = np.random.default_rng(0)
    corners = np.array([[b[0] for _, b in sample_regions("ABC", rng)] for _ in range(2000)])
    assert corners.min() >= 0 and corners.max() <= 3.5
    assert 1.4 < corners.mean() < 2.1  # all of [0, 3.5] is used, not a corner of it


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_sampler_constraints_for_any_seed(seed: int) -> None:
    for spec in sample_batch(None, seed):
        _check_spec(spec)


def test_other_horizon() -> None:
    cfg = SamplerConfig(horizon=10)
    assert cfg.fg_tau_hi == 5
    rng = np.random.default_rng(9)
    for _ in range(20):
        for spec in sample_batch(variants(ALL), rng, cfg):
            _check_spec(spec, cfg)
            assert spec.formula.horizon <= 10


def test_determinism() -> None:
    a = sample_batch(None, 7)
    b = sample_batch(None, np.random.default_rng(7))
    c = sample_batch(None, 8)
    assert a == b
    assert a != c
    assert sample_spec("T1/F,G,F/and,or", 3) == sample_spec(variant_by_id("T1/F,G,F/and,or"), 3)
    assert len(a) == 54 and [s.variant for s in a] == [v.id for v in variants()]


def test_no_global_random_state() -> None:
    with pytest.raises(ValueError, match="Generator or an integer seed"):
        sample_batch(None, None)  # type: ignore[arg-type]
    np.random.seed(0)
    x = sample_batch(None, 1)
    np.random.seed(1)
    assert sample_batch(None, 1) == x


def test_impossible_regions_give_a_clear_error() -> None:
    cfg = SamplerConfig(side=2.6, max_tries=200)
    with pytest.raises(RuntimeError, match="could not place 2 non-overlapping"):
        sample_regions("AB", 0, cfg)
    with pytest.raises(ValueError, match="does not fit"):
        SamplerConfig(side=6.0)


def test_specification_record_round_trip() -> None:
    spec = sample_spec("T'3/FG,F,G/or,and", 11)
    rec = spec.to_record()
    assert set(rec) == {"formula", "regions", "template", "variant", "type"}
    back = specification(rec["formula"], json.loads(rec["regions"]), rec["template"], rec["variant"])
    assert back.formula == spec.formula and back.regions_dict == spec.regions_dict
    assert back.type == spec.type and back.variant == spec.variant
    assert hash(spec) == hash(sample_spec("T'3/FG,F,G/or,and", 11))
    with pytest.raises(ValueError, match="lacks"):
        specification("F[0,1] in(Z)", {"A": [0, 1, 0, 1]})


def test_variant_validation() -> None:
    with pytest.raises(ValueError, match="needs 3 leaves"):
        Variant("T1", ("F", "G"), ("and", "or"))
    with pytest.raises(ValueError, match="operators"):
        Variant("T'2", ("F", "G"), ("xor",))


def test_figure_fg_window_equals_the_uncut_formula_on_a_last_value_padded_signal():
    """Figure 3's F[0,T] G[0,tau], written within the horizon, has the robustness of the
    longer formula on the trajectory padded with its last state (stlcg's reading)."""
    from stl.exact import ExactNumpy
    from stl.semantics import evaluate_tree

    rng = np.random.default_rng(3)
    regions = {"A": (0.0, 1.0, 0.0, 1.0)}
    for tau in (1, 4, 8):
        short = Variant("T'1", ("FG",), ()).instantiate([tau], horizon=16, fg_window="figure")
        assert short.horizon == 16
        long = Eventually(0, 16, Always(0, tau, InRegion("A")))
        for _ in range(50):
            x = rng.uniform(-0.5, 1.5, size=(17, 3))
            padded = np.concatenate([x, np.repeat(x[-1:], tau, 0)])
            want = evaluate_tree(long, padded[None], ExactNumpy(), regions)[0, 0]
            assert stl.robustness(short, x, regions) == pytest.approx(want, abs=1e-12)
    with pytest.raises(ValueError, match="fg_window"):
        SamplerConfig(fg_window="stlcg")
