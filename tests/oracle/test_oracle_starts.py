"""Pairs (x0, phi): the oracle certifies a specification from a start given per call, and a set
made for a problem with a start distribution draws x0 per attempt (README, "Problems")."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from control.files import problem_from_dict
from control.problem import ControlProblem
from control.systems import Unicycle
from oracle.certify import certify
from oracle.dataset import DatasetConfig, generate, run_attempt
from oracle.nlp import NLPOracle
from oracle.result import OracleStatus
from specs.spec import Spec

BOX = problem_from_dict({"system": {"kind": "unicycle"}, "x0": {"uniform": {"low": [0, 0, -0.5], "high": [1, 1, 0.5]}}})
FAR = {"A": (4.0, 5.0, 4.0, 5.0)}


def test_the_oracle_certifies_from_the_start_it_is_given_with_one_build() -> None:
    oracle = NLPOracle()
    near = certify(Spec("F[0,2] in(A)", FAR), BOX.starting_at([3.2, 3.2, 0.7]), nlp=oracle)
    far = certify(Spec("F[0,2] in(A)", FAR), BOX.starting_at([0.0, 0.0, 0.0]), nlp=oracle)
    assert near.status == OracleStatus.FEASIBLE and np.allclose(near.states[0], [3.2, 3.2, 0.7])
    assert far.status == OracleStatus.INFEASIBLE  # 2 steps of 1.5 cannot reach A from the origin: a proof
    assert oracle.builds == 1  # x_0 is a parameter: every start shares the structure's NLP
    # the same answer as a problem whose fixed start is that x0
    fixed = certify(Spec("F[0,2] in(A)", FAR), ControlProblem(system=Unicycle(x0=(3.2, 3.2, 0.7))), nlp=NLPOracle())
    assert fixed.status == near.status and fixed.robustness == pytest.approx(near.robustness, abs=1e-9)


def test_an_attempt_draws_its_start_apart_from_its_specification() -> None:
    cfg = DatasetConfig(groups="extra", per_group=1, seed=7)
    a, again, fixed = run_attempt(cfg, 0, 3, BOX), run_attempt(cfg, 0, 3, BOX), run_attempt(cfg, 0, 3)
    assert (a["formula"], a["regions"]) == (fixed["formula"], fixed["regions"])  # the same spec as a fixed start
    assert a["x0"] == again["x0"] and "x0" not in fixed
    x0 = json.loads(a["x0"])
    assert BOX.start.contains(x0) and x0 != list(BOX.system.x0)
    if a["states"] is not None:
        assert np.allclose(a["states"][0], x0)
    assert json.loads(run_attempt(cfg, 0, 4, BOX)["x0"]) != x0


def test_a_set_for_a_start_distribution_has_an_x0_column(tmp_path: Path) -> None:
    cfg = DatasetConfig(groups="extra", per_group=1, seed=7, max_attempts_factor=3)
    manifest = generate(cfg, tmp_path / "box", workers=1, progress=False, problem=BOX)
    assert manifest["settings"]["problem"]["x0"] == BOX.start.to_dict()
    rows = pd.read_parquet(tmp_path / "box.parquet")
    assert "x0" in rows and len(rows) >= 1
    for text, states in zip(rows["x0"], rows["states"]):
        assert isinstance(text, str) and np.allclose(np.stack(states)[0], json.loads(text))
    assert "x0" in pd.read_parquet(tmp_path / "box.attempts.parquet")
