"""The oracle as shrinking-horizon MPC: the realised trajectory is the plant's, and re-planning
recovers what the replayed plan loses under a disturbance."""

from __future__ import annotations

import numpy as np
import pytest

import stl
from control.problem import ControlProblem
from control.systems import rollout
from oracle.certify import certify
from oracle.mpc import MPCConfig, ShrinkingHorizonMPC
from specs.spec import Spec

PHI = stl.parse("F[4,9] in(A) & G[12,16] in(B)")
REGIONS = {"A": (1.5, 3.0, 0.5, 2.0), "B": (3.0, 4.5, 3.0, 4.5)}


@pytest.fixture(scope="module")
def plan() -> np.ndarray:
    res = certify(Spec(PHI, REGIONS), ControlProblem(), bound=False)
    assert res.certified
    return res.controls


def test_the_realised_trajectory_is_the_plant_and_re_planning_keeps_the_spec(plan: np.ndarray) -> None:
    problem = ControlProblem()
    mpc = ShrinkingHorizonMPC(MPCConfig(step_budget_s=0.5))
    rng = np.random.default_rng(1)
    noise = np.zeros((16, 3))
    noise[:, :2] = 0.2 * rng.standard_normal((16, 2))
    ep = mpc.episode(PHI, REGIONS, problem, np.zeros(3), noise, plan)
    np.testing.assert_allclose(ep.states, rollout(problem.system, ep.controls, np.zeros(3), noise), atol=1e-12)
    assert ep.robustness == pytest.approx(stl.robustness(PHI, ep.states, REGIONS))
    assert ep.step_s.shape == (16,) and ep.failed_solves == 0
    u_lo, u_hi = np.asarray(problem.system.u_min), np.asarray(problem.system.u_max)
    assert (ep.controls >= u_lo - 1e-12).all() and (ep.controls <= u_hi + 1e-12).all()
    replayed = stl.robustness(PHI, rollout(problem.system, plan, np.zeros(3), noise), REGIONS)
    assert ep.robustness > 0 and ep.robustness > replayed


def test_a_start_of_its_own_and_no_noise(plan: np.ndarray) -> None:
    problem = ControlProblem()
    x0 = np.array([0.3, 0.2, 0.1])
    ep = ShrinkingHorizonMPC().episode(PHI, REGIONS, problem, x0, np.zeros((16, 3)), plan)
    np.testing.assert_allclose(ep.states[0], x0)
    np.testing.assert_allclose(ep.states, rollout(problem.system, ep.controls, x0), atol=1e-12)
    assert ep.robustness > 0


def test_bad_config_is_refused() -> None:
    with pytest.raises(ValueError):
        MPCConfig(step_budget_s=0)
