"""The `study` CLI: exit codes, one-line errors, JSON output (run as a real subprocess)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import stl
from control.systems import Unicycle, rollout
from specs.spec import Spec, spec_list

STUDY = [sys.executable, "-m", "study.cli"]


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*STUDY, *args], capture_output=True, text=True, timeout=120)


@pytest.fixture()
def files(tmp_path: Path) -> dict[str, Path]:
    states = np.array([[0, 0, 0], [1, 1, 0.3], [2, 2.2, 0.1], [2.5, 3.0, 0.0]])
    traj = tmp_path / "traj.csv"
    traj.write_text("qx,qy,theta\n" + "\n".join(",".join(map(str, r)) for r in states) + "\n")
    bare = tmp_path / "bare.csv"
    bare.write_text("\n".join(",".join(map(str, r)) for r in states) + "\n")
    regions = tmp_path / "regions.json"
    regions.write_text(json.dumps({"A": [0.5, 1.5, 0.5, 1.5], "B": [2, 3, 2.5, 3.5]}))
    return {"traj": traj, "bare": bare, "regions": regions, "states": states}  # type: ignore[dict-item]


def test_check_json_matches_library(files: dict) -> None:
    formula = "F[0,3] in(A) & F[2,3] in(B)"
    out = run("check", formula, "--trajectory", str(files["traj"]), "--regions", str(files["regions"]), "--json")
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout)
    want = stl.robustness(stl.parse(formula), files["states"], json.loads(files["regions"].read_text()))
    assert set(got) == {"robustness"}
    assert got["robustness"] == pytest.approx(want)
    assert out.stdout.count("\n") == 1


def test_check_header_optional(files: dict) -> None:
    a = run("check", "G[0,3] x[0] >= 0", "--trajectory", str(files["traj"]), "--json")
    b = run("check", "G[0,3] x[0] >= 0", "--trajectory", str(files["bare"]), "--json")
    assert a.returncode == b.returncode == 0
    assert json.loads(a.stdout) == json.loads(b.stdout) == {"robustness": 0.0}


@pytest.mark.parametrize(
    "args, needle",
    [
        (["check", "F[0,2 in(A)", "--trajectory", "{traj}"], "position"),
        (["check", "F[0,2] in(Z)", "--trajectory", "{traj}", "--regions", "{regions}"], "unknown region 'Z'"),
        (["check", "x[7] > 0", "--trajectory", "{traj}"], "state component 7"),
        (["check", "x[0] > 0", "--trajectory", "/nonexistent/t.csv"], "cannot read trajectory"),
        (["check", "x[0] > 0", "--trajectory", "{regions}"], "trajectory"),
        (["check", "x[0] > 0"], "--trajectory"),
        (["nonsense"], "invalid choice"),
        (["run", "--preset", "tiny", "--refine-starts", "0", "--out", "/nonexistent/study"], "starts"),
        (["run", "--preset", "tiny", "--refine-starts", "65", "--out", "/nonexistent/study"], "1..64"),
    ],
)
def test_bad_input_exits_2_with_one_line(files: dict, args: list[str], needle: str) -> None:
    args = [a.format(**{k: str(v) for k, v in files.items() if isinstance(v, Path)}) for a in args]
    out = run(*args)
    assert out.returncode == 2
    assert out.stdout == ""
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1, out.stderr
    assert needle in lines[0]
    assert "Traceback" not in out.stderr


def test_bad_trajectory_values(tmp_path: Path) -> None:
    traj = tmp_path / "nan.csv"
    traj.write_text("0,0,0\n1,nan,0\n")
    out = run("check", "x[0] > 0", "--trajectory", str(traj))
    assert out.returncode == 2 and "NaN" in out.stderr
    ragged = tmp_path / "ragged.csv"
    ragged.write_text("0,0,0\n1,1\n")
    out = run("check", "x[0] > 0", "--trajectory", str(ragged))
    assert out.returncode == 2 and "columns" in out.stderr


def test_help_for_every_command() -> None:
    for cmd in ([], ["check"], ["solve"], ["dataset"], ["train"], ["evaluate"], ["control"], ["run"]):
        out = run(*cmd, "--help")
        assert out.returncode == 0 and "usage" in out.stdout.lower()


def test_solve_json_is_only_json_and_matches_witness(tmp_path: Path) -> None:
    regions = {"A": [3.0, 4.0, 3.0, 4.0], "B": [1.0, 2.0, 1.0, 2.0]}
    path = tmp_path / "r.json"
    path.write_text(json.dumps(regions))
    out = run("solve", "F[0,16] in(B) & F[5,16] in(A)", "--regions", str(path), "--json")
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout)  # solver banners must not reach stdout
    assert got["status"] == "feasible"
    assert {"status", "robustness", "solve_time_s", "controls", "states"} <= set(got)
    states = rollout(Unicycle(), np.array(got["controls"]))
    rho = stl.robustness(stl.parse("F[0,16] in(B) & F[5,16] in(A)"), states, regions)
    assert rho > 0 and rho == pytest.approx(got["robustness"], abs=1e-9)


def test_solve_proves_infeasible_and_rejects_long_horizon(tmp_path: Path) -> None:
    path = tmp_path / "r.json"
    path.write_text(json.dumps({"A": [3.0, 4.0, 3.0, 4.0]}))
    out = run("solve", "G[0,2] in(A)", "--regions", str(path), "--json")
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout)
    assert got["status"] == "infeasible" and got["upper_bound"] <= 0
    out = run("solve", "F[0,17] in(A)", "--regions", str(path))
    assert out.returncode == 2 and "horizon 17" in out.stderr and len(out.stderr.strip().splitlines()) == 1
    out = run("solve", "G[0,2] in(A)", "--regions", str(path), "--milp-time-limit", "0")
    assert out.returncode == 2 and "--milp-time-limit: time_limit_s must be a positive" in out.stderr and len(out.stderr.strip().splitlines()) == 1


@pytest.mark.e2e
def test_dataset_command_writes_set_and_manifest(tmp_path: Path) -> None:
    out = tmp_path / "dev"
    proc = run("dataset", "--set", "dev", "--per-group", "1", "--workers", "1", "--out", str(out), "--json")
    assert proc.returncode == 0, proc.stderr
    got = json.loads(proc.stdout)
    assert got["manifest"]["complete"] and got["manifest"]["counts"]["certified"] == 22
    assert set(got["feasibility_rates"]) == {f"row{i:02d}" for i in range(1, 20)} | {"T'1", "T'2", "T'3"}
    import pandas as pd

    df = pd.read_parquet(out.with_suffix(".parquet"))
    assert {"formula", "regions", "template", "variant", "type", "status", "robustness", "upper_bound",
            "controls", "states", "solve_time_s", "seed"} <= set(df.columns)
    bad = run("dataset", "--workers", "0", "--out", str(tmp_path / "x"))
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1


@pytest.mark.e2e
def test_train_evaluate_control_end_to_end(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    proc = run("train", "--model", "seq_attn", "--iterations", "4", "--eval-every", "2", "--out", str(run_dir), "--json")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    ckpt = summary["checkpoint"]
    assert summary["finished"] and Path(ckpt).exists()
    ev = run("evaluate", "--model", ckpt, "--dataset", "data/dev.parquet", "--json")
    assert ev.returncode == 0, ev.stderr
    got = json.loads(ev.stdout)
    assert got["n"] == 110 and 0 <= got["success_rate"] <= 1 and got["per_template"]
    regions = tmp_path / "r.json"
    regions.write_text(json.dumps({"A": [2.0, 3.5, 0.5, 2.0]}))
    png = tmp_path / "traj.png"
    ctl = run("control", "F[0,16] in(A)", "--model", ckpt, "--regions", str(regions), "--adapt", "--plot", str(png), "--json")
    assert ctl.returncode == 0, ctl.stderr
    res = json.loads(ctl.stdout)
    states = np.array(res["states"])
    assert states.shape == (17, 3) and png.stat().st_size > 0
    assert res["robustness"] == pytest.approx(stl.robustness(stl.parse("F[0,16] in(A)"), states, {"A": [2.0, 3.5, 0.5, 2.0]}))
    bad = run("evaluate", "--model", str(regions), "--dataset", "data/dev.parquet")
    assert bad.returncode == 2 and "checkpoint" in bad.stderr and len(bad.stderr.strip().splitlines()) == 1
    refined = run("evaluate", "--model", ckpt, "--dataset", "data/dev.parquet", "--refine", "5", "--json")
    assert refined.returncode == 0, refined.stderr
    ref = json.loads(refined.stdout)
    assert ref["refine_steps"] == 5 and ref["network_success_rate"] == pytest.approx(got["success_rate"], abs=0.02)
    assert ref["mean_robustness"] > got["mean_robustness"]
    ctl = run("control", "F[0,16] in(A)", "--model", ckpt, "--regions", str(regions), "--refine", "40", "--json")
    assert ctl.returncode == 0, ctl.stderr
    res = json.loads(ctl.stdout)
    assert res["refine_steps"] == 40 and res["satisfied"]
    states = rollout(Unicycle(), np.array(res["controls"]))  # the reported controls give the reported rollout
    np.testing.assert_allclose(states, np.array(res["states"]), atol=1e-9)
    bad = run("control", "F[0,16] in(A)", "--model", ckpt, "--regions", str(regions), "--refine", "-1")
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1 and "refinement" in bad.stderr


# ------------------------------------------------ study train's generated options ----


def _train_fields() -> tuple[list, list]:
    from study.options import train_fields

    return train_fields()


def test_every_config_field_is_a_train_option_with_its_docstring_and_default(monkeypatch: pytest.MonkeyPatch) -> None:
    import contextlib
    import dataclasses
    import io

    from neural.model import ModelConfig
    from neural.train_config import TrainConfig
    from study import options
    from study.cli import main

    train_fields, model_fields = _train_fields()
    assert [f.name for f in train_fields] == [f.name for f in dataclasses.fields(TrainConfig)]
    assert [f.name for f in model_fields] == [f.name for f in dataclasses.fields(ModelConfig)
                                              if f.name not in ("encoder", "attention")]
    defaults = {f.name: f.default for c in (TrainConfig, ModelConfig) for f in dataclasses.fields(c)}
    # the source read right (a default that is not a literal, e.g. float(HORIZON), is left to the dataclass)
    assert all(f.default is options.NO_DEFAULT or f.default == defaults[f.name] for f in train_fields + model_fields)
    monkeypatch.setenv("COLUMNS", "100000")  # one line per option: each help text whole
    with contextlib.redirect_stdout(io.StringIO()) as out, pytest.raises(SystemExit):
        main(["train", "--help"])
    text = out.getvalue()
    for f in train_fields + model_fields:
        assert f"--{f.name.replace('_', '-')}" in text and f.doc and options.plain_text(f.doc) in text, f.name
    assert "``" not in text and ":data:`" not in text and ":class:`" not in text  # no reST markup in --help
    for option in ("--imitation-lr", "--imitation-batch", "--threads", "--model NAME", "--encoder-hidden N",
                   "--time-input", "--demo-per-type", "--workers", "--out", "--json"):
        assert option in text


def test_train_options_convert_by_annotation_and_only_given_ones_reach_the_config() -> None:
    from study import options
    from study.cli import build_parser

    train_fields, model_fields = _train_fields()
    args = build_parser().parse_args(["train", "--imitation-lr", "0.01", "--lr-final", "none", "--rho-cap", "0.5",
                                      "--threads", "2", "--eval-set", "x.parquet", "--time-input",
                                      "--decoder-hidden", "64"])
    assert options.given(args, train_fields) == {"imitation_lr": 0.01, "lr_final": None, "rho_cap": 0.5,
                                                 "threads": 2, "eval_set": "x.parquet"}
    assert options.given(args, model_fields) == {"time_input": True, "decoder_hidden": 64}
    assert args.model == "tree_attn" and args.demo_per_type == 40 and args.out is None


def test_a_new_dataclass_field_becomes_an_option(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import argparse

    from study import options

    (tmp_path / "fresh_config.py").write_text('''from dataclasses import dataclass, field


@dataclass(frozen=True)
class Fresh:
    """A config."""

    width: int = 3
    """how wide"""
    scale: float | None = None
    """how much (None: as it is)"""
    name: str = "a"
    """what it is called"""
    tags: list = field(default_factory=list)
    flag: bool = True
    """on or off"""
''')
    monkeypatch.syspath_prepend(str(tmp_path))
    fields = options.field_docs("fresh_config", "Fresh")
    assert [(f.name, f.annotation, f.doc) for f in fields][:2] == [("width", "int", "how wide"),
                                                                  ("scale", "float | None", "how much (None: as it is)")]
    with pytest.raises(TypeError, match="tags"):  # a type with no conversion is an error, not a silent str
        options.add_options(argparse.ArgumentParser(), fields)
    fields = [f for f in fields if f.name != "tags"]
    parser = argparse.ArgumentParser()
    options.add_options(parser, fields)
    assert options.given(parser.parse_args([]), fields) == {}
    got = options.given(parser.parse_args(["--width", "5", "--scale", "2.5", "--name", "b", "--no-flag"]), fields)
    assert got == {"width": 5, "scale": 2.5, "name": "b", "flag": False}
    assert "how wide (default 3)" in parser.format_help()


@pytest.mark.parametrize("option, value", [("--imitation-batch", "0"), ("--threads", "0"), ("--imitation-lr", "inf"),
                                           ("--imitation-mode", "other"), ("--decoder-layers", "0"),
                                           ("--iterations", "1.5"), ("--time-scale", "-1")])
def test_bad_train_values_exit_2_with_one_line(tmp_path: Path, option: str, value: str) -> None:
    import contextlib
    import io

    from study.cli import main

    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()) as out:
        code = main(["train", "--model", "seq", option, value, "--out", str(tmp_path / "never")])
    assert code == 2 and out.getvalue() == "" and len(err.getvalue().strip().splitlines()) == 1, err.getvalue()
    assert not (tmp_path / "never").exists()


def test_plot_learning_curves_redraws_a_figure(tmp_path: Path) -> None:
    logs = Path(__file__).resolve().parents[2] / "results" / "learning_curves"
    png = tmp_path / "curves.png"
    proc = run("plot", "learning-curves", "--log", str(logs / "tree_attn_paper.log.csv"), "paper",
               "--log", str(logs / "tree_attn_oracle.log.csv"), "oracle-guided", "--out", str(png), "--json")
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout) == {"out": str(png), "curves": 2} and png.stat().st_size > 0
    bad = run("plot", "learning-curves", "--log", str(tmp_path / "none.csv"), "x", "--out", str(png))
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1 and "none.csv" in bad.stderr


@pytest.mark.e2e
def test_evaluate_and_control_use_every_hypothesis_or_the_first_k(tmp_path: Path) -> None:
    """A multi-hypothesis checkpoint: all K by default, the chosen one reported; --hypotheses 1 is hypothesis 0."""
    import torch

    from neural.checkpoint import save_checkpoint
    from neural.data import load_specs
    from neural.model import ModelConfig, STLController
    from neural.propose import propose

    torch.manual_seed(0)
    model = STLController(ModelConfig(encoder="tree", encoder_hidden=16, embed_dim=8, hypotheses=3))
    ckpt = tmp_path / "k3.pt"
    save_checkpoint(ckpt, model, None, {})
    data = tmp_path / "dev.csv"
    import pandas as pd

    pd.read_parquet("data/dev.parquet")[["formula", "regions", "type"]].head(12).to_csv(data, index=False)
    specs = load_specs(data)
    expect = propose(model, spec_list(specs.formulas, specs.regions))
    out = run("evaluate", "--model", str(ckpt), "--dataset", str(data), "--json")
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout)
    assert got["hypotheses"] == 3 and got["n"] == 12
    assert got["mean_robustness"] == pytest.approx(float(expect.robustness.mean()), abs=1e-5)
    assert sum(got["hypothesis_shares"].values()) == pytest.approx(1.0)
    zero = json.loads(run("evaluate", "--model", str(ckpt), "--dataset", str(data), "--json", "--hypotheses", "1").stdout)
    assert zero["hypothesis_shares"] == {"0": 1.0}
    assert zero["mean_robustness"] == pytest.approx(float(expect.all_robustness[:, 0].mean()), abs=1e-5)
    regions = tmp_path / "r.json"
    regions.write_text(json.dumps(specs.regions[0]))
    ctl = run("control", str(specs.formulas[0]), "--model", str(ckpt), "--regions", str(regions), "--json")
    assert ctl.returncode == 0, ctl.stderr
    c = json.loads(ctl.stdout)
    assert c["hypothesis"] == int(expect.chosen[0]) and len(c["hypothesis_robustness"]) == 3
    assert c["robustness"] == pytest.approx(max(c["hypothesis_robustness"]))
    for bad in ("0", "4", "x"):
        res = run("evaluate", "--model", str(ckpt), "--dataset", str(data), "--hypotheses", bad)
        assert res.returncode == 2 and res.stderr.count("\n") == 1 and "hypotheses" in res.stderr
    # --early E: the first E, all K only where they fail: the same successes as all K
    staged = propose(model, spec_list(specs.formulas, specs.regions), early=1)
    ear = json.loads(run("evaluate", "--model", str(ckpt), "--dataset", str(data), "--json", "--early", "1").stdout)
    assert ear["early"] == 1 and ear["success_rate"] == pytest.approx(got["success_rate"])
    assert ear["mean_robustness"] == pytest.approx(float(staged.robustness.mean()), abs=1e-5)
    ctl1 = json.loads(run("control", str(specs.formulas[0]), "--model", str(ckpt), "--regions", str(regions), "--json",
                          "--early", "1").stdout)
    assert (ctl1["hypothesis_robustness"][1:] == [None, None]) == bool(staged.all_robustness[0, 0] > 0)
    for bad in (["--early", "0"], ["--early", "1", "--refine", "5"]):
        res = run("evaluate", "--model", str(ckpt), "--dataset", str(data), *bad)
        assert res.returncode == 2 and res.stderr.count("\n") == 1 and "early" in res.stderr, res.stderr
    # --samples S: S more hypotheses drawn around the learned ones; never worse, reported as K + S
    wide = json.loads(run("evaluate", "--model", str(ckpt), "--dataset", str(data), "--json", "--samples", "5").stdout)
    assert wide["hypotheses"] == 8 and wide["samples"] == 5 and wide["mean_robustness"] >= got["mean_robustness"] - 1e-6
    ctl = json.loads(run("control", str(specs.formulas[0]), "--model", str(ckpt), "--regions", str(regions), "--json",
                         "--samples", "5").stdout)
    assert len(ctl["hypothesis_robustness"]) == 8 and ctl["robustness"] >= c["robustness"] - 1e-6
    for bad in (["--samples", "-1"], ["--samples", "99"], ["--samples", "2", "--hypotheses", "1"]):
        res = run("evaluate", "--model", str(ckpt), "--dataset", str(data), *bad)
        assert res.returncode == 2 and res.stderr.count("\n") == 1 and "samples" in res.stderr, res.stderr
    # --refine-starts N: the N best proposals refined side by side, the best kept and its hypothesis reported
    from neural.refine import RefineConfig, refine

    ref = refine(model, [Spec(specs.formulas[0], specs.regions[0])], RefineConfig(steps=10, starts=3))
    ctl = json.loads(run("control", str(specs.formulas[0]), "--model", str(ckpt), "--regions", str(regions), "--json",
                         "--refine", "10", "--refine-starts", "3").stdout)
    assert ctl["robustness"] == pytest.approx(float(ref.robustness[0]), abs=1e-6)
    assert ctl["refined_hypothesis"] == int(ref.hypothesis[0]) and ctl["hypothesis"] == int(expect.chosen[0])
    ev = json.loads(run("evaluate", "--model", str(ckpt), "--dataset", str(data), "--json", "--refine", "10",
                        "--refine-starts", "3").stdout)
    one = json.loads(run("evaluate", "--model", str(ckpt), "--dataset", str(data), "--json", "--refine", "10").stdout)
    assert ev["mean_robustness"] >= one["mean_robustness"] - 1e-6
    for bad in (["--refine", "10", "--refine-starts", "0"], ["--refine-starts", "3"]):  # the latter: no --refine
        res = run("evaluate", "--model", str(ckpt), "--dataset", str(data), *bad)
        assert res.returncode == 2 and res.stderr.count("\n") == 1 and "starts" in res.stderr, res.stderr
