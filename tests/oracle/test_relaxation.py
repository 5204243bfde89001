"""The MILP relaxation: proofs of infeasibility, soundness against unicycle witnesses, and
the big-M STL encoding checked against the exact semantics (``stl.robustness``)."""

from __future__ import annotations

import math

import numpy as np
import pytest

import stl
from control.problem import ControlProblem
from control.systems import Unicycle, rollout
from oracle.relaxation import (
    BOUND_MARGIN, RelaxationConfig, RelaxationResult, milp_robustness, prove_infeasible, relaxation_bound,
)
from oracle.result import OracleStatus
from specs.sampler import sample_spec
from specs.spec import Spec
from specs.templates import variants
from stl.syntax import Always, And, Compare, Eventually, FalseF, Formula, InBox, InRegion, Not, Or, TrueF, Until

UNICYCLE = Unicycle()


def random_rollouts(n: int, rng: np.random.Generator, T: int = 16) -> np.ndarray:
    """States (n, T+1, 3) of uniformly random admissible unicycle controls."""
    u = rng.uniform(-1.0, 1.0, size=(n, T, 2)) * np.array(UNICYCLE.u_max)
    # half of them drive forward fast and turn gently: they reach farther
    u[: n // 2, :, 0] = UNICYCLE.v_max * rng.uniform(0.5, 1.0, size=(n // 2, T))
    u[: n // 2, :, 1] *= 0.3
    return rollout(UNICYCLE, u)


# ------------------------------------------------------------ proofs ----

# Each case: the formula, regions, and why no unicycle trajectory has robustness > 0.
# From (0, 0) a unicycle moves at most 1.5 per step (|v| <= 1.5, dt = 1), so after k steps
# it lies within distance 1.5 k of the origin.
INFEASIBLE = [
    # G[0,2] needs in(A) at t = 0, where the position is (0, 0): in(A) there is -3.
    ("G[0,2] in(A)", {"A": (3, 4, 3, 4)}),
    # the nearest point of A is (3, 3), at distance 4.24 > 1.5 from the start: one step
    # cannot reach it (t = 0 and t = 1 are the only steps in the window).
    ("F[0,1] in(A)", {"A": (3, 4, 3, 4)}),
    # A and B are 0.5 apart, so in(A) & in(B) <= -0.25 at every position.
    ("F[0,16] (in(A) & in(B))", {"A": (0, 1, 0, 1), "B": (1.5, 2.5, 0, 1)}),
    # G[0,16] in(A) keeps the position in [-1, 1]^2 (robustness > 0 means strictly inside);
    # B = [4, 5]^2 is 3 away from it in each coordinate, so in(B) < 0 whenever in(A) > 0.
    ("G[0,16] in(A) & F[0,16] in(B)", {"A": (-1, 1, -1, 1), "B": (4, 5, 4, 5)}),
    # reaching B = [4.5, 5]^2 needs at least 4.5 sqrt(2) / 1.5 = 4.24 steps, so not by t = 4;
    # the disjunct G[0,16] in(C) fails at t = 0 (C does not hold the start).
    ("F[0,4] in(B) | G[0,16] in(C)", {"B": (4.5, 5, 4.5, 5), "C": (1, 2, 1, 2)}),
    # until: in(A) must hold from t = 0 up to when in(B) holds, but the start is outside A.
    ("in(A) U[0,16] in(B)", {"A": (1, 3, -1, 1), "B": (2, 3, -1, 1)}),
    # a heading predicate: theta starts at 0 and turns at most pi/2 per step, so theta >= 3.5
    # is impossible at t <= 2 (pi = 3.14 < 3.5).
    ("F[0,2] x[2] >= 3.5", {}),
]


@pytest.mark.parametrize("text,regions", INFEASIBLE)
def test_known_infeasible_specs_are_proved(text: str, regions: dict) -> None:
    phi = stl.parse(text)
    res = relaxation_bound(Spec(phi, regions))
    assert res.status == "infeasible", res
    assert res.upper_bound is not None and res.upper_bound <= 0
    assert prove_infeasible(Spec(phi, regions))
    # and no random unicycle trajectory contradicts the proof
    rob = stl.robustness(phi, random_rollouts(256, np.random.default_rng(0)), regions)
    assert rob.max() <= res.upper_bound + 1e-9


FEASIBLE = [
    ("F[0,16] in(A)", {"A": (3, 4, 3, 4)}),
    ("F[0,4] in(A)", {"A": (3, 4, 3, 4)}),  # 3.5 sqrt(2) = 4.95 <= 4 * 1.5
    ("G[0,16] in(A)", {"A": (-1, 1, -1, 1)}),  # stay put
    ("!in(A) U[0,16] in(B)", {"A": (1, 2, -1, 1), "B": (2, 3, 1.5, 3)}),
    ("F[2,6] x[2] >= 3.5", {}),
    ("G[0,16] !in(A)", {"A": (1, 2, 1, 2)}),
]


@pytest.mark.parametrize("text,regions", FEASIBLE)
def test_feasible_specs_are_not_proved_infeasible(text: str, regions: dict) -> None:
    res = relaxation_bound(Spec(stl.parse(text), regions))
    assert res.status == "feasible", res
    assert res.upper_bound > 0


def test_bound_is_tight_where_a_straight_line_is_optimal() -> None:
    # F[0,16] in(A): the relaxation can park at A's centre, robustness = half the side.
    res = relaxation_bound(Spec(stl.parse("F[0,16] in(A)"), {"A": (3, 4, 3, 4)}))
    assert res.upper_bound == pytest.approx(0.5, abs=2 * BOUND_MARGIN)
    assert res.upper_bound >= 0.5


def test_constant_formulas_need_no_solver() -> None:
    assert relaxation_bound(Spec(stl.parse("false"), {})).status == "infeasible"
    res = relaxation_bound(Spec(stl.parse("true | in(A)"), {"A": (0, 1, 0, 1)}))
    assert res.status == "feasible" and res.upper_bound == math.inf


# -------------------------------------------------------- soundness ----


def test_bound_is_never_below_a_unicycle_witness() -> None:
    """30 sampled template specs: the bound is >= the best robustness of 256 random rollouts,
    and a spec with a witness (robustness > 0) is never 'proved' infeasible."""
    rng = np.random.default_rng(1234)
    vs = variants()
    states = random_rollouts(256, np.random.default_rng(99))
    n_witnessed = 0
    for _ in range(30):
        spec = sample_spec(vs[int(rng.integers(len(vs)))], rng)
        best = float(np.max(stl.robustness(spec.formula, states, spec.regions_dict)))
        res = relaxation_bound(spec, config=RelaxationConfig(time_limit_s=20.0))
        assert res.status in ("feasible", "infeasible"), res
        assert res.upper_bound >= best, (spec.text, spec.regions, res, best)
        if best > 0:
            n_witnessed += 1
            assert res.status == "feasible", (spec.text, res)
    assert n_witnessed >= 5  # the test exercises the witness case


def test_polygon_with_few_sides_is_still_an_outer_bound() -> None:
    # a square (4 sides) circumscribing the disk is coarse but still contains every step
    phi = stl.parse("F[0,3] in(A)")
    regions = {"A": (3, 4, 3, 4)}
    coarse = relaxation_bound(Spec(phi, regions), config=RelaxationConfig(polygon_sides=4))
    fine = relaxation_bound(Spec(phi, regions), config=RelaxationConfig(polygon_sides=64))
    best = float(np.max(stl.robustness(phi, random_rollouts(512, np.random.default_rng(5)), regions)))
    assert coarse.upper_bound >= fine.upper_bound - 1e-9 >= best - 1e-9
    # straight along the diagonal for 3 steps reaches 4.5 / sqrt(2) = 3.18 per coordinate
    assert fine.upper_bound == pytest.approx(4.5 / math.sqrt(2) - 3.0, abs=0.01)


# ----------------------------------------------------- the encoding ----


def _random_formula(rng: np.random.Generator, depth: int) -> Formula:
    if depth == 0 or rng.random() < 0.25:
        u = rng.random()
        if u < 0.05:
            return TrueF() if rng.random() < 0.5 else FalseF()
        if u < 0.35:
            return Compare(int(rng.integers(0, 3)), (">", ">=", "<", "<=")[int(rng.integers(4))],
                           round(float(rng.uniform(-1, 5)), 2))
        if u < 0.7:
            x0, y0 = rng.uniform(-1, 4, size=2)
            w, h = rng.uniform(0, 3, size=2)
            return InBox(float(x0), float(x0 + w), float(y0), float(y0 + h))
        return InRegion(("A", "B")[int(rng.integers(2))])
    kind = int(rng.integers(6))
    a = int(rng.integers(0, 12))
    b = a + int(rng.integers(0, 8))  # windows often run past T = 16 when nested
    sub = lambda: _random_formula(rng, depth - 1)  # noqa: E731
    if kind == 0:
        return Not(sub())
    if kind == 1:
        return And(sub(), sub())
    if kind == 2:
        return Or(sub(), sub())
    if kind == 3:
        return Eventually(a, b, sub())
    if kind == 4:
        return Always(a, b, sub())
    return Until(a, b, sub(), sub())


def _random_trajectory(rng: np.random.Generator, T: int = 16) -> np.ndarray:
    # not necessarily a unicycle trajectory: the encoding must match on any states
    steps = rng.normal(0, 0.8, size=(T, 3))
    return np.concatenate([np.zeros((1, 3)), np.cumsum(steps, axis=0)]) + np.array([1.5, 1.5, 0.0])


def test_milp_encoding_matches_exact_robustness() -> None:
    rng = np.random.default_rng(7)
    regions = {"A": (0.5, 2.0, 0.5, 2.0), "B": (2.0, 4.0, -1.0, 1.5)}
    n_until = n_not = n_inf = 0
    for _ in range(60):
        phi = _random_formula(rng, int(rng.integers(1, 5)))
        states = _random_trajectory(rng)
        want = stl.robustness(phi, states, regions)
        kinds = {type(n) for n in phi.walk()}
        n_until += Until in kinds
        n_not += Not in kinds
        n_inf += not math.isfinite(want)
        for encoding, sense in (("exact", "max"), ("exact", "min"), ("monotone", "max")):
            got = milp_robustness(Spec(phi, regions), states, encoding=encoding, sense=sense)
            if math.isfinite(want):
                assert got == pytest.approx(want, abs=1e-6), (str(phi), encoding, sense, got, want)
            else:
                assert got == want, (str(phi), encoding, sense, got, want)
    assert n_until >= 5 and n_not >= 5


def test_milp_encoding_matches_on_an_until_with_negation_past_the_end() -> None:
    phi = stl.parse("!(in(A) U[10,20] !in(B)) & G[14,30] x[0] > 0")
    regions = {"A": (-1, 5, -1, 5), "B": (1, 3, 1, 3)}
    states = _random_trajectory(np.random.default_rng(3))
    want = stl.robustness(phi, states, regions)
    for encoding, sense in (("exact", "max"), ("exact", "min"), ("monotone", "max")):
        assert milp_robustness(Spec(phi, regions), states, encoding=encoding, sense=sense) == pytest.approx(want, abs=1e-6)


def test_monotone_and_exact_encodings_give_the_same_bound() -> None:
    # T1/T2 only: the exact encoding needs many more binaries and takes seconds on T3/T4
    rng = np.random.default_rng(11)
    vs = variants(("T1", "T2"))
    for _ in range(4):
        spec = sample_spec(vs[int(rng.integers(len(vs)))], rng)
        a = relaxation_bound(spec, config=RelaxationConfig(encoding="monotone"))
        b = relaxation_bound(spec, config=RelaxationConfig(encoding="exact"))
        assert a.upper_bound == pytest.approx(b.upper_bound, abs=1e-5), spec.text


# ------------------------------------------------------ usage errors ----


class _OtherCar(Unicycle):
    """A nonlinear system with no relaxation registered (a subclass is another kind)."""


def test_usage_errors_raise_value_error() -> None:
    with pytest.raises(ValueError, match="unknown region"):
        relaxation_bound(Spec(stl.parse("F[0,3] in(Z)"), {"A": (0, 1, 0, 1)}))
    with pytest.raises(ValueError, match="horizon"):
        relaxation_bound(Spec(stl.parse("F[0,17] in(A)"), {"A": (0, 1, 0, 1)}))
    with pytest.raises(ValueError, match="component 3"):
        relaxation_bound(Spec(stl.parse("F[0,3] x[3] > 1"), {}))
    with pytest.raises(ValueError, match="no MILP relaxation for the system _OtherCar"):
        relaxation_bound(Spec(stl.parse("F[0,3] in(A)"), {"A": (0, 1, 0, 1)}), ControlProblem(system=_OtherCar()))
    with pytest.raises(ValueError, match="polygon_sides"):
        RelaxationConfig(polygon_sides=2)


def test_a_time_limit_without_a_bound_is_an_error_not_a_proof() -> None:
    spec = sample_spec(variants(("T3",))[0], np.random.default_rng(0))
    res = relaxation_bound(spec, config=RelaxationConfig(time_limit_s=1e-4))
    # the unicycle satisfies it (drive into C, park): a stopped solve must never claim a proof
    assert res.status in (OracleStatus.UNKNOWN, OracleStatus.FEASIBLE), res
    if res.status is OracleStatus.UNKNOWN:
        assert res.reason


def test_result_is_a_frozen_record() -> None:
    res = relaxation_bound(Spec(stl.parse("F[0,3] in(A)"), {"A": (0, 1, 0, 1)}))
    assert isinstance(res, RelaxationResult)
    with pytest.raises(AttributeError):
        res.status = "infeasible"  # type: ignore[misc]
    assert res.solve_time_s >= 0 and res.solver_status == "optimal"
    assert res.status is OracleStatus.FEASIBLE  # the enum every oracle answer uses
