"""`--problem FILE` through the CLI: one problem per kind through solve, train (a few iterations)
and control; bad files exit 2 with one line; evaluate and control use the checkpoint's problem
and refuse another one, or a dataset made for another one."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import stl
from control.files import load_problem
from control.systems import rollout
from study.cli import main

PROBLEMS = {
    "unicycle": {"system": {"kind": "unicycle", "v_max": 1.2, "omega_max": 1.0, "dt": 1.0},
                 "T": 16, "x0": [0.5, 0.5, 0.3], "workspace": [0, 5, 0, 5]},
    "double_integrator": {"system": {"kind": "double_integrator", "dt": 1.0, "u_max": 0.5},
                          "T": 16, "x0": [0, 0, 0, 0], "workspace": [0, 5, 0, 5]},
    "dubins": {"system": {"kind": "dubins", "dt": 0.5, "omega_max": 1, "a_max": 1, "v_min": -0.01, "v_max": 2.0},
               "T": 16, "x0": [0.5, 0.5, 0.3, 0.5], "workspace": [0, 5, 0, 5]},
    "linear": {"system": {"kind": "linear", "A": [[1, 0, 1], [0, 1, 0], [0, 0, 1]], "B": [[0, 0], [0, 1], [1, 0]],
                          "u_min": [-0.5, -0.6], "u_max": [0.5, 0.6]},
               "T": 18, "x0": [0, 0, 0], "x_min": [None, None, -0.8], "x_max": [None, None, 0.8],
               "workspace": [0, 5, 0, 5]},
}
FORMULA = "F[0,16] in(A)"
REGIONS = {"A": [2.5, 3.5, 2.0, 3.0]}


def cli(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    code = main(list(args))
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.fixture()
def files(tmp_path: Path) -> dict[str, Path]:
    paths = {}
    for kind, d in PROBLEMS.items():
        paths[kind] = tmp_path / f"{kind}.json"
        paths[kind].write_text(json.dumps(d))
    paths["regions"] = tmp_path / "regions.json"
    paths["regions"].write_text(json.dumps(REGIONS))
    paths["eval"] = tmp_path / "eval.csv"  # a held-out set without a manifest: any problem with T >= 16 takes it
    rows = [(FORMULA, REGIONS), ("G[2,6] in(A) | F[0,10] in(B)", {**REGIONS, "B": [0.5, 1.5, 3.0, 4.0]})]
    paths["eval"].write_text("formula,regions\n" + "".join(
        f'"{f}","{json.dumps(r).replace(chr(34), chr(34) * 2)}"\n' for f, r in rows))
    return paths


@pytest.mark.parametrize("kind", sorted(PROBLEMS))
def test_solve_train_control_for_each_kind(files: dict[str, Path], tmp_path: Path, kind: str,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    problem = load_problem(files[kind])
    system = problem.system
    phi = stl.parse(FORMULA)
    # ---- solve: a witness that re-simulates, within the bounds ----
    code, out, err = cli(capsys, "solve", FORMULA, "--regions", str(files["regions"]), "--problem", str(files[kind]),
                         "--json")
    assert code == 0, err
    got = json.loads(out)
    assert got["status"] == "feasible", got["reason"]
    controls = np.array(got["controls"])
    assert controls.shape == (problem.T, system.control_dim)
    states = rollout(system, controls)
    assert stl.robustness(phi, states, REGIONS) == pytest.approx(got["robustness"], abs=1e-9) and problem.admits(states)
    # ---- train, a few iterations: the checkpoint stores the problem ----
    run = tmp_path / "run"
    code, out, err = cli(capsys, "train", "--model", "seq_attn", "--iterations", "3", "--eval-every", "3",
                         "--encoder-hidden", "16", "--eval-set", str(files["eval"]), "--problem", str(files[kind]),
                         "--out", str(run), "--json")
    assert code == 0, err
    summary = json.loads(out)
    assert summary["finished"] and summary["last_eval"]["success_rate"] >= 0
    from neural.checkpoint import load_checkpoint

    model, _ = load_checkpoint(summary["checkpoint"])
    assert model.problem == problem
    assert (model.cfg.time_scale, model.cfg.space_scale) == (problem.T, 5.0)  # the encoding follows the problem
    # ---- control: the checkpoint's problem, with or without --problem naming it ----
    for extra in ([], ["--problem", str(files[kind])]):
        code, out, err = cli(capsys, "control", FORMULA, "--model", summary["checkpoint"], "--regions",
                             str(files["regions"]), "--refine", "5", "--json", *extra)
        assert code == 0, err
        res = json.loads(out)
        states = np.array(res["states"])
        assert states.shape == (problem.T + 1, system.state_dim)
        np.testing.assert_allclose(rollout(system, np.array(res["controls"])), states, atol=1e-9)
        assert res["robustness"] == pytest.approx(stl.robustness(phi, states, REGIONS))
        assert ("within_bounds" in res) == problem.has_state_bounds
    code, out, err = cli(capsys, "control", FORMULA, "--model", summary["checkpoint"], "--regions",
                         str(files["regions"]))
    assert code == 0 and f"controls [{', '.join(system.control_labels)}]" in out
    code, out, err = cli(capsys, "evaluate", "--model", summary["checkpoint"], "--dataset", str(files["eval"]),
                         "--json")
    assert code == 0 and json.loads(out)["n"] == 2, err


@pytest.mark.parametrize("d, needle", [
    ({"system": {"kind": "submarine"}}, "unknown system kind"),
    ({"system": {"kind": "linear", "A": [[1, 0], [0, 1]], "B": [[1], [0], [0]], "u_min": [-1], "u_max": [1]}},
     "system.B must have 2 rows"),
    ({"system": {"kind": "unicycle"}, "x0": [0, 0]}, "x0 must have 3 entries"),
    ({"system": {"kind": "linear", "A": [[1, 0], [0, 1]], "B": [[1], [0]], "u_min": [1], "u_max": [-1]}},
     "u_min[0] = 1 must be below"),
    ({"system": {"kind": "double_integrator", "dt": "NaN"}}, "system.dt must be a number"),
    ({"system": {"kind": "dubins", "v_min": 3}}, "system.v_min = 3 must be below system.v_max = 2"),
])
@pytest.mark.parametrize("command", ["solve", "dataset", "train", "evaluate", "control", "run"])
def test_a_bad_problem_file_exits_2_with_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str], d: dict,
                                                  needle: str, command: str) -> None:
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(d))
    args = {"solve": ["solve", FORMULA], "dataset": ["dataset", "--out", str(tmp_path / "set")],
            "train": ["train", "--out", str(tmp_path / "run")],
            "evaluate": ["evaluate", "--model", "x.pt", "--dataset", "x.parquet"],
            "control": ["control", FORMULA, "--model", "x.pt"], "run": ["run", "--out", str(tmp_path / "study")]}
    code, out, err = cli(capsys, *args[command], "--problem", str(path))
    assert code == 2 and out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and str(path) in lines[0], err
    assert not (tmp_path / "set.manifest.json").exists() and not (tmp_path / "study").exists()


def test_evaluate_and_control_refuse_another_problem_or_its_dataset(files: dict[str, Path], tmp_path: Path,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    from neural.checkpoint import save_checkpoint
    from neural.model import ModelConfig, STLController

    ckpt = tmp_path / "di.pt"
    model = STLController(ModelConfig(encoder="seq", encoder_hidden=16), load_problem(files["double_integrator"]))
    save_checkpoint(ckpt, model, None, {})
    for args in (["control", FORMULA, "--regions", str(files["regions"])], ["evaluate", "--dataset", str(files["eval"])]):
        code, out, err = cli(capsys, *args, "--model", str(ckpt), "--problem", str(files["linear"]))
        assert code == 2 and "was trained for the problem double_integrator" in err and "linear" in err, err
        assert len(err.strip().splitlines()) == 1
    # data/dev was certified for the paper's unicycle: its manifest says so
    code, out, err = cli(capsys, "evaluate", "--model", str(ckpt), "--dataset", "data/dev.parquet")
    assert code == 2 and "made for another problem than the controller's" in err, err
    code, out, err = cli(capsys, "control", "F[0,16] x[5] > 0", "--model", str(ckpt))
    assert code == 2 and "state component 5" in err


@pytest.mark.e2e
def test_every_kind_through_real_subprocesses(files: dict[str, Path], tmp_path: Path) -> None:
    """The installed CLI in fresh processes: --json prints one object and nothing else on stdout."""
    def run(*args: str) -> dict:
        proc = subprocess.run([sys.executable, "-m", "study.cli", *args, "--json"], capture_output=True, text=True,
                              timeout=300)
        assert proc.returncode == 0, proc.stderr
        assert proc.stdout.count("\n") == 1
        return json.loads(proc.stdout)

    for kind in sorted(PROBLEMS):
        problem = load_problem(files[kind])
        got = run("solve", FORMULA, "--regions", str(files["regions"]), "--problem", str(files[kind]), "--best")
        assert got["status"] == "feasible" and len(got["states"]) == problem.T + 1
        summary = run("train", "--model", "tree", "--iterations", "2", "--eval-every", "2", "--eval-set",
                      str(files["eval"]), "--problem", str(files[kind]), "--out", str(tmp_path / kind))
        res = run("control", FORMULA, "--model", summary["checkpoint"], "--regions", str(files["regions"]), "--adapt",
                  "--max-steps", "3")
        assert np.array(res["controls"]).shape == (problem.T, problem.system.control_dim)
