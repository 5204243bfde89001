"""Hostile formula text: huge intervals, NaN / inf / overflowing numbers, unknown names, deep nesting.

Every input either parses to exactly the formula the text says (checked against values
computed here from the drawn numbers, not by the parser) or raises ``stl.ParseError``;
evaluation of a parsed formula whose region is unknown raises a ValueError naming it.
Deeper cases (random text, token soup, 10,000-level strings) live in test_parser.py.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import stl
from stl.parser import MAX_BOUND
from stl.syntax import Always, Compare, Eventually, InBox, InRegion, Until

#: Spellings of numbers a user might type, finite or not.
NUMBER_TEXT = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.floats(allow_nan=False, allow_infinity=False).map(lambda v: f"{v:.17e}"),
    st.sampled_from(["nan", "NaN", "inf", "-inf", "Infinity", "1e999", "-1e999", "1e308", "-0.0", "+0",
                     "1e-400", "4.9e-324", "1.7976931348623157e308", "1.8e308", ".5", "5.", "1e+0"]),
    st.integers(-10**30, 10**30).map(str),
)

NAME = st.from_regex(r"[A-Za-z_][A-Za-z0-9_]{0,20}", fullmatch=True)


def _value(text: str) -> float | None:
    """What the text means as a number (a reference independent of the tokenizer), None if not finite."""
    v = float(text)
    return v if math.isfinite(v) else None


@settings(max_examples=60, deadline=None)
@given(a=st.integers(0, 10**30), width=st.integers(0, 10**30), op=st.sampled_from(["F", "G", "U"]))
def test_huge_intervals_parse_exactly_or_name_the_limit(a: int, width: int, op: str) -> None:
    b = a + width
    text = f"in(A) U[{a},{b}] in(B)" if op == "U" else f"{op}[{a},{b}] in(A)"
    if b > MAX_BOUND:
        with pytest.raises(stl.ParseError, match="exceeds the limit"):
            stl.parse(text)
        return
    phi = stl.parse(text)
    cls = {"F": Eventually, "G": Always, "U": Until}[op]
    assert isinstance(phi, cls) and (phi.a, phi.b) == (a, b) and phi.horizon == b


@settings(max_examples=30, deadline=None)
@given(a=st.integers(0, MAX_BOUND), b=st.integers(0, MAX_BOUND))
def test_huge_intervals_evaluate_on_a_short_trace_as_the_contract_says(a: int, b: int) -> None:
    """Windows past T are cut at T; an empty window gives -inf for F, +inf for G."""
    lo, hi = min(a, b), max(a, b)
    states = np.arange(3 * 17, dtype=float).reshape(17, 3)
    x0 = states[:, 0]
    window = x0[lo:hi + 1]
    f = stl.robustness(stl.parse(f"F[{lo},{hi}] x[0] > 0"), states)
    g = stl.robustness(stl.parse(f"G[{lo},{hi}] x[0] > 0"), states)
    assert f == (window.max() if window.size else -math.inf)
    assert g == (window.min() if window.size else math.inf)


@settings(max_examples=60, deadline=None)
@given(num=NUMBER_TEXT, index=st.integers(0, 5), op=st.sampled_from([">", ">=", "<", "<="]))
def test_comparison_constants_are_exact_or_refused(num: str, index: int, op: str) -> None:
    text = f"x[{index}] {op} {num}"
    want = _value(num)
    if want is None:
        with pytest.raises(stl.ParseError):
            stl.parse(text)
        return
    assert stl.parse(text) == Compare(index, op, want)


@settings(max_examples=60, deadline=None)
@given(nums=st.lists(NUMBER_TEXT, min_size=4, max_size=4))
def test_literal_boxes_are_exact_or_refused(nums: list[str]) -> None:
    text = f"F[0,3] in({', '.join(nums)})"
    vals = [_value(n) for n in nums]
    if None in vals or vals[0] > vals[1] or vals[2] > vals[3]:
        with pytest.raises(stl.ParseError) as info:
            stl.parse(text)
        assert 0 <= info.value.position <= len(text)
        return
    phi = stl.parse(text)
    assert phi == Eventually(0, 3, InBox(*vals))
    assert stl.parse(str(phi)) == phi


@settings(max_examples=40, deadline=None)
@given(name=NAME, known=st.lists(NAME, max_size=4))
def test_unknown_region_names_are_named_never_a_key_error(name: str, known: list[str]) -> None:
    phi = stl.parse(f"F[0,2] in({name}) | G[1,2] in({name})")
    assert phi.left == Eventually(0, 2, InRegion(name))
    regions = {k: (0.0, 1.0, 0.0, 1.0) for k in known}
    states = np.zeros((5, 3))
    if name in regions:
        assert stl.robustness(phi, states, regions) == 0.0
        return
    with pytest.raises(ValueError, match=f"unknown region '{name}'") as info:
        stl.robustness(phi, states, regions)
    assert not isinstance(info.value, KeyError)


@pytest.mark.parametrize("unit", ["G[2,3] ", "F[0,1] (", "in(A) U[0,1] ("])  # test_parser.py has the others
def test_ten_thousand_levels_fail_fast_with_a_parse_error(unit: str) -> None:
    closing = ")" * 10_000 if unit.endswith("(") else ""
    text = unit * 10_000 + "in(A)" + closing
    start = time.perf_counter()
    with pytest.raises(stl.ParseError, match="deep|nested|levels") as info:
        stl.parse(text)
    assert time.perf_counter() - start < 10.0  # linear in the text (~0.3 s here); a hang would be far slower
    assert 0 <= info.value.position <= len(text) and "\n" not in str(info.value)
