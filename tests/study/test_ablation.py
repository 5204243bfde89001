"""The reproduction ablation's arms: each is a valid change of the paper preset's run."""

from __future__ import annotations

from pathlib import Path

import pytest

from neural.model import PAPER_MODELS
from neural.train import Trainer
from neural.train_config import TrainConfig
from specs import paper_tables, type_keys
from study import ablation


def test_every_factor_is_a_valid_training_of_a_paper_model() -> None:
    for f in ablation.FACTORS.values():
        assert f.model in PAPER_MODELS
        TrainConfig(**{"objective": "paper", **f.train})  # raises on a bad field or value
        if f.name in ablation.COMMITTED:
            assert not f.train and f.omega_max is None, f"{f.name} is a committed run: it changes nothing"
    assert ablation.problem_for(ablation.FACTORS["omega_2pi"]).system.omega_max == pytest.approx(6.283185307)


def test_committed_factors_cannot_be_retrained() -> None:
    with pytest.raises(ValueError, match="paper study's own run"):
        ablation.train_factor("gnn_s0")


@pytest.mark.parametrize("window, stay_at_end", [("table", False), ("figure", True)])
def test_the_fg_window_factor_reaches_the_training_sampler(tmp_path: Path, window: str, stay_at_end: bool) -> None:
    cfg = TrainConfig(iterations=1, eval_set="data/dev.parquet", fg_window=window)
    trainer = Trainer(PAPER_MODELS["tree_attn"], cfg, tmp_path, progress=False,
                      problem=ablation.problem_for(ablation.FACTORS["baseline"]))
    fg = next(v for v in trainer.variants if v.leaves == ("FG", "FG", "FG"))
    text = str(trainer._draw(fg).formula)
    assert ("G[16,16]" in text) is stay_at_end
    assert paper_tables.paper_type(type_keys.variant_key(fg)).row in (17, 18, 19)


def test_study_ablation_is_a_subcommand(capsys: pytest.CaptureFixture[str]) -> None:
    from study.cli import main

    assert main(["ablation", "list"]) == 0
    listed = capsys.readouterr().out
    assert [line.split()[0] for line in listed.splitlines()] == list(ablation.FACTORS)
    assert main(["ablation", "train", "no_such_factor"]) == 2  # checked before anything is trained
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("study ablation train: no factor 'no_such_factor'"), err
    assert main(["ablation"]) == 2 and len(capsys.readouterr().err.strip().splitlines()) == 1
