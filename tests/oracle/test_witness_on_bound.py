"""An exact program whose optimum sits on a state bound: the witness still comes back, within the
bounds and at the optimum up to the margin, whether the LP polish or the second solve gave it."""

from __future__ import annotations

import numpy as np
import pytest

import stl
from control.files import problem_from_dict
from control.systems import rollout
from oracle import relaxation, search
from oracle.relaxation import RelaxationConfig, relaxation_bound
from oracle.result import OracleStatus
from oracle.stl_milp import check_formula
from specs.spec import Spec

#: stlpy's DoubleIntegrator(2) with p_x <= 2: the goal G reaches past it, so the best robustness,
#: 0.5, is reached only on the bound p_x = 2 (with p_y = 1 on G's centre line), by hand
WALL = problem_from_dict({
    "system": {"kind": "linear", "A": [[1, 0, 1, 0], [0, 1, 0, 1], [0, 0, 1, 0], [0, 0, 0, 1]],
               "B": [[0, 0], [0, 0], [1, 0], [0, 1]], "u_min": [-0.5, -0.5], "u_max": [0.5, 0.5]},
    "T": 8, "x0": [0.2, 0.2, 0, 0], "x_min": [0, 0, -1, -1], "x_max": [2, 10, 1, 1], "workspace": [0, 10, 0, 10]})
REGIONS = {"G": (1.5, 2.5, 0.5, 1.5)}
PHI = stl.parse("F[0,8] in(G)")


def test_a_witness_on_a_state_bound_comes_back_within_it() -> None:
    res = relaxation_bound(Spec(PHI, REGIONS), WALL)
    assert res.status is OracleStatus.FEASIBLE and res.has_witness, res.reason
    states = rollout(WALL.system, res.controls)
    assert WALL.admits(states) and res.robustness == stl.robustness(PHI, states, REGIONS)
    assert res.robustness == pytest.approx(0.5, abs=1e-4) and res.upper_bound >= 0.5


def test_the_polish_keeps_the_solutions_choices_and_steps_inside() -> None:
    """The LP with the solution's binaries fixed: states within the bounds moved inside, robustness
    within the move of the optimum (predicates are 1-Lipschitz in the position)."""
    regs = check_formula(Spec(PHI, REGIONS), 4, "linear")
    dyn = relaxation.relaxation_for(WALL.system)
    lo, hi = dyn.bounds(WALL, 16)
    x_lo, x_hi = WALL.state_bounds()
    prog = search.program(PHI, regs, WALL, dyn, np.maximum(lo, x_lo), np.minimum(hi, x_hi), RelaxationConfig())
    assert prog.status == "optimal" and prog.bound == pytest.approx(0.5, abs=1e-6)
    in_lo, in_hi = WALL.state_bounds(inside=1e-3)  # a margin large enough to see
    polished = search.polish(prog, in_lo, in_hi, 60.0)
    assert polished.status == "optimal" and polished.controls is not None
    states = rollout(WALL.system, polished.controls)
    assert (states[1:] >= in_lo - 1e-7).all() and (states[1:] <= in_hi + 1e-7).all()
    rho = stl.robustness(PHI, states, REGIONS)
    assert 0.5 - 5e-3 <= rho <= 0.5 + 1e-9  # the bound moved in by 2e-3 (relative to |2|)


#: stlpy's ReachAvoid at T = 25 (benchmarks/scenarios/reach_avoid, horizon 25): its optimum, 0.5, has
#: the speed on its bound, and HiGHS's point re-simulates a hair past it
REACH_AVOID = problem_from_dict({
    "system": {"kind": "linear", "A": [[1, 0, 1, 0], [0, 1, 0, 1], [0, 0, 1, 0], [0, 0, 0, 1]],
               "B": [[0, 0], [0, 0], [1, 0], [0, 1]], "u_min": [-0.5, -0.5], "u_max": [0.5, 0.5]},
    "T": 25, "x0": [1, 2, 0, 0], "x_min": [0, 0, -1, -1], "x_max": [10, 10, 1, 1], "workspace": [0, 10, 0, 10]})
RA_REGIONS = {"O": (3.0, 5.0, 4.0, 6.0), "G": (7.0, 8.0, 8.0, 9.0)}
RA_PHI = stl.parse("G[0,25] !in(O) & F[0,25] in(G)")


def test_a_point_a_hair_past_a_bound_is_polished_by_an_lp_not_a_second_milp(monkeypatch) -> None:
    # the whole search's point (the targeted search's may sit inside the bounds: nothing to polish)
    monkeypatch.setattr(search, "targeted", lambda *args, **kwargs: ("", None, 0.0))
    regs = check_formula(Spec(RA_PHI, RA_REGIONS), 4, "linear")
    dyn = relaxation.relaxation_for(REACH_AVOID.system)
    lo, hi = dyn.bounds(REACH_AVOID, 16)
    x_lo, x_hi = REACH_AVOID.state_bounds()
    prog = search.program(RA_PHI, regs, REACH_AVOID, dyn, np.maximum(lo, x_lo), np.minimum(hi, x_hi),
                          RelaxationConfig())
    states = rollout(REACH_AVOID.system, np.clip(prog.controls, -0.5, 0.5))
    # the point's objective is its robustness (the exact program pins every value it reads)
    assert prog.objective == pytest.approx(stl.robustness(RA_PHI, states, RA_REGIONS), abs=1e-6)
    if REACH_AVOID.admits(states):
        pytest.skip("this HiGHS's point re-simulates within the bounds: nothing to polish")
    solves: list[bool] = []  # a spy: each solve, and whether its binaries were fixed (an LP)
    real = search.solve

    def spy(*args, **kwargs):
        solves.append(kwargs.get("fix_binaries", args[5] if len(args) > 5 else None) is not None)
        return real(*args, **kwargs)

    monkeypatch.setattr(search, "solve", spy)
    res = relaxation_bound(Spec(RA_PHI, RA_REGIONS), REACH_AVOID)
    assert res.status is OracleStatus.FEASIBLE and res.has_witness, res.reason
    states = rollout(REACH_AVOID.system, res.controls)
    assert REACH_AVOID.admits(states) and res.robustness == stl.robustness(RA_PHI, states, RA_REGIONS)
    assert res.upper_bound - 1e-3 <= res.robustness <= res.upper_bound  # the optimum, up to the margin
    assert solves[0] is False and all(solves[1:]) and len(solves) >= 2  # one MILP, then LPs only
