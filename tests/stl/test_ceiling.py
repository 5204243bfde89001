"""The regions' ceiling: an upper bound on every trajectory's robustness, tight where a
trajectory can sit at the goals' centres, checked against exact robustness on random formulas."""

from __future__ import annotations

import math

import numpy as np
import pytest

import stl
from stl.ceiling import predicate_ceiling, robustness_ceiling
from stl.shapes import Circle
from tests.stl.strategies import random_formula, random_trajectories

REGIONS = {"A": (1.0, 2.0, 1.0, 3.0), "B": {"circle": [3.0, 3.0, 0.8]}, "C": (0.0, 5.0, 0.0, 5.0)}


@pytest.mark.parametrize("text, expected", [
    ("in(A)", 0.5),  # half the box's shorter side
    ("F[0,8] in(B)", 0.8),  # a circle's radius
    ("G[0,3] in(A) & F[2,9] in(C)", 0.5),
    ("in(A) | in(C)", 2.5),
    ("in(A) U[0,5] in(C)", 0.5),  # until reads its left operand at the step it ends (stl.semantics)
    ("!in(A)", math.inf),  # avoidance alone: no bound
    ("!!in(B)", 0.8),
    ("!(F[0,4] !in(A))", 0.5),  # G in(A)
    ("F[0,8] in(A) & G[0,16] !in(B)", 0.5),
    ("x[0] > 2 & F[0,4] in(A)", 0.5),
    ("x[0] > 2", math.inf),
    ("in(0, 4, 1, 2)", 0.5),  # a literal box
    ("in_circle(0, 0, 2) & true", 2.0),
    ("false | in(A)", 0.5),
])
def test_known_ceilings(text: str, expected: float) -> None:
    assert robustness_ceiling(stl.parse(text), REGIONS, 16) == pytest.approx(expected)


def test_reached_by_a_trajectory_at_the_centres() -> None:
    """Where one point is at the centre of every goal, a trajectory resting there attains it."""
    regions = {"A": (1.0, 3.0, 1.0, 3.0), "B": {"circle": [2.0, 2.0, 0.6]}}
    phi = stl.parse("F[0,5] in(A) & G[2,9] in(B) & (in(A) U[1,6] in(B))")
    rest = np.tile([2.0, 2.0, 0.0], (17, 1))
    assert stl.robustness(phi, rest, regions) == pytest.approx(robustness_ceiling(phi, regions, 16)) == 0.6


def test_never_exceeded_on_random_formulas() -> None:
    rng = np.random.default_rng(20261225)
    bounded = 0
    for _ in range(300):
        regions = {"A": (float(rng.uniform(0, 3)), 4.0, 0.5, float(rng.uniform(1, 4))),
                   "B": {"circle": [float(rng.uniform(0, 5)), float(rng.uniform(0, 5)), float(rng.uniform(0.2, 2))]},
                   "C": (0.0, 5.0, 0.0, 5.0)}
        phi = random_formula(rng, depth=4)
        ceiling = robustness_ceiling(phi, regions, 16)
        trajs = random_trajectories(rng, 64)
        # and some resting at a region's centre, where the predicates come closest to their ceilings
        centres = np.array([[2.0 + float(regions["A"][0]) / 2, 0.5 + float(regions["A"][3]) / 2],
                            regions["B"]["circle"][:2], [2.5, 2.5]])
        rest = np.zeros((3, 17, 3))
        rest[:, :, :2] = centres[:, None, :]
        rho = stl.robustness(phi, np.concatenate([trajs, rest]), regions)
        assert np.all(rho <= ceiling + 1e-12), (str(phi), float(rho.max()), ceiling)
        bounded += math.isfinite(ceiling)
    assert bounded > 50  # the check is not only against infinite ceilings


def test_predicate_ceiling_of_terms() -> None:
    assert predicate_ceiling([(0, 1.0, -1.0), (0, -1.0, 3.0), (1, 1.0, 0.0), (1, -1.0, 10.0)]) == 1.0
    assert predicate_ceiling([(0, 1.0, -1.0), (0, 1.0, -2.0), (0, -1.0, 4.0)]) == 1.0  # the lowest term of each sign
    assert predicate_ceiling([(0, 1.0, -1.0)]) == math.inf  # bounded on one side only
    assert predicate_ceiling([(0, 2.0, -1.0), (0, -1.0, 3.0)]) == math.inf  # a scaled term: no bound claimed
    assert predicate_ceiling([], Circle(0, 0, 1.5).r) == 1.5


def test_bad_input() -> None:
    with pytest.raises(ValueError, match="unknown region"):
        robustness_ceiling(stl.parse("F[0,3] in(Z)"), REGIONS, 16)
    with pytest.raises(ValueError, match="stl.Formula"):
        robustness_ceiling("F[0,3] in(A)", REGIONS, 16)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="horizon"):
        robustness_ceiling(stl.parse("in(A)"), REGIONS, -2)
