"""Training schedules: phases as data, run and resumed as one run, equal to the chain of runs they replace."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
import torch

from neural.checkpoint import load_checkpoint
from neural.model import ModelConfig
from neural.schedule import (
    Schedule,
    check_schedule,
    load_schedule,
    named_schedules,
    phase_dirs,
    schedule_from_dict,
    train_schedule,
)
from neural.train import train
from neural.train_config import TrainConfig

DEV = "data/dev.parquet"
MODEL = ModelConfig(encoder="seq", attention=True, encoder_hidden=32, embed_dim=16, hypotheses=2,
                    hypothesis_dim=4)
BASE = TrainConfig(eval_set=DEV, seed=3, eval_every=4, checkpoint_every=3, iterations=99)
SPEC = {"name": "three", "train": {"lr": 3e-3},
        "phases": [{"name": "warm", "iterations": 6},
                   {"name": "hot", "seed_offset": 10, "iterations": 9, "beta_start": 10, "beta_end": 30,
                    "lr_final": 1e-4},
                   {"name": "cool", "seed_offset": 20, "iterations": 5, "lr": 1e-3, "beta_start": 30,
                    "beta_end": 30, "specs_per_variant": 2}]}


def _weights(path: Path) -> dict[str, torch.Tensor]:
    return load_checkpoint(path)[0].state_dict()


def _equal(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("schedule") / "run"
    train_schedule(MODEL, BASE, schedule_from_dict(SPEC), out, progress=False)
    return out


def test_a_schedule_gives_the_weights_of_the_chain_of_runs_it_replaces(uninterrupted: Path, tmp_path: Path) -> None:
    previous = None
    for phase in SPEC["phases"]:
        kw = {"lr": 3e-3, **{k: v for k, v in phase.items() if k not in ("name", "seed_offset")}}
        cfg = dataclasses.replace(BASE, **kw, seed=BASE.seed + phase.get("seed_offset", 0), init_from=previous)
        train(MODEL, cfg, tmp_path / phase["name"], progress=False)
        previous = str(tmp_path / phase["name"])
    assert _equal(_weights(uninterrupted / "checkpoint.pt"), _weights(tmp_path / "cool" / "checkpoint.pt"))


def test_each_phase_runs_as_configured_from_the_last_ones_weights(uninterrupted: Path) -> None:
    dirs = phase_dirs(schedule_from_dict(SPEC), uninterrupted)
    assert [d.name for d in dirs] == ["1_warm", "2_hot", "3_cool"]
    cfgs = [json.loads((d / "config.json").read_text())["train"] for d in dirs]
    assert [c["iterations"] for c in cfgs] == [6, 9, 5] and [c["seed"] for c in cfgs] == [3, 13, 23]
    assert [c["lr"] for c in cfgs] == [3e-3, 3e-3, 1e-3] and cfgs[1]["beta_end"] == 30 and cfgs[2]["specs_per_variant"] == 2
    assert cfgs[0]["init_from"] is None and [Path(c["init_from"]).name for c in cfgs[1:]] == ["1_warm", "2_hot"]
    log = pd.read_csv(uninterrupted / "log.csv")
    assert log.groupby("schedule_phase", sort=False).iteration.max().to_dict() == {"warm": 6, "hot": 9, "cool": 5}
    assert log.beta[log.schedule_phase == "hot"].is_monotonic_increasing
    assert _equal(_weights(uninterrupted / "checkpoint.pt"), _weights(dirs[-1] / "checkpoint.pt"))


@pytest.mark.parametrize("stop", [4, 11, 15])  # inside the first phase, inside the second, at its end
def test_a_schedule_stopped_anywhere_resumes_to_the_same_weights(uninterrupted: Path, tmp_path: Path, stop: int) -> None:
    part = train_schedule(MODEL, BASE, schedule_from_dict(SPEC), tmp_path, progress=False, stop_after=stop)
    assert not part["finished"] and not (tmp_path / "checkpoint.pt").exists()
    done = train_schedule(MODEL, BASE, schedule_from_dict(SPEC), tmp_path, progress=False)
    assert done["finished"] and [p["schedule_phase"] for p in done["phases"]] == ["warm", "hot", "cool"]
    assert _equal(_weights(uninterrupted / "checkpoint.pt"), _weights(tmp_path / "checkpoint.pt"))
    again = train_schedule(MODEL, BASE, schedule_from_dict(SPEC), tmp_path, progress=False)  # finished: nothing runs
    assert sum(p["steps_run"] for p in again["phases"]) == 0


def test_a_directory_of_another_schedule_or_scale_is_refused(uninterrupted: Path) -> None:
    other = dict(SPEC, phases=SPEC["phases"][:2])
    with pytest.raises(ValueError, match="another schedule"):
        train_schedule(MODEL, BASE, schedule_from_dict(other), uninterrupted, progress=False)
    with pytest.raises(ValueError, match="another schedule"):
        train_schedule(MODEL, BASE, schedule_from_dict(SPEC), uninterrupted, scale=2, progress=False)


@pytest.mark.parametrize("change, message", [
    ({"phases": []}, "non-empty"),
    ({"phases": [{"name": "a", "iterations": 5}, {"name": "a", "iterations": 5}]}, "unique name"),
    ({"phases": [{"name": "a b"}]}, "unique name"),
    ({"phases": [{"name": "a", "eval_set": "x.parquet"}]}, r"phase a has unknown fields \['eval_set'\]"),
    ({"phases": [{"name": "a", "seed_offset": -1}]}, "seed_offset"),
    ({"model": {"widht": 3}}, r"model has unknown fields \['widht'\]"),
    ({"train": [1]}, "train must be a JSON object"),
    ({"extra": 1}, r"unknown fields \['extra'\]"),
])
def test_bad_schedules_are_refused_with_the_field_named(change: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        schedule_from_dict({**SPEC, **change})


def test_bad_phase_values_and_scales_are_refused_with_the_phase_named() -> None:
    bad = schedule_from_dict({**SPEC, "phases": [*SPEC["phases"], {"name": "late", "lr": -1.0}]})
    with pytest.raises(ValueError, match="phase late: lr and beta must be positive"):
        check_schedule(bad, BASE)
    with pytest.raises(ValueError, match="positive integer"):
        check_schedule(schedule_from_dict(SPEC), BASE, scale=0)


def test_a_scale_divides_the_counts_and_keeps_every_phase_running() -> None:
    cfgs = check_schedule(load_schedule("recipe"), BASE, scale=4000)
    assert [c.iterations for c in cfgs] == [2, 2, 2, 2, 2, 2, 1] and cfgs[0].imitation_iterations == 2
    assert all(c.eval_every == 1 for c in cfgs) and cfgs[1].imitation_iterations == 0


def test_the_named_schedules_are_the_recipes_phases() -> None:
    assert {"recipe", "wide"} <= set(named_schedules())
    recipe, wide = load_schedule("recipe"), load_schedule("wide")
    cfgs = check_schedule(recipe, BASE)
    assert sum(c.iterations for c in cfgs) == 50000 and cfgs[0].imitation_iterations == 6000  # recipe.sh's totals
    assert [c.seed - BASE.seed for c in cfgs] == [0, 0, 10, 20, 30, 40, 50]
    assert Path(cfgs[-1].train_pool).exists() and Path(cfgs[0].demonstrations).exists()  # from the repository root
    assert dict(wide.model)["decoder_hidden"] == 64 and dict(wide.model)["hypotheses"] == 16
    assert [p.settings for p in wide.phases] == [p.settings for p in recipe.phases]


def test_a_schedule_file_reads_its_paths_from_its_own_folder(tmp_path: Path) -> None:
    (tmp_path / "pool.parquet").write_bytes(b"")
    path = tmp_path / "mine.json"
    path.write_text(json.dumps({"phases": [{"name": "p", "train_pool": "pool.parquet"}]}))
    s = load_schedule(str(path))
    assert isinstance(s, Schedule) and s.name == "mine"
    assert dict(s.phases[0].settings)["train_pool"] == str(tmp_path / "pool.parquet")
    with pytest.raises(ValueError, match="no schedule 'nonesuch'"):
        load_schedule("nonesuch")
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(ValueError, match="not JSON"):
        load_schedule(str(tmp_path / "bad.json"))


@pytest.mark.parametrize("extra, message", [
    (["--lr", "1e-3"], "--lr: set by schedule recipe"),
    (["--hypotheses", "4"], "--hypotheses: set by schedule recipe"),
    (["--schedule", "nonesuch"], "no schedule 'nonesuch'"),
    (["--schedule-scale", "0"], "positive integer"),
])
def test_the_cli_refuses_what_a_schedule_sets_with_one_line(tmp_path: Path, extra: list[str], message: str) -> None:
    args = ["--schedule", "recipe", *extra] if extra[0] != "--schedule" else extra
    proc = subprocess.run([sys.executable, "-m", "study.cli", "train", *args, "--out", str(tmp_path / "r")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and message in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "r").exists()
