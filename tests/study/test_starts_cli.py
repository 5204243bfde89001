"""`study evaluate` on a set with an x0 column and `study control --x0` (README, "Problems"); bad uncertainty in a problem file exits 2 with one line.
Run in-process (study.cli.main), as the commands' parsing and checks are what is tested."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from control.files import load_problem
from control.problem import ControlProblem
from control.systems import rollout
from neural.checkpoint import save_checkpoint
from neural.model import ModelConfig, STLController
from study.cli import main

BOX_FILE = Path(__file__).parents[2] / "benchmarks/problems/unicycle_x0box.json"
MODEL = ModelConfig(encoder="seq", attention=True, encoder_hidden=32, embed_dim=16)


def _checkpoint(path: Path, problem: ControlProblem) -> str:
    torch.manual_seed(0)
    save_checkpoint(path, STLController(MODEL, problem), None, {})
    return str(path)


def _study(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    code = main(list(args))
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.fixture()
def starts(tmp_path: Path) -> tuple[Path, np.ndarray]:
    box = load_problem(BOX_FILE)
    frame = pd.read_parquet("data/dev.parquet").head(5)
    x0 = box.start.sample(np.random.default_rng(3), len(frame))
    frame = frame.assign(x0=[json.dumps(v.tolist()) for v in x0])
    path = tmp_path / "starts.parquet"
    frame.to_parquet(path, index=False)
    return path, x0


def test_evaluate_rolls_out_from_each_rows_x0_and_refuses_a_fixed_start_controller(
        tmp_path: Path, starts: tuple[Path, np.ndarray], capsys: pytest.CaptureFixture[str]) -> None:
    path, _ = starts
    box = _checkpoint(tmp_path / "box.pt", load_problem(BOX_FILE))
    code, out, err = _study(capsys, "evaluate", "--model", box, "--dataset", str(path), "--json")
    assert code == 0, err
    assert json.loads(out)["n"] == 5
    paper = _checkpoint(tmp_path / "paper.pt", ControlProblem())
    code, out, err = _study(capsys, "evaluate", "--model", paper, "--dataset", str(path), "--json")
    assert code == 2 and out == "" and len(err.strip().splitlines()) == 1
    assert "no start distribution" in err and "row 1" in err


def test_control_starts_at_x0_and_checks_it(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    box = _checkpoint(tmp_path / "box.pt", load_problem(BOX_FILE))
    regions = tmp_path / "r.json"
    regions.write_text(json.dumps({"A": [2.0, 3.5, 0.5, 2.0]}))
    code, out, err = _study(capsys, "control", "F[0,16] in(A)", "--model", box, "--regions", str(regions),
                            "--x0", "[0.2, 0.7, 0.1]", "--json")
    assert code == 0, err
    res = json.loads(out)
    np.testing.assert_allclose(res["states"][0], [0.2, 0.7, 0.1], atol=1e-6)
    problem = load_problem(BOX_FILE)
    np.testing.assert_allclose(rollout(problem.system, np.array(res["controls"]), [0.2, 0.7, 0.1]),
                               res["states"], atol=1e-4)  # the reported controls from that start
    code, out, err = _study(capsys, "control", "F[0,16] in(A)", "--model", box, "--regions", str(regions),
                            "--x0", "[0.2, 0.7, 0.1]", "--refine", "3", "--json")  # refined from that start too
    assert code == 0, err
    refined = json.loads(out)
    np.testing.assert_allclose(rollout(problem.system, np.array(refined["controls"]), [0.2, 0.7, 0.1]),
                               refined["states"], atol=1e-4)
    paper = _checkpoint(tmp_path / "paper.pt", ControlProblem())
    for model, x0, needle in ((box, "[0.2, 0.7]", "--x0 must be a JSON list of 3 finite numbers"),
                              (box, "[0.2, NaN, 0]", "--x0 must be a JSON list of 3 finite numbers"),
                              (box, "0.2, 0.7, 0", "--x0 must be a JSON list of 3 numbers"),
                              (paper, "[0.5, 0, 0]", "has no start distribution")):
        code, out, err = _study(capsys, "control", "F[0,16] in(A)", "--model", model, "--regions", str(regions),
                                "--x0", x0, "--json")
        assert code == 2 and out == "" and len(err.strip().splitlines()) == 1 and needle in err, (x0, err)
    code, out, err = _study(capsys, "control", "F[0,16] in(A)", "--model", paper, "--regions", str(regions),
                            "--x0", "[0, 0, 0]", "--json")  # the paper controller's own start
    assert code == 0, err


def test_bad_uncertainty_in_a_problem_file_exits_2_with_one_line(tmp_path: Path,
                                                                capsys: pytest.CaptureFixture[str]) -> None:
    bad = json.loads(BOX_FILE.read_text())
    bad["disturbance"]["std"] = [0.1, -0.1, 0]
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(bad))
    code, out, err = _study(capsys, "solve", "F[0,2] in(2,3,2,3)", "--problem", str(path), "--json")
    assert code == 2 and out == "" and len(err.strip().splitlines()) == 1
    assert "disturbance.std[1] must be >= 0" in err and "bad.json" in err
