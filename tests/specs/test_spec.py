"""specs.Spec: one value for a formula, its regions and an optional start."""

from __future__ import annotations

import dataclasses
import json

import pytest

import stl
from specs import Spec, spec_list, starts_of
from specs.sampler import Specification, sample_spec
from specs.templates import variants

REGIONS = {"B": (3.0, 4.0, 3.0, 4.0), "A": (0.0, 1.0, 0.0, 1.0)}


def test_spec_is_frozen_and_hashable_with_regions_in_their_order() -> None:
    spec = Spec("F[0,5] in(A) & G[0,3] !in(B)", REGIONS)
    assert spec.formula == stl.parse("F[0,5] in(A) & G[0,3] !in(B)")
    assert spec.regions == (("B", (3.0, 4.0, 3.0, 4.0)), ("A", (0.0, 1.0, 0.0, 1.0)))
    assert list(spec.regions_dict) == ["B", "A"] and spec.x0 is None
    with pytest.raises(dataclasses.FrozenInstanceError):
        spec.x0 = (0.0, 0.0, 0.0)  # type: ignore[misc]
    again = Spec(stl.parse("F[0,5] in(A) & G[0,3] !in(B)"), tuple(REGIONS.items()))
    assert again == spec and hash(again) == hash(spec) and len({spec, again}) == 1


def test_a_start_is_kept_as_floats_and_starts_a_problem() -> None:
    from control.problem import ControlProblem

    spec = Spec("F[0,5] in(A)", REGIONS, x0=[1, 2.5, 0])
    assert spec.x0 == (1.0, 2.5, 0.0) and all(type(v) is float for v in spec.x0)
    assert spec.started(ControlProblem()).system.x0 == (1.0, 2.5, 0.0)
    assert Spec("F[0,5] in(A)", REGIONS).started(ControlProblem()) == ControlProblem()


def test_a_dataset_row_round_trips() -> None:
    drawn = sample_spec(variants()[7], 3)
    assert isinstance(drawn, Spec) and isinstance(drawn, Specification)
    row = drawn.to_record()
    back = Spec.from_row(row["formula"], row["regions"])
    assert back == Spec(drawn.formula, drawn.regions)
    assert json.dumps({k: list(v) for k, v in back.regions}) == row["regions"]
    assert Spec.from_row(row["formula"], json.loads(row["regions"]), x0=[0, 0, 0]).x0 == (0.0, 0.0, 0.0)


@pytest.mark.parametrize("formula, regions, x0, match", [
    ("F[0,5] in(Z)", REGIONS, None, "unknown region 'Z'"),
    ("F[0,5] in(A)", {"A": (1.0, 0.0, 0.0, 1.0)}, None, "region 'A'"),
    ("F[0,5] in(A)", [("A",)], None, "regions must be"),
    ("F[0,5] in(A)", REGIONS, "1, 2, 3", "x0 must be"),
    ("F[0,5] in(A)", REGIONS, [1.0, float("nan"), 0.0], "x0 must be"),
    ("F[0,5] in(A)", REGIONS, [], "x0 must be"),
    ("F[0,5] in(A)", REGIONS, [True, 0.0, 0.0], "x0 must be"),
    (3.0, REGIONS, None, "formula must be"),
])
def test_bad_input_is_refused_naming_the_problem(formula, regions, x0, match) -> None:
    with pytest.raises(ValueError, match=match):
        Spec(formula, regions, x0=x0)


def test_from_row_refuses_regions_that_are_not_json_text_or_a_mapping() -> None:
    with pytest.raises(ValueError, match="regions must be a JSON object as text, got list"):
        Spec.from_row("F[0,5] in(A)", [["A", [0, 1, 0, 1]]])  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="given twice"):
        Spec.from_row("F[0,5] in(A)", '{"A": [0, 1, 0, 1], "A": [0, 1, 0, 1]}')


def test_spec_lists_and_their_starts() -> None:
    fs, rs = ["F[0,5] in(A)", "G[0,2] in(B)"], [REGIONS, REGIONS]
    assert starts_of(spec_list(fs, rs)) is None
    assert starts_of(spec_list(fs, rs, [[0, 0, 0], [1, 1, 1]])) == ((0.0, 0.0, 0.0), (1.0, 1.0, 1.0))
    with pytest.raises(ValueError, match="1 of 2 specs have no x0"):
        starts_of([Spec(fs[0], REGIONS, x0=(0.0, 0.0, 0.0)), Spec(fs[1], REGIONS)])
    with pytest.raises(ValueError, match="2 formulas but 1 regions maps"):
        spec_list(fs, rs[:1])
