"""Parser and printer: grammar, round trips, error positions, deep input; stl.robustness's errors.

The references are the contract's grammar (hand-built ASTs) and an independent
printer, :func:`strategies.alt_text`, that writes the same formula with redundant brackets,
random whitespace, other spellings of numbers and ``->`` for ``!a | b``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import example, given, settings
from hypothesis import strategies as st
from strategies import REGION_NAMES, T, alt_text, formulas, random_formula, random_regions, random_trajectories

import stl
from stl import smooth_torch
from stl.syntax import Always, And, Compare, Eventually, FalseF, Formula, InBox, InRegion, Not, Or, TrueF, Until

A, B, C = InRegion("A"), InRegion("B"), InRegion("C")


# --------------------------------------------------------------- round trip ----


def test_round_trip_random_formulas():
    rng = np.random.default_rng(0)
    for _ in range(400):
        phi = random_formula(rng, depth=5, max_bound=30)
        text = str(phi)
        back = stl.parse(text)
        assert back == phi and hash(back) == hash(phi), text
        assert str(back) == text  # printing is idempotent
        assert stl.parse(alt_text(phi, rng)) == phi, alt_text(phi, rng)


@settings(max_examples=200, deadline=None)
@given(phi=formulas(max_leaves=10), seed=st.integers(0, 2**32 - 1))
def test_round_trip_hypothesis(phi, seed):
    text = str(phi)
    assert stl.parse(text) == phi
    assert str(stl.parse(text)) == text
    alt = alt_text(phi, np.random.default_rng(seed))
    assert stl.parse(alt) == phi, alt


@settings(max_examples=100, deadline=None)
@given(v=st.floats(allow_nan=False, allow_infinity=False), i=st.integers(0, 10**9))
def test_round_trip_any_finite_constant(v, i):
    for op in (">", ">=", "<", "<="):
        phi = Compare(i, op, v)
        assert stl.parse(str(phi)) == phi
    box = InBox(-abs(v), abs(v), v, v)
    assert stl.parse(str(box)) == box


# -------------------------------------------------------- grammar and precedence ----

x0 = Compare(0, ">", 1.0)
x1 = Compare(1, "<", 2.0)
x2 = Compare(2, ">=", 3.0)

GRAMMAR = [
    ("in(A) | in(B) & in(C)", Or(A, And(B, C))),
    ("in(A) & in(B) | in(C)", Or(And(A, B), C)),
    ("in(A) & in(B) & in(C)", And(And(A, B), C)),
    ("in(A) | in(B) | in(C)", Or(Or(A, B), C)),
    ("in(A) | (in(B) | in(C))", Or(A, Or(B, C))),
    ("!in(C) U[0,12] in(A)", Until(0, 12, Not(C), A)),
    ("F[0,1] in(A) U[0,2] in(B)", Until(0, 2, Eventually(0, 1, A), B)),
    ("in(A) U[0,2] G[1,3] in(B)", Until(0, 2, A, Always(1, 3, B))),
    ("in(A) U[0,2] in(B) & in(C)", And(Until(0, 2, A, B), C)),
    ("in(A) & in(B) U[0,2] in(C)", And(A, Until(0, 2, B, C))),
    ("in(A) -> in(B)", Or(Not(A), B)),
    ("in(A) & in(B) -> in(C) | in(A)", Or(Not(And(A, B)), Or(C, A))),
    ("(in(A) -> in(B)) -> in(C)", Or(Not(Or(Not(A), B)), C)),
    ("!in(A) & in(B)", And(Not(A), B)),
    ("!(in(A) & in(B))", Not(And(A, B))),
    ("!!in(A)", Not(Not(A))),
    ("F[0,5] G[3,8] !in(A)", Eventually(0, 5, Always(3, 8, Not(A)))),
    ("G[0,3] in(A) & in(B)", And(Always(0, 3, A), B)),
    ("x[0] > 1 & x[1] < 2", And(x0, x1)),
    ("x[0] > 1 U[1,2] x[2] >= 3", Until(1, 2, x0, x2)),
    ("x[2] <= 1.57", Compare(2, "<=", 1.57)),
    ("x[0]>1.0|x[1]<2", Or(x0, x1)),
    ("x[0] > -1.5e-3", Compare(0, ">", -0.0015)),
    ("x[0] > -1->x[1] < 2", Or(Not(Compare(0, ">", -1.0)), x1)),
    ("true & !false", And(TrueF(), Not(FalseF()))),
    ("in(true)", InRegion("true")),
    ("  F [ 0 , 5 ]in( A )\n\t", Eventually(0, 5, A)),
    ("(F[0,5] in(A)) & (G[3,8] in(B)) | F[7,8] in(C)",
     Or(And(Eventually(0, 5, A), Always(3, 8, B)), Eventually(7, 8, C))),
    ("F[0,10] G[0,6] in(0.5, 2.0, 3.0, 4.5)", Eventually(0, 10, Always(0, 6, InBox(0.5, 2.0, 3.0, 4.5)))),
    ("F[0,5] in(A) & G[3,8] in(B)", And(Eventually(0, 5, A), Always(3, 8, B))),
    ("(((in(A))))", A),
]


@pytest.mark.parametrize("text,expected", GRAMMAR, ids=[g[0] for g in GRAMMAR])
def test_grammar(text, expected):
    phi = stl.parse(text)
    assert phi == expected
    assert stl.parse(str(phi)) == expected


def test_horizon():
    assert stl.parse("F[0,5] in(A) & G[3,8] in(B)").horizon == 8
    assert stl.parse("F[0,10] G[0,6] in(A)").horizon == 16
    assert stl.parse("in(A) U[2,5] F[1,3] in(B)").horizon == 8
    assert stl.parse("x[0] > 1").horizon == 0


# ---------------------------------------------------------------- bad input ----

BAD = [
    ("", 0), ("   ", 3), ("F[0,5 in(A)", 6), ("(in(A)", 6), ("in(A))", 5), ("((in(A))", 8),
    ("F[5,3] in(A)", 1), ("F[-1,3] in(A)", 2), ("F[0,-1] in(A)", 4), ("F[+1,3] in(A)", 2),
    ("F[0,1e3] in(A)", 4), ("F[0,99999999999] in(A)", 4), ("F[1 2] in(A)", 4),
    ("x[0] > nan", 7), ("x[0] > inf", 7), ("x[0] > 1e999", 7), ("x[0] > -1e999", 7),
    ("in(0,1,0,1e400)", 9), ("in(A) $ in(B)", 6), ("#", 0), ("x[0] = 1", 5), ("in(A) in(B)", 6),
    ("x[1.5] > 0", 2), ("x[-1] > 0", 2), ("x[0] >", 6), ("x[0] 1", 5), ("in(1,2,3)", 8),
    ("in(2,1,0,1)", 3), ("in()", 3), ("in(A", 4), ("a U[0,1] b", 0), ("garbage", 0),
    ("in(A) U[0,1] in(B) U[0,1] in(C)", 19), ("F in(A)", 2), ("F[0,5]", 6), ("!", 1),
    ("in(A) ->", 8), ("in(A) -> in(B) -> in(C)", 15), ("G[1,2]] in(A)", 6), ("true false", 5),
    ("&", 0), ("in(A) | | in(B)", 8), ("in(A) U in(B)", 8), ("[0,1]", 0), ("x[0]>0.5.5", 8),
    ("in(A) & (in(B) | in(C)", 22), ("F[0,5] in(A))", 12), (")", 0),
]


@pytest.mark.parametrize("text,position", BAD, ids=[b[0] or "<empty>" for b in BAD])
def test_bad_input_raises_parse_error_at_position(text, position):
    with pytest.raises(stl.ParseError) as info:
        stl.parse(text)
    err = info.value
    assert isinstance(err, ValueError)
    assert err.position == position
    assert 0 <= err.position <= len(text)
    assert str(err).startswith(f"position {position}:")


def test_parse_error_names_what_was_expected():
    with pytest.raises(stl.ParseError, match=r"expected '\]' closing an interval, found 'in'"):
        stl.parse("F[0,5 in(A)")
    with pytest.raises(stl.ParseError, match="end of input"):
        stl.parse("in(A) &")
    with pytest.raises(stl.ParseError, match="not finite"):
        stl.parse("x[0] > 1e999")


def test_non_text_raises_parse_error():
    for bad in (None, 3, b"in(A)", ["in(A)"]):
        with pytest.raises(stl.ParseError):
            stl.parse(bad)  # type: ignore[arg-type]


def test_huge_integer_token_raises_parse_error():
    # more than 4300 digits: Python's int() refuses such text with a plain ValueError
    for text in ("F[0," + "1" * 5000 + "] in(A)", "x[" + "9" * 5000 + "] > 0"):
        with pytest.raises(stl.ParseError) as info:
            stl.parse(text)
        assert info.value.position in (2, 4) and len(str(info.value)) < 200


TOKENS = ["F", "G", "U", "!", "&", "|", "->", "(", ")", "[", "]", ",", "in", "x", "true", "false",
          "A", "B", "0", "1", "12", "-1", "1.5", "1e999", "nan", ">", ">=", "<", "<=", " ", "="]


def _check_parse_or_parse_error(text: str) -> None:
    try:
        phi = stl.parse(text)
    except stl.ParseError as err:
        assert 0 <= err.position <= len(text)
        return
    assert stl.parse(str(phi)) == phi  # whatever parses prints back


@settings(max_examples=400, deadline=None)
@given(text=st.text())
@example(text="x[٣] > 1")  # a non-ASCII decimal digit
@example(text="F[0,1]" * 200 + "in(A)")
def test_fuzz_any_text_parses_or_raises_parse_error(text):
    _check_parse_or_parse_error(text)


@settings(max_examples=400, deadline=None)
@given(parts=st.lists(st.sampled_from(TOKENS), max_size=30))
def test_fuzz_token_soup_parses_or_raises_parse_error(parts):
    _check_parse_or_parse_error(" ".join(parts))
    _check_parse_or_parse_error("".join(parts))


# --------------------------------------------------------------- deep input ----


@pytest.mark.parametrize(
    "text",
    [
        "!" * 10_000 + "in(A)",
        "(" * 10_000 + "in(A)" + ")" * 10_000,
        "(" * 10_000,
        "F[0,1] " * 10_000 + "in(A)",
        "!(" * 5_000 + "in(A)" + ")" * 5_000,
        "in(A) & " * 10_000 + "in(A)",
        ("!" * 100 + "(") * 100 + "in(A)" + ")" * 100,
        "!" * stl.MAX_DEPTH + "in(A)",  # one level too deep
    ],
    ids=["not", "brackets", "open-brackets", "F", "not-brackets", "and-chain", "mixed", "max-depth+1"],
)
def test_deep_input_raises_parse_error_not_recursion_error(text):
    with pytest.raises(stl.ParseError) as info:
        stl.parse(text)
    assert 0 <= info.value.position <= len(text)


def _at_depth(depth: int) -> str:
    """Text of a formula exactly ``depth`` levels deep, cycling through every operator."""
    text = "x[1] < 2"
    for level in range(depth - 1):
        text = [
            lambda s: f"!({s})",
            lambda s: f"F[0,2] ({s})",
            lambda s: f"in(A) & ({s})",
            lambda s: f"G[1,3] ({s})",
            lambda s: f"({s}) | x[0] > 1",
            lambda s: f"in(B) U[0,4] ({s})",
        ][level % 6](text)
    return text


def test_formula_at_max_depth_parses_evaluates_prints_and_hashes():
    text = _at_depth(stl.MAX_DEPTH)
    phi = stl.parse(text)
    assert stl.depth(phi) == stl.MAX_DEPTH
    again = stl.parse(str(phi))
    assert again == phi and hash(again) == hash(phi) and str(again) == str(phi)
    assert len({phi, again}) == 1
    rng = np.random.default_rng(1)
    regions = random_regions(rng)
    X = random_trajectories(rng, 2, T)
    exact = stl.robustness(phi, X, regions)
    assert exact.shape == (2,) and not np.isnan(exact).any()
    np.testing.assert_array_equal(stl.robustness_batch([phi, phi], X, regions), exact)
    xt = torch.tensor(X, requires_grad=True)
    smooth = smooth_torch.robustness(phi, xt, regions, 10.0)
    (g,) = torch.autograd.grad(smooth.sum(), xt)
    assert torch.isfinite(smooth).all() and torch.isfinite(g).all()
    batch = smooth_torch.robustness_batch([phi, phi], xt, regions, beta=10.0)
    assert torch.isfinite(batch).all()
    with pytest.raises(stl.ParseError):
        stl.parse(_at_depth(stl.MAX_DEPTH + 1))


def test_programmatic_formula_beyond_max_depth_is_a_value_error():
    phi: Formula = A
    for _ in range(3 * stl.MAX_DEPTH):
        phi = Not(phi)
    x = np.zeros((T + 1, 3))
    with pytest.raises(ValueError, match="deep"):
        stl.robustness(phi, x, {"A": (0, 1, 0, 1)})
    with pytest.raises(ValueError, match="deep"):
        smooth_torch.robustness(phi, torch.zeros(T + 1, 3), {"A": (0, 1, 0, 1)}, 10.0)
    with pytest.raises(ValueError, match="deep"):
        stl.robustness_batch([phi], x[None], {"A": (0, 1, 0, 1)})


# -------------------------------------------------- stl.robustness's errors ----

REGIONS = {name: (0.0, 1.5, 0.0, 1.5) for name in REGION_NAMES}
STATES = np.zeros((T + 1, 3))


def _value_error(match: str, phi, states, regions=REGIONS, **kw) -> None:
    with pytest.raises(ValueError, match=match) as info:
        stl.robustness(phi if isinstance(phi, Formula) else stl.parse(phi), states, regions, **kw)
    assert not isinstance(info.value, (IndexError, KeyError))


def test_unknown_region_names_it():
    _value_error("'D'", "F[0,5] in(D)", STATES)
    _value_error("unknown region 'A'", "in(A)", STATES, regions=None)
    _value_error("unknown region 'Zed'", "in(A) | in(Zed)", STATES)


def test_bad_regions_map():
    _value_error("region 'A'", "in(A)", STATES, regions={"A": (1.0, 0.0, 0.0, 1.0)})
    _value_error("region 'A'", "in(A)", STATES, regions={"A": (0.0, 1.0, 0.0)})
    _value_error("region 'A'", "in(A)", STATES, regions={"A": (0.0, 1.0, 0.0, math.nan)})
    _value_error("region 'A'", "in(A)", STATES, regions={"A": "abcd"})
    _value_error("regions", "in(A)", STATES, regions=[("A", (0, 1, 0, 1))])


def test_state_index_beyond_width():
    _value_error("component 3", "x[3] > 0", STATES)
    _value_error("component 7", "F[0,2] x[7] > 0", np.zeros((2, T + 1, 3)))
    _value_error("component 1", "in(A)", np.zeros((T + 1, 1)))


@pytest.mark.parametrize(
    "states",
    [np.zeros(T + 1), np.zeros((1, 1, T + 1, 3)), np.zeros((0, 3)), np.zeros((2, 0, 3)), np.float64(1.0),
     [[0.0, 0.0, 0.0], [1.0, 1.0]], "abc", [["a", "b", "c"]], None],
    ids=["1d", "4d", "no-steps", "batch-no-steps", "scalar", "ragged", "text", "text-rows", "none"],
)
def test_states_of_the_wrong_shape(states):
    _value_error("states", "F[0,2] x[0] > 0", states)


def test_nan_and_inf_states():
    for bad in (math.nan, math.inf, -math.inf):
        s = STATES.copy()
        s[5, 1] = bad
        _value_error("NaN" if math.isnan(bad) else "infinite", "F[0,2] x[0] > 0", s)
        _value_error("NaN" if math.isnan(bad) else "infinite", "x[0] > 0", s[None].repeat(2, axis=0))


@pytest.mark.parametrize("t", [-1, T + 1, 100, 1.5, True, "0", None, np.float64(0.0)])
def test_bad_t(t):
    _value_error("t must be", "F[0,2] x[0] > 0", STATES, t=t)


def test_good_t_and_not_a_formula():
    phi = stl.parse("x[0] > 0.5")
    s = STATES.copy()
    s[:, 0] = np.arange(T + 1)
    assert stl.robustness(phi, s, t=np.int64(3)) == 2.5
    assert stl.robustness(phi, s, t=T) == T - 0.5
    with pytest.raises(ValueError, match="Formula"):
        stl.robustness("x[0] > 0.5", s)  # type: ignore[arg-type]


def test_zero_width_states():
    """Even a formula that reads no state needs a (T+1, n >= 1) array, not an IndexError."""
    for text in ("true", "false", "F[0,2] true"):
        _value_error("columns", text, np.zeros((T + 1, 0)))
        _value_error("columns", text, np.zeros((2, T + 1, 0)))


def test_robustness_batch_bad_t_and_shapes():
    phi = [stl.parse("x[0] > 0")]
    for t in (1.5, -1, T + 1, True, None):
        with pytest.raises(ValueError, match="t must be"):
            stl.robustness_batch(phi, np.zeros((1, T + 1, 1)), t=t)
    with pytest.raises(ValueError, match="shape"):
        stl.robustness_batch(phi, np.zeros((2, T + 1, 1)))
    with pytest.raises(ValueError, match="shape"):
        stl.robustness_batch(phi, np.zeros((T + 1, 1)))
    with pytest.raises(ValueError, match="NaN"):
        stl.robustness_batch(phi, np.full((1, T + 1, 1), np.nan))
    with pytest.raises(ValueError, match="'Q'"):
        stl.robustness_batch([stl.parse("in(Q)")], np.zeros((1, T + 1, 2)), REGIONS)


# ------------------------------------------------------------------ boxes ----


@pytest.mark.parametrize("box", [(0.0, 1.0, 0.0, 1.0), [0, 1, 0, 1], np.array([0.0, 1.0, 0.0, 1.0]),
                                 (np.float32(0), 1.0, 0, 1), (1e308, 1e308, -1e308, 1e308)])
def test_check_box_accepts_numbers_and_returns_float_tuples(box):
    from stl.syntax import check_box

    out = check_box(box, "box")
    assert type(out) is tuple and all(type(v) is float for v in out)
    assert out == tuple(float(v) for v in box)
    assert check_box(out, "box") == out  # an already checked box passes again unchanged


@pytest.mark.parametrize("box, message", [
    ((1.0, 0.0, 0.0, 1.0), "is empty"), ((0.0, 1.0, 2.0, 1.0), "is empty"),
    ((0.0, math.inf, 0.0, 1.0), "non-finite"), ((math.nan, 1.0, 0.0, 1.0), "non-finite"),
    ((-math.inf, math.inf, 0.0, 1.0), "non-finite"), ((0.0, 1.0, 0.0), "got 3"),
    ((0.0, 1.0, 0.0, True), "four numbers"), ("0.0,1.0", "four numbers"),
])
def test_check_box_refuses_bad_boxes_of_every_kind(box, message):
    from stl.syntax import check_box

    with pytest.raises(ValueError, match=message):
        check_box(box, "box")
