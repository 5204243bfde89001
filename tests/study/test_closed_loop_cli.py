"""study evaluate --closed-loop: common random numbers, the JSON per controller, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

import study.closed_loop as cl
from control.uncertainty import Disturbance
from neural.checkpoint import save_checkpoint
from neural.model import ModelConfig, STLController
from study.cli import main

REPO = Path(__file__).parents[2]


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path]:
    d = tmp_path_factory.mktemp("closed_loop")
    torch.manual_seed(0)
    save_checkpoint(d / "m.pt", STLController(ModelConfig(encoder="tree", encoder_hidden=16, embed_dim=8, hypotheses=2)),
                    None, {})
    pd.read_parquet(REPO / "data" / "dev.parquet").iloc[:3].to_parquet(d / "set.parquet")
    (d / "noisy.json").write_text(json.dumps({"system": {"kind": "unicycle"}, "T": 16, "x0": [0, 0, 0],
                                              "workspace": [0, 5, 0, 5],
                                              "disturbance": {"kind": "gaussian", "std": [0.15, 0.15, 0.0]}}))
    return d / "m.pt", d / "set.parquet", d / "noisy.json"


def test_draws_depend_only_on_the_seed_pair_and_episode() -> None:
    dist = Disturbance("gaussian", (0.1, 0.2, 0.0))
    cfg = cl.ClosedLoopConfig(episodes=3, seed=5)
    a, b = cl.draws(dist, 4, 16, 3, cfg), cl.draws(dist, 2, 16, 3, cfg)
    np.testing.assert_array_equal(a[:2], b)  # pair i's draws do not depend on how many pairs there are
    assert not np.allclose(a[0, 0], a[0, 1]) and (a[..., 2] == 0).all()
    assert not np.allclose(a, cl.draws(dist, 4, 16, 3, cl.ClosedLoopConfig(episodes=3, seed=6)))
    np.testing.assert_array_equal(cl.draws(dist, 4, 16, 3, cl.ClosedLoopConfig(episodes=3, scale=0)), 0)


def test_every_controller_sees_the_same_draws(files, monkeypatch: pytest.MonkeyPatch, capsys) -> None:
    ckpt, data, noisy = files
    seen: dict[str, list[np.ndarray]] = {}
    for name in ("feedback", "reselect"):
        real = getattr(cl, name)

        def spy(model, fs, rs, x0, noise, k, real=real, name=name, **kw):
            seen.setdefault(name, []).append(np.array(noise))
            return real(model, fs, rs, x0, noise, k, **kw)
        monkeypatch.setattr(cl, name, spy)
    real_mpc, real_rollout = cl._mpc_pair, cl.rollout
    monkeypatch.setattr(cl, "_mpc_pair", lambda task: seen.setdefault("mpc", []).append(task[5]) or real_mpc(task))
    monkeypatch.setattr(cl, "rollout", lambda s, u, x0, w: seen.setdefault("open_loop", []).append(w) or real_rollout(s, u, x0, w))
    assert main(["evaluate", "--model", str(ckpt), "--dataset", str(data), "--problem", str(noisy), "--closed-loop",
                 "--episodes", "2", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == {"feedback", "reselect", "open_loop", "mpc"}
    for v in out.values():
        assert set(v) >= {"success_rate", "mean_robustness", "step_ms_median", "step_ms_p99"} and v["episodes"] == 6
    batched = seen["feedback"][0]  # pairs x episodes rows, then the timed batch-1 episodes
    np.testing.assert_array_equal(batched, seen["reselect"][0])
    np.testing.assert_array_equal(batched, seen["open_loop"][0])
    np.testing.assert_array_equal(batched, np.concatenate(seen["mpc"]))
    assert np.abs(batched).max() > 0


def test_the_hybrid_falls_back_to_the_mpc_on_the_steps_it_names(files, capsys) -> None:
    ckpt, data, noisy = files
    base = ["evaluate", "--model", str(ckpt), "--dataset", str(data), "--problem", str(noisy), "--closed-loop",
            "--episodes", "1", "--json", "--controllers"]
    assert main([*base, "reselect,hybrid,mpc", "--hybrid-margin=-1e9"]) == 0
    never = json.loads(capsys.readouterr().out)
    assert never["hybrid"]["fallback_share"] == 0.0
    assert never["hybrid"]["success_rate"] == never["reselect"]["success_rate"]  # no fallback: reselect itself
    assert main([*base, "hybrid,mpc", "--hybrid-margin", "1e9"]) == 0
    always = json.loads(capsys.readouterr().out)
    assert always["hybrid"]["fallback_share"] == 1.0
    assert set(always["hybrid"]) >= {"success_rate", "mean_robustness", "step_ms_median", "step_ms_p99", "step_ms_mean"}


@pytest.mark.parametrize("bad, match", [
    (["--episodes", "0"], "--episodes"), (["--disturbance-scale", "-1"], "--disturbance-scale"),
    (["--disturbance-scale", "nan"], "--disturbance-scale"), (["--controllers", "feedback,pid"], "unknown controllers"),
    (["--reselect-keep", "0"], "keep must be a positive integer"),
    (["--hybrid-margin", "nan"], "hybrid margin"),
    ([], "no disturbance"),  # the checkpoint's problem has none, and no --problem gives one
])
def test_bad_input_is_one_line(files, bad: list[str], match: str, capsys) -> None:
    ckpt, data, _ = files
    assert main(["evaluate", "--model", str(ckpt), "--dataset", str(data), "--closed-loop", *bad]) == 2
    err = capsys.readouterr().err.strip()
    assert match in err and "\n" not in err


def test_a_plant_of_another_system_is_refused(files, tmp_path: Path, capsys) -> None:
    ckpt, data, _ = files
    other = tmp_path / "di.json"
    other.write_text(json.dumps({"system": {"kind": "double_integrator"}, "T": 16,
                                 "disturbance": {"kind": "uniform", "bound": [0.1, 0.1, 0, 0]}}))
    assert main(["evaluate", "--model", str(ckpt), "--dataset", str(data), "--problem", str(other), "--closed-loop"]) == 2
    assert "differs from the checkpoint's problem" in capsys.readouterr().err
