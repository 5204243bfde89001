"""What a new user hit: each report reproduced in process through ``study.cli.main``."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from study import cli, io


def cli_run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = cli.main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def strict_json(text: str) -> Any:
    """JSON as the standard has it: NaN and Infinity are not numbers there."""
    def refuse(token: str) -> None:
        raise AssertionError(f"not JSON: {token}")
    return json.loads(text, parse_constant=refuse)


def refused(code: int, out: str, err: str, command: str, needle: str) -> None:
    assert code == 2 and out == "", (code, out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"study {command}: ") and needle in lines[0], err


@pytest.fixture()
def traj(tmp_path: Path) -> Path:
    p = tmp_path / "traj.csv"
    p.write_text("0,0,0\n1,1,0\n")
    return p


# ---- --json: non-finite numbers are null, for every command ----


def test_check_json_gives_null_for_an_infinite_robustness(capsys: pytest.CaptureFixture[str], traj: Path) -> None:
    code, out, _ = cli_run(capsys, "check", "false", "--trajectory", str(traj), "--json")
    assert code == 0 and out.count("\n") == 1
    assert strict_json(out) == {"robustness": None}


def test_json_line_never_writes_nan_or_infinity() -> None:
    payload = {"a": math.nan, "b": [math.inf, -math.inf, 1.5], "c": {"d": np.float32("nan"), "e": np.float64(2.0)},
               "f": np.array([1.0, np.inf]), "g": (np.int64(3), True, None, "x")}
    assert strict_json(io.json_line(payload)) == {"a": None, "b": [None, None, 1.5], "c": {"d": None, "e": 2.0},
                                                  "f": [1.0, None], "g": [3, True, None, "x"]}


def test_check_text_prints_zero_not_negative_zero(capsys: pytest.CaptureFixture[str], traj: Path) -> None:
    code, out, _ = cli_run(capsys, "check", "!in(0,1,0,1)", "--trajectory", str(traj))
    assert code == 0 and out.startswith("robustness: 0 ("), out


# ---- one prefix for every message; --help without reST markup ----


@pytest.mark.parametrize("argv, command, needle", [
    (["check", "F[0", "--trajectory", "{traj}"], "check", "position 3"),  # a ValueError
    (["check", "x[0] > 0"], "check", "--trajectory"),  # argparse
    (["solve", "x[0] > 0", "--milp-time-limit", "soon"], "solve", "invalid float"),
    (["run", "--seeds", "0"], "run", "--seeds must be >= 1"),  # a UsageError
    (["plot", "learning-curves", "--log", "/nonexistent/log.csv", "x", "--out", "o.png"], "plot learning-curves",
     "/nonexistent/log.csv"),
])
def test_every_error_starts_with_study_and_the_command(capsys: pytest.CaptureFixture[str], traj: Path,
                                                       argv: list[str], command: str, needle: str) -> None:
    refused(*cli_run(capsys, *[a.replace("{traj}", str(traj)) for a in argv]), command, needle)


def test_plain_text_strips_rest_markup() -> None:
    from study.options import plain_text

    assert plain_text("decay :data:`HARD_DECAY`, a :class:`~neural.model.ModelConfig`, e.g. ``study dataset``") == \
        "decay HARD_DECAY, a neural.model.ModelConfig, e.g. study dataset"


# ---- checkpoints, regions files and --early ----


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory: pytest.TempPathFactory) -> dict[int, Path]:
    """Untrained controllers with 1 and 3 hypotheses (only their number matters here)."""
    import torch

    from neural.checkpoint import save_checkpoint
    from neural.model import ModelConfig, STLController

    folder = tmp_path_factory.mktemp("ckpt")
    out = {}
    for k in (1, 3):
        torch.manual_seed(0)
        out[k] = folder / f"k{k}.pt"
        save_checkpoint(out[k], STLController(ModelConfig(encoder="tree", encoder_hidden=8, embed_dim=4, hypotheses=k)),
                        None, {})
    return out


@pytest.mark.parametrize("k, early, needle", [(3, "3", "below the 3 hypotheses in use"),
                                              (3, "99", "below the 3 hypotheses in use"),
                                              (1, "2", "needs a multi-hypothesis controller")])
def test_early_is_refused_unless_below_the_hypotheses_in_use(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                                              checkpoints: dict[int, Path], k: int, early: str,
                                                              needle: str) -> None:
    regions = tmp_path / "r.json"
    regions.write_text('{"A": [0, 1, 0, 1]}')
    for argv in (["evaluate", "--dataset", "data/dev.parquet"], ["control", "F[0,5] in(A)", "--regions", str(regions)]):
        refused(*cli_run(capsys, *argv, "--model", str(checkpoints[k]), "--early", early), argv[0], needle)


def test_a_directory_as_model_is_one_line(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    refused(*cli_run(capsys, "evaluate", "--model", str(tmp_path), "--dataset", "data/dev.parquet"), "evaluate",
            f"{tmp_path} is a directory, not a checkpoint file")


def test_a_regions_file_with_a_name_no_formula_can_use_is_refused(capsys: pytest.CaptureFixture[str],
                                                                  tmp_path: Path, traj: Path) -> None:
    for name in ("A b", "1A", "", "A-1"):
        regions = tmp_path / "r.json"
        regions.write_text(json.dumps({"B": [0, 1, 0, 1], name: [0, 1, 0, 1]}))
        refused(*cli_run(capsys, "check", "true", "--trajectory", str(traj), "--regions", str(regions)), "check",
                f"regions file {regions}: region name {name!r} cannot appear in a formula")
    regions.write_text(json.dumps({"_a1": [0, 1, 0, 1], "F": [1, 2, 1, 2]}))  # every word token is a NAME
    code, out, _ = cli_run(capsys, "check", "in(_a1) & !in(F)", "--trajectory", str(traj), "--regions", str(regions))
    assert code == 0, out


# ---- --plot: the suffix picks the format, and the output says where it went ----


def test_control_plot_writes_the_format_its_suffix_names(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                                         checkpoints: dict[int, Path]) -> None:
    regions = tmp_path / "r.json"
    regions.write_text('{"A": [0, 1, 0, 1]}')
    argv = ["control", "F[0,5] in(A)", "--model", str(checkpoints[1]), "--regions", str(regions)]
    for suffix, magic in ((".pdf", b"%PDF"), (".png", b"\x89PNG"), (".svg", b"<?xml")):
        plot = tmp_path / f"p{suffix}"
        code, out, _ = cli_run(capsys, *argv, "--plot", str(plot), "--json")
        assert code == 0 and strict_json(out)["plot"] == str(plot)
        assert plot.read_bytes().startswith(magic), suffix
    code, out, _ = cli_run(capsys, *argv, "--plot", str(tmp_path / "q.png"))
    assert code == 0 and out.strip().splitlines()[-1] == f"plot: {tmp_path / 'q.png'}"
    for bad in ("p.jpg", "p"):
        refused(*cli_run(capsys, *argv, "--plot", str(tmp_path / bad)), "control", "the suffix must be one of")
        assert not (tmp_path / bad).exists()


# ---- problem files: magnitudes, horizons; no numpy warning on the terminal ----


def test_a_huge_matrix_entry_is_refused_before_the_solver(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    problem = tmp_path / "big.json"
    problem.write_text(json.dumps({"system": {"kind": "linear", "A": [[1e300, 0], [0, 1]], "B": [[1, 0], [0, 1]],
                                              "u_min": [-1, -1], "u_max": [1, 1]}, "T": 10, "x0": [1, 0]}))
    refused(*cli_run(capsys, "solve", "F[0,5] in(0,1,0,1)", "--problem", str(problem)), "solve",
            "system.A[0][0] must be at most 1e+06 in magnitude")


def test_no_numpy_warning_reaches_the_terminal(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    import warnings

    huge = tmp_path / "huge.csv"
    huge.write_text("1.7e308,0,0\n1,1,0\n")  # q_x - x0 overflows
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        code, out, err = cli_run(capsys, "check", "in(-1.7e308,1,0,1)", "--trajectory", str(huge), "--json")
    assert code == 0 and strict_json(out) == {"robustness": -1.7e308}
    assert not [w for w in caught if issubclass(w.category, RuntimeWarning)] and "Warning" not in err


def test_solve_says_it_is_building_a_long_horizon(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    import oracle.certify
    from oracle.result import OracleResult, OracleStatus

    monkeypatch.setattr(oracle.certify, "certify", lambda *a, **k: OracleResult(OracleStatus.UNKNOWN, reason="stub"))
    for T, says in ((cli.LONG_BUILD_T, False), (cli.LONG_BUILD_T + 1, True)):
        problem = tmp_path / f"T{T}.json"
        problem.write_text(json.dumps({"system": {"kind": "double_integrator"}, "T": T}))
        code, out, err = cli_run(capsys, "solve", "F[0,5] in(0,1,0,1)", "--problem", str(problem), "--json")
        assert code == 0 and strict_json(out)["status"] == "unknown"
        assert (f"study solve: building the oracle's programs for T = {T}" in err) == says, err


# ---- horizons: check cuts windows, synthesis refuses, a dataset's row is named ----


def test_solve_refuses_a_long_horizon_and_says_check_cuts_windows(capsys: pytest.CaptureFixture[str],
                                                                  traj: Path) -> None:
    refused(*cli_run(capsys, "solve", "F[0,17] in(0,1,0,1)"), "solve",
            "formula horizon 17 exceeds the problem horizon T = 16 (synthesis needs horizon <= T; only study check "
            "cuts windows at a trajectory's end)")
    assert cli_run(capsys, "check", "F[0,17] in(0,1,0,1)", "--trajectory", str(traj))[0] == 0  # cut at step 1


def test_a_long_horizon_in_a_csv_dataset_names_the_file_and_row(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                                                checkpoints: dict[int, Path]) -> None:
    data = tmp_path / "long.csv"
    data.write_text('formula,regions\n"F[0,5] in(A)","{""A"": [0,1,0,1]}"\n"F[0,20] in(A)","{""A"": [0,1,0,1]}"\n')
    refused(*cli_run(capsys, "evaluate", "--model", str(checkpoints[1]), "--dataset", str(data)), "evaluate",
            f"dataset {data}, row 2: formula horizon 20 exceeds the problem horizon T = 16")


# ---- study train: defaults that do not depend on the directory; a refused run writes nothing ----


def test_train_outside_the_repository_reads_its_held_out_set(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                                             monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    code, out, err = cli_run(capsys, "train", "--iterations", "1", "--model", "tree", "--encoder-hidden", "8",
                             "--out", "run", "--json")
    assert code == 0, err
    assert strict_json(out)["finished"] and (tmp_path / "run" / "checkpoint.pt").exists()
    recorded = json.loads((tmp_path / "run" / "config.json").read_text())["train"]["eval_set"]
    assert Path(recorded) == io.REPO_ROOT / "data" / "dev.parquet"


@pytest.mark.parametrize("argv, needle", [
    (["--iterations", "0"], "--iterations must be >= 1 (0 only after an imitation phase"),
    (["--iterations", "-1"], "iterations must be positive"),
    (["--eval-set", "nothere.parquet"], "held-out set (eval_set): dataset nothere.parquet does not exist"),
    (["--eval-set", "{long}"], "does not fit the problem: formula horizon 20 exceeds"),
    (["--objective", "oracle", "--eval-set", "nothere.parquet"], "nothere.parquet does not exist"),
    (["--objective", "oracle", "--lr", "-1"], "lr and beta must be positive"),
    (["--objective", "oracle", "--demonstrations", "none.parquet"], "--demonstrations none.parquet does not exist"),
    (["--train-pool", "none.parquet"], "--train-pool none.parquet does not exist"),
    (["--init-from", "runs/none"], "--init-from runs/none does not exist"),
])
def test_a_refused_train_writes_nothing(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                        monkeypatch: pytest.MonkeyPatch, argv: list[str], needle: str) -> None:
    import oracle.dataset

    monkeypatch.setattr(oracle.dataset, "generate", lambda *a, **k: pytest.fail("demonstrations generated"))
    long = tmp_path / "long.csv"
    long.write_text('formula,regions\n"F[0,20] in(A)","{""A"": [0,1,0,1]}"\n')
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    refused(*cli_run(capsys, "train", *[a.replace("{long}", str(long)) for a in argv], "--out", "run"), "train",
            needle)
    assert list(work.iterdir()) == []


def test_train_says_where_generated_demonstrations_go(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    import oracle.dataset

    went = []

    def generate(cfg: Any, out: Path, **kw: Any) -> None:
        went.append(Path(out))
        raise ValueError("stopped here")  # the test stops before the oracle runs

    monkeypatch.setattr(oracle.dataset, "generate", generate)
    monkeypatch.chdir(tmp_path)
    code, out, err = cli_run(capsys, "train", "--objective", "oracle", "--demo-per-type", "3", "--out", "run")
    want = io.REPO_ROOT / "data" / "train_demos_3"
    assert code == 2 and went == [want] and err.splitlines() == [
        f"study train: the oracle's demonstrations (3 per type, seed 1) go to {want}.parquet (a complete set there "
        f"is reused)", "study train: stopped here"]
    assert list(tmp_path.iterdir()) == []


# ---- evaluate --refine shows its steps ----


def test_evaluate_refine_shows_a_progress_bar_on_a_terminal(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                                            monkeypatch: pytest.MonkeyPatch,
                                                            checkpoints: dict[int, Path]) -> None:
    import sys

    import pandas as pd

    data = tmp_path / "dev.csv"
    pd.read_parquet(io.repo_path("data/dev.parquet"))[["formula", "regions"]].head(4).to_csv(data, index=False)
    argv = ["evaluate", "--model", str(checkpoints[1]), "--dataset", str(data), "--refine", "5"]
    code, out, err = cli_run(capsys, *argv)
    assert code == 0 and "refining" not in err  # not a terminal: no bar
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True)
    code, out, err = cli_run(capsys, *argv)
    assert code == 0 and "refining" in err and "5/5" in err, err
    code, out, err = cli_run(capsys, *argv, "--json")
    assert code == 0 and "refining" not in err and strict_json(out)["refine_steps"] == 5


def test_repo_paths_are_the_same_file_wherever_the_command_runs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(io.REPO_ROOT)  # at the root: the text runs have always recorded
    assert io.repo_path("data/dev.parquet") == Path("data/dev.parquet")
    monkeypatch.chdir(tmp_path)
    assert io.repo_path("data/dev.parquet") == io.REPO_ROOT / "data" / "dev.parquet"
    assert Path(io.problem_data_path("p/lin.json", "data/test_main")) == io.REPO_ROOT / "data" / "lin" / "test_main"
