"""The Dubins car's MILP relaxation: every Dubins trajectory satisfies its constraints (so its
proofs are sound), and it proves what the car cannot do."""

from __future__ import annotations

import math

import numpy as np
import pytest

import stl
from control.problem import ControlProblem
from control.systems import Dubins, rollout
from oracle.certify import certify
from oracle.relaxation import relaxation_bound
from oracle.relaxations import relaxation_for
from specs.spec import Spec

SIDES = 16


def random_rollouts(car: Dubins, n: int, T: int, rng: np.random.Generator) -> np.ndarray:
    """(n, T+1, 4) rollouts of random controls, half of them at full throttle (they reach farthest)."""
    u = rng.uniform(car.u_min, car.u_max, (n, T, 2))
    u[: n // 2, :, 1] = car.a_max
    return rollout(car, u)


@pytest.mark.parametrize("x0", [(0.0, 0.0, 0.0, 0.0), (1.0, -2.0, 3.1, 0.7), (0.0, 0.0, -3.0, 2.6)],
                         ids=["rest", "moving", "start_above_v_max"])
def test_every_dubins_trajectory_satisfies_the_relaxation(x0: tuple[float, ...]) -> None:
    car = Dubins(x0=x0)
    problem = ControlProblem(system=car, T=24)
    lo, hi = relaxation_for(car).bounds(problem, SIDES)
    states = random_rollouts(car, 200, problem.T, np.random.default_rng(0))
    assert (states >= lo - 1e-12).all() and (states <= hi + 1e-12).all()
    # each position step within the N-gon of its step's speed bound, each speed step from t = 1 on
    angles = 2 * math.pi * np.arange(SIDES) / SIDES
    normals = np.stack([np.cos(angles), np.sin(angles)], 1)
    steps = np.diff(states[..., :2], axis=1) @ normals.T  # (n, T, N)
    radius = np.maximum(np.abs(lo[:-1, 3]), np.abs(hi[:-1, 3])) * car.dt
    assert (steps <= radius[None, :, None] + 1e-12).all()
    assert (np.abs(np.diff(states[:, 1:, 3], axis=1)) <= car.a_max * car.dt + 1e-12).all()


# From rest at the origin the speed grows by at most a_max dt = 0.5 a step and the position moves by
# v_t dt, so after k steps it lies within 0.25 (0 + 1 + ... + k-1) of the origin; headings are wrapped.
INFEASIBLE = [
    ("F[0,3] in(A)", {"A": (3, 4, 3, 4)}),  # at most 0.75 from the origin by step 3
    ("F[1,5] x[2] > 3.2", {}),  # theta stays in [-pi, pi) after the first step
    ("F[0,3] x[3] >= 1.6", {}),  # v_3 <= 1.5
]


@pytest.mark.parametrize("text, regions", INFEASIBLE)
def test_what_the_car_cannot_do_is_proved(text: str, regions: dict) -> None:
    problem = ControlProblem(system=Dubins(), T=12)
    phi = stl.parse(text)
    res = relaxation_bound(Spec(phi, regions), problem)
    assert res.status == "infeasible", res
    rob = stl.robustness(phi, random_rollouts(problem.system, 256, problem.T, np.random.default_rng(1)), regions)
    assert rob.max() <= res.upper_bound


def test_a_reachable_goal_is_certified_with_a_witness_and_bounded_above_it() -> None:
    problem = ControlProblem(system=Dubins(x0=(0.0, 0.0, 0.5, 0.5)), T=20, workspace=(-5.0, 5.0, -5.0, 5.0))
    regions = {"A": (2.0, 3.0, 1.0, 2.0)}
    res = certify(Spec("F[0,20] in(A)", regions), problem, rng=0)
    assert res.status == "feasible" and res.upper_bound >= res.robustness > 0
    states = rollout(problem.system, res.controls)
    assert float(stl.robustness(stl.parse("F[0,20] in(A)"), states, regions)) == pytest.approx(res.robustness)
