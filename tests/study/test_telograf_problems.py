"""TeLoGraF's Dubins environment (`benchmarks/problems/telograf_dubins.json`, T = 64) through the CLI:
`study solve` certifies a reachable goal with a witness that re-simulates, and `study train` runs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import stl
from control.files import load_problem
from control.systems import rollout
from study.cli import main

DUBINS = Path(__file__).parents[2] / "benchmarks/problems/telograf_dubins.json"
FORMULA = "F[0,20] in(A)"
REGIONS = {"A": [1.0, 2.0, 1.0, 2.0]}  # about 2 from the start, the x0 box's centre (0, 0, 0, 0.5)


def test_solve_certifies_a_reachable_goal_at_t_64(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    regions = tmp_path / "R.json"
    regions.write_text(json.dumps(REGIONS))
    code = main(["solve", FORMULA, "--regions", str(regions), "--problem", str(DUBINS), "--json"])
    out = capsys.readouterr()
    assert code == 0, out.err
    got = json.loads(out.out)
    assert got["status"] == "feasible", got["reason"]
    problem = load_problem(DUBINS)
    controls = np.array(got["controls"])
    assert controls.shape == (64, 2)
    assert (controls >= np.asarray(problem.system.u_min)).all() and (controls <= np.asarray(problem.system.u_max)).all()
    states = rollout(problem.system, controls)
    np.testing.assert_allclose(states, np.array(got["states"]), atol=1e-9)
    rob = float(stl.robustness(stl.parse(FORMULA), states, REGIONS))
    assert rob > 0 and rob == pytest.approx(got["robustness"], abs=1e-9)


def test_train_runs_a_few_iterations(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    eval_set = tmp_path / "eval.csv"
    eval_set.write_text(f'formula,regions\n"{FORMULA}","{json.dumps(REGIONS).replace(chr(34), chr(34) * 2)}"\n')
    code = main(["train", "--model", "seq_attn", "--iterations", "5", "--eval-every", "5", "--encoder-hidden", "16",
                 "--eval-set", str(eval_set), "--problem", str(DUBINS), "--out", str(tmp_path / "run"), "--json"])
    out = capsys.readouterr()
    assert code == 0, out.err
    summary = json.loads(out.out)
    assert summary["finished"] and summary["iteration"] == 5 and summary["last_eval"]["success_rate"] >= 0
    from neural.checkpoint import load_checkpoint

    model, _ = load_checkpoint(summary["checkpoint"])
    assert model.problem == load_problem(DUBINS) and model.cfg.time_scale == 64
