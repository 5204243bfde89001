"""experiments/hypotheses/recipe.sh: its seven phases carry the committed tenth-round runs' settings."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from neural.train_config import TrainConfig

RUNS = Path("results/hypotheses/runs")
PHASES = {  # the recipe's phase -> the committed run it repeats (seed 0)
    "1_im6000": "tree_attn_h16_d300_im6000_oracle_s0",
    "2_cont8000": "tree_attn_h16_d300_im6000_cont8000_oracle_s0",
    "3_cont16000": "tree_attn_h16_d300_im6000_cont16000_oracle_s0",
    "4_cont24000": "tree_attn_h16_d300_im6000_cont24000_oracle_s0",
    "5_b40": "tree_attn_h16_d300_im6000_cont32000_b40_oracle_s0",
    "6_b80": "tree_attn_h16_d300_im6000_cont40000_b80_oracle_s0",
    "7_pool": "tree_attn_h16_d300_im6000_cont48000_pool_oracle_s0",
}
SCALED = ("iterations", "imitation_iterations", "eval_every", "checkpoint_every")
OVERRIDDEN = ("compile", "eval_set", "init_from")  # by the smoke test's extra options, and the paths


@pytest.mark.e2e
def test_the_recipe_chains_the_committed_phases(tmp_path: Path) -> None:
    scale = 4000
    out = subprocess.run(["bash", "experiments/hypotheses/recipe.sh", "0", str(tmp_path), str(scale), "--no-compile",
                          "--eval-set", "data/dev.parquet"], capture_output=True, text=True, timeout=600,
                         env={"PYTHON": sys.executable, "PATH": "/usr/bin:/bin"})
    assert out.returncode == 0, out.stderr[-2000:]
    previous = None
    for name, committed in PHASES.items():
        got = json.loads((tmp_path / name / "config.json").read_text())
        want = json.loads((RUNS / committed / "config.json").read_text())
        assert got["model"] == want["model"], name
        g, w = got["train"], want["train"]
        for field in set(w) | set(g):
            if field in SCALED:
                assert g[field] == (math.ceil(w[field] / scale) if w[field] else 0), (name, field)
            elif field not in OVERRIDDEN:  # fields added since the committed runs: their defaults
                assert g[field] == w.get(field, getattr(TrainConfig, field)), (name, field)
        assert g.get("init_from") == previous and (w.get("init_from") is None) == (previous is None), name
        assert (tmp_path / name / "checkpoint.pt").exists()
        previous = str(tmp_path / name)


def test_the_recipe_refuses_bad_arguments(tmp_path: Path) -> None:
    for args in ([], ["x", str(tmp_path)], ["0", str(tmp_path), "0"]):
        out = subprocess.run(["bash", "experiments/hypotheses/recipe.sh", *args], capture_output=True, text=True)
        assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1, out.stderr


WIDE = Path("results/hypotheses/wide_scratch")


def _committed(name: str, seed: int) -> list[Path]:
    """The committed run directories a named schedule's phases repeat, for ``seed``."""
    if name == "recipe":
        return [RUNS / run.replace("_s0", f"_s{seed}") for run in PHASES.values()]
    return [WIDE / ("runs" if seed == 0 else f"seed{seed}") / phase for phase in PHASES]


@pytest.mark.parametrize("name", ["recipe", "wide"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_named_schedules_are_the_committed_runs_settings(name: str, seed: int) -> None:
    """``study train --schedule recipe|wide`` (neural/schedules/) gives each phase the settings of the
    committed run it repeats (the tenth round, and the 64-unit wide_scratch runs), seed offsets included."""
    from neural.model import model_config_for
    from neural.schedule import check_schedule, load_schedule

    schedule = load_schedule(name)
    base = TrainConfig(seed=seed, eval_set="data/test_main.parquet")
    model = {**model_config_for("tree_attn").__dict__, **dict(schedule.model)}
    for cfg, committed in zip(check_schedule(schedule, base), _committed(name, seed), strict=True):
        want = json.loads((committed / "config.json").read_text())
        assert model == want["model"], committed
        got = cfg.__dict__
        for field in set(want["train"]) | set(got):
            if field in ("init_from", "demonstrations", "train_pool"):  # paths: the schedule's are absolute
                w = want["train"].get(field)
                assert (got[field] is None) == (w is None) or field == "init_from", (committed, field)
                if w is not None and got[field] is not None:
                    assert Path(got[field]).resolve() == Path(w).resolve(), (committed, field)
            else:
                assert got[field] == want["train"].get(field, getattr(TrainConfig, field)), (committed, field)
