"""Executors: a Ray cluster gives the same dataset and the same trained weights as local runs."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pandas as pd
import pytest
import torch

from oracle.dataset import DatasetConfig, generate
from study.executor import RayExecutor, executor_width, make_executor
from study.presets import PRESETS
from study.training import train_one, training_runs

ray = pytest.importorskip("ray")

CFG = DatasetConfig(groups="extra", per_group=2, seed=7)


def _frames(out: Path) -> tuple[pd.DataFrame, pd.DataFrame]:
    drop = ["solve_time_s"]  # wall time is the only thing allowed to differ
    return (pd.read_parquet(out.with_suffix(".parquet")).drop(columns=drop),
            pd.read_parquet(out.with_name(out.name + ".attempts.parquet")).drop(columns=drop))


def test_bad_executor_choices_are_refused() -> None:
    with pytest.raises(ValueError, match="unknown executor"):
        make_executor("slurm")
    with pytest.raises(ValueError, match="--address needs --executor ray"):
        make_executor("local", 2, address="127.0.0.1:6379")
    with pytest.raises(ValueError, match="workers must be >= 1"):
        make_executor("local", 0)


def test_unreachable_cluster_is_one_clear_error() -> None:
    with pytest.raises(ValueError, match="cannot reach the Ray cluster at 127.0.0.1:1"):
        RayExecutor(address="127.0.0.1:1")
    assert not ray.is_initialized()
    with pytest.raises(ValueError, match="HOST:PORT or auto"):
        RayExecutor(address="nowhere")


@pytest.fixture(scope="module")
def pool():
    ex = make_executor("ray", 2)
    assert isinstance(ex, RayExecutor) and executor_width(ex, 1) == 2
    yield ex
    ex.shutdown()
    assert not ray.is_initialized()


@pytest.mark.ray
def test_ray_dataset_equals_local(pool: RayExecutor, tmp_path: Path) -> None:
    local, dist = tmp_path / "local", tmp_path / "ray"
    generate(CFG, local, workers=1, progress=False)
    manifest = generate(CFG, dist, workers=executor_width(pool, 1), progress=False, executor=pool)
    assert manifest["complete"]
    for a, b in zip(_frames(local), _frames(dist)):
        pd.testing.assert_frame_equal(a, b)


@pytest.mark.ray
def test_ray_training_sweep_equals_local(pool: RayExecutor, tmp_path: Path) -> None:
    cfg = dataclasses.replace(PRESETS["tiny"], iterations=4, eval_every=2, models=("seq", "gnn_attn"),
                              oracle_guided=())
    eval_set = str(Path(__file__).resolve().parents[2] / "data" / "dev.parquet")
    runs = training_runs(cfg)
    local = [train_one((r, cfg, str(tmp_path / "local" / r["name"]), eval_set)) for r in runs]
    dist = list(pool.map(train_one, [(r, cfg, str(tmp_path / "ray" / r["name"]), eval_set) for r in runs]))
    assert [d["name"] for d in dist] == [r["name"] for r in runs] and all(d["finished"] for d in dist)
    for a, b in zip(local, dist):
        wa = torch.load(a["checkpoint"], weights_only=True)["weights"]
        wb = torch.load(b["checkpoint"], weights_only=True)["weights"]
        assert wa.keys() == wb.keys() and all(torch.equal(wa[k], wb[k]) for k in wa)
        assert a["last_eval"]["success_rate"] == b["last_eval"]["success_rate"]


@pytest.mark.ray
def test_ray_mpc_episodes_equal_local(pool: RayExecutor) -> None:
    """The closed loop's MPC pairs on Ray give what they give here (a budget IPOPT never reaches)."""
    from control.problem import ControlProblem
    from control.uncertainty import Disturbance
    from neural.data import load_specs
    from oracle.mpc import MPCConfig
    from study.closed_loop import ClosedLoopConfig, evaluate_closed_loop, plans_of

    specs = load_specs(Path(__file__).resolve().parents[2] / "data" / "dev.parquet").take([0, 7, 40])
    plant = ControlProblem(disturbance=Disturbance("gaussian", (0.2, 0.2, 0.0)))
    cfg = ClosedLoopConfig(episodes=2, controllers=("mpc",), mpc=MPCConfig(step_budget_s=30.0))
    here = evaluate_closed_loop(None, specs, plant, cfg, plans=plans_of(specs.frame))["mpc"]
    there = evaluate_closed_loop(None, specs, plant, cfg, plans=plans_of(specs.frame),
                                 mapper=lambda fn, tasks: list(pool.map(fn, tasks)))["mpc"]
    assert {k: here[k] for k in ("success_rate", "mean_robustness", "episodes")} == \
        {k: there[k] for k in ("success_rate", "mean_robustness", "episodes")}
