"""Long-horizon guesses (oracle.guess): steered towards the goals, judged before any build."""

from __future__ import annotations

import numpy as np

import stl
from control.problem import ControlProblem
from control.systems import LinearSystem
from oracle.config import NLPConfig
from oracle.guess import goal_names, steered_guess
from oracle.nlp import NLPOracle
from specs.spec import Spec

SYSTEM = LinearSystem(A=((1.0, 0.0), (0.0, 1.0)), B=((0.5, 0.0), (0.0, 0.5)), u_min=(-1.0, -1.0),
                      u_max=(1.0, 1.0), x0=(-4.0, -4.0))
REGIONS = {"G": (3.0, 4.0, 3.0, 4.0), "O": (-4.0, -3.0, 1.0, 2.0)}  # off the straight line to G


def test_goals_are_the_names_not_only_negated() -> None:
    assert goal_names(stl.parse("(F[0,63] in(G)) & (G[0,63] !in(O))")) == ["G"]


def test_a_long_horizon_certifies_from_the_steer_without_a_build() -> None:
    spec = Spec(stl.parse("(F[0,63] in(G)) & (G[0,63] !in(O))"), tuple(REGIONS.items()))
    problem = ControlProblem(system=SYSTEM, T=64, workspace=(-5.0, 5.0, -5.0, 5.0))
    oracle = NLPOracle()
    res = oracle.solve(spec, problem)
    assert res.certified and res.witness_from == "guess" and oracle.builds == 0
    assert float(stl.robustness(spec.formula, res.states, spec.regions_dict)) == res.robustness > 0
    assert steered_guess(spec.formula, spec.regions_dict, problem) is not None


def test_short_horizons_keep_the_middle_of_the_bounds() -> None:
    spec = Spec(stl.parse("F[0,15] in(G)"), tuple(REGIONS.items()))
    problem = ControlProblem(system=SYSTEM, T=16, workspace=(-5.0, 5.0, -5.0, 5.0))
    assert np.array_equal(NLPOracle(NLPConfig()).default_guess(spec, problem), np.zeros((16, 2)))


def test_a_dubins_car_is_steered_to_stop_in_a_goal_and_through_goals_in_turn() -> None:
    from control.systems import Dubins
    from stl.shapes import Circle

    problem = ControlProblem(system=Dubins(x0=(-4.0, -4.0, 0.0, 0.0)), T=64, workspace=(-5.0, 5.0, -5.0, 5.0))
    regions = (("A", Circle(3.0, -3.0, 0.6)), ("B", Circle(3.0, 3.0, 0.6)), ("C", Circle(-3.0, 3.0, 0.6)))
    hold = Spec(stl.parse("F[20,40] G[0,9] in(A)"), regions)  # arrive, then stay: the car must brake
    chain = Spec(stl.parse("F[2,24] (in(A) & (F[1,20] (in(B) & (F[1,20] in(C)))))"), regions)
    for spec in (hold, chain):
        oracle = NLPOracle()
        res = oracle.solve(spec, problem)
        assert res.certified and res.witness_from == "guess" and oracle.builds == 0, spec.formula
        assert float(stl.robustness(spec.formula, res.states, spec.regions_dict)) == res.robustness > 0


def test_goals_come_in_the_order_they_are_reached_for() -> None:
    phi = stl.parse("((!in(D1)) U[0,63] in(K1)) & ((!in(D2)) U[0,63] in(K2)) & (F[0,63] in(D1)) & (F[0,63] in(D2))")
    assert goal_names(phi) == ["K1", "K2", "D1", "D2"]
