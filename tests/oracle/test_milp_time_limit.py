"""certify()'s MILP time limit: checked on entry, handed to HiGHS, and a solve stopped there
keeps its dual bound (a bound on every trajectory) instead of dropping it."""

from __future__ import annotations

import math

import numpy as np
import pytest

import stl
from control.files import problem_from_dict
from control.systems import rollout
from oracle.certify import certify
from oracle.nlp import NLPConfig, NLPOracle
from oracle.relaxation import LIMIT_STATUS, RelaxationConfig, relaxation_bound
from oracle.result import OracleStatus
from specs.spec import Spec

#: stlpy's DoubleIntegrator(2) (p' = p + v, v' = v + u) with the bounds of its examples
STLPY_DI = problem_from_dict({
    "system": {"kind": "linear", "A": [[1, 0, 1, 0], [0, 1, 0, 1], [0, 0, 1, 0], [0, 0, 0, 1]],
               "B": [[0, 0], [0, 0], [1, 0], [0, 1]], "u_min": [-0.5, -0.5], "u_max": [0.5, 0.5]},
    "T": 15, "x0": [5, 2, 0, 0], "x_min": [0, 0, -1, -1], "x_max": [10, 10, 1, 1], "workspace": [0, 10, 0, 10]})
#: a multi-target instance (five groups of two 1 x 1 targets, one obstacle): several hundred
#: binaries, far more than a fraction of a second for HiGHS to close the gap
REGIONS = {"O": (4.9, 6.9, 6.4, 8.4),
           "A1": (5.4, 6.4, 4.9, 5.9), "A2": (3.8, 4.8, 5.8, 6.8), "B1": (3.9, 4.9, 8.0, 9.0),
           "B2": (8.7, 9.7, 3.5, 4.5), "C1": (7.1, 8.1, 4.8, 5.8), "C2": (5.1, 6.1, 8.3, 9.3),
           "D1": (0.6, 1.6, 0.8, 1.8), "D2": (0.2, 1.2, 7.5, 8.5), "E1": (7.0, 8.0, 7.8, 8.8),
           "E2": (8.8, 9.8, 7.2, 8.2)}
MULTI = stl.parse("G[0,15] !in(O) & " + " & ".join(f"F[0,15] (in({g}1) | in({g}2))" for g in "ABCDE"))
LIMIT_S = 0.2


@pytest.mark.parametrize("limit", [0, 0.0, -1.0, math.nan, "60", None, True])
def test_a_bad_milp_time_limit_is_a_usage_error(limit: object) -> None:
    with pytest.raises(ValueError, match="time_limit_s must be a positive number"):
        RelaxationConfig(time_limit_s=limit)  # type: ignore[arg-type]


def test_the_time_limit_reaches_highs_and_its_dual_bound_is_kept() -> None:
    nlp = NLPOracle(NLPConfig(restarts=0))
    res = certify(Spec(MULTI, REGIONS), STLPY_DI, nlp=nlp, bound=True, relaxation=RelaxationConfig(time_limit_s=LIMIT_S))
    # HiGHS stopped at the limit (per solve; the witness retry may add a second): the limit reached it
    assert res.relaxation.solver_status == LIMIT_STATUS, res.relaxation.reason
    assert res.relaxation.status is OracleStatus.UNKNOWN
    assert res.relaxation.time_s < 10 * LIMIT_S
    # the dual bound comes back, and it bounds every trajectory: the witness, and random controls'
    assert res.upper_bound is not None and math.isfinite(res.upper_bound)
    gen = np.random.default_rng(0)
    system = STLPY_DI.system
    for _ in range(20):
        states = rollout(system, gen.uniform(system.u_min, system.u_max, size=(STLPY_DI.T, 2)))
        assert stl.robustness(MULTI, states, REGIONS) <= res.upper_bound
    if res.certified:
        assert res.robustness is not None and res.robustness <= res.upper_bound
