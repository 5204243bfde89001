"""certify(): witness from the NLP, proof and bound from the relaxation, combined soundly."""

from __future__ import annotations

import numpy as np
import pytest

import stl
from control.systems import Unicycle, rollout
from oracle.certify import certify
from oracle.nlp import NLPOracle
from oracle.result import OracleStatus
from specs.spec import Spec


@pytest.fixture(scope="module")
def nlp() -> NLPOracle:
    return NLPOracle()


def test_feasible_has_witness_and_bound_above_it(nlp: NLPOracle) -> None:
    regions = {"A": (1.0, 2.5, 1.0, 2.5), "B": (3.0, 4.5, 0.0, 1.5)}
    res = certify(Spec("F[0,8] in(A) & F[9,16] in(B)", regions), nlp=nlp)
    assert res.status is OracleStatus.FEASIBLE
    rho = stl.robustness(stl.parse("F[0,8] in(A) & F[9,16] in(B)"), rollout(Unicycle(), res.controls), regions)
    assert rho == pytest.approx(res.robustness) and rho > 0
    assert res.upper_bound is not None and res.upper_bound >= res.robustness
    assert type(res.extras["relaxation_status"]) is str  # plain text for JSON and parquet


@pytest.mark.parametrize(
    "text, regions",
    [
        ("G[0,2] in(A)", {"A": (3.0, 4.0, 3.0, 4.0)}),  # the start (0, 0) is outside A
        ("F[0,1] in(A)", {"A": (3.0, 4.0, 3.0, 4.0)}),  # A is more than one 1.5 step away
        ("F[0,16] (in(A) & in(B))", {"A": (1.0, 2.0, 1.0, 2.0), "B": (2.5, 3.5, 1.0, 2.0)}),  # disjoint
        ("G[0,16] in(A) & F[0,16] in(B)", {"A": (-1.0, 1.0, -1.0, 1.0), "B": (4.0, 5.0, 4.0, 5.0)}),
    ],
)
def test_known_infeasible_are_proved(nlp: NLPOracle, text: str, regions: dict) -> None:
    res = certify(Spec(text, regions), nlp=nlp)
    assert res.status is OracleStatus.INFEASIBLE
    assert res.upper_bound is not None and res.upper_bound <= 0


def test_unknown_region_is_a_usage_error(nlp: NLPOracle) -> None:
    with pytest.raises(ValueError, match="unknown region"):
        certify(Spec("F[0,3] in(Z)", {"A": (0, 1, 0, 1)}), nlp=nlp)


def test_a_witness_at_the_ceiling_needs_no_relaxation(nlp: NLPOracle) -> None:
    """Near-optimal robustness at the goal's inradius is proved by the ceiling: no MILP runs."""
    regions = {"A": (1.0, 2.5, 1.0, 2.5)}
    res = certify(Spec("F[0,16] in(A)", regions), nlp=nlp, best=True)
    assert res.status is OracleStatus.FEASIBLE
    assert res.bound_from == "ceiling" and res.relaxation is None
    assert res.upper_bound == pytest.approx(0.75) and res.robustness <= res.upper_bound
    assert res.robustness >= res.upper_bound - 1e-3
    assert res.extras["bound_from"] == "ceiling"


def test_a_witness_below_the_ceiling_gets_the_relaxations_bound(nlp: NLPOracle) -> None:
    """Far from its ceiling (the goal barely reachable in time) the bound is the relaxation's."""
    regions = {"A": (4.2, 5.7, 0.0, 1.5)}  # its centre 5 from the start: about 0.3 in 3 steps
    res = certify(Spec("F[0,3] in(A)", regions), nlp=nlp, best=True)
    assert res.status is OracleStatus.FEASIBLE and res.robustness < 0.75 - 1e-3
    assert res.bound_from is None and res.relaxation is not None
    assert res.upper_bound is not None and res.robustness <= res.upper_bound
