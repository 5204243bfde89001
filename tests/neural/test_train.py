"""Training, checkpoints, resume and adaptation (small, deterministic budgets)."""

from __future__ import annotations

import os
import pickle
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

import stl
from neural.adapt import adapt
from neural.checkpoint import append_log_row, load_checkpoint, save_checkpoint, trim_log
from neural.data import load_specs
from neural.evaluation import evaluate
from neural.model import ModelConfig, STLController
from neural.train import train
from neural.train_config import TrainConfig
from specs.spec import Spec

DEV = "data/dev.parquet"
MODEL = ModelConfig(encoder="seq", attention=True, encoder_hidden=32, embed_dim=16)


def _cfg(**kw) -> TrainConfig:
    base = dict(iterations=30, eval_every=15, checkpoint_every=10, eval_set=DEV, lr=3e-3, seed=1)
    base.update(kw)
    return TrainConfig(**base)


def test_short_training_raises_mean_robustness(tmp_path: Path) -> None:
    specs = load_specs(DEV)
    torch.manual_seed(1)
    before = evaluate(STLController(MODEL), specs).robustness.mean()
    summary = train(MODEL, _cfg(), tmp_path, progress=False)
    model, _ = load_checkpoint(summary["checkpoint"])
    after = evaluate(model, specs).robustness.mean()
    assert after > before + 0.05
    log = pd.read_csv(tmp_path / "log.csv")
    assert list(log.iteration) == [15, 30] and {"success_rate", "mean_robustness", "wall_s"} <= set(log.columns)


def test_training_is_deterministic_and_resumes_exactly(tmp_path: Path) -> None:
    a = train(MODEL, _cfg(), tmp_path / "a", progress=False)
    part = train(MODEL, _cfg(), tmp_path / "b", progress=False, stop_after=13)  # "killed" after 13
    assert not part["finished"]
    b = train(MODEL, _cfg(), tmp_path / "b", progress=False)  # resumes from the last checkpoint
    assert b["finished"]
    wa = load_checkpoint(a["checkpoint"])[0].state_dict()
    wb = load_checkpoint(b["checkpoint"])[0].state_dict()
    for k in wa:
        torch.testing.assert_close(wa[k], wb[k], rtol=0, atol=0)


def test_resume_with_other_settings_is_refused(tmp_path: Path) -> None:
    train(MODEL, _cfg(iterations=5), tmp_path, progress=False)
    with pytest.raises(ValueError, match="other settings"):
        train(MODEL, _cfg(iterations=5, lr=1e-4), tmp_path, progress=False)


def test_init_from_starts_from_the_checkpoint_and_resumes_from_its_own(tmp_path: Path) -> None:
    first = train(MODEL, _cfg(iterations=10), tmp_path / "first", progress=False)
    w_first = load_checkpoint(first["checkpoint"])[0].state_dict()
    same = train(MODEL, _cfg(iterations=0, seed=5, init_from=str(tmp_path / "first")), tmp_path / "same", progress=False)
    w_same = load_checkpoint(same["checkpoint"])[0].state_dict()
    for k in w_first:  # no steps: the checkpoint's weights, not seed 5's random draw
        torch.testing.assert_close(w_same[k], w_first[k], rtol=0, atol=0)
    cont = _cfg(iterations=20, init_from=first["checkpoint"])
    whole = train(MODEL, cont, tmp_path / "whole", progress=False)
    train(MODEL, cont, tmp_path / "cut", progress=False, stop_after=13)
    cut = train(MODEL, cont, tmp_path / "cut", progress=False)  # resumes its own checkpoint, not init_from's
    wa, wb = (load_checkpoint(r["checkpoint"])[0].state_dict() for r in (whole, cut))
    for k in wa:
        torch.testing.assert_close(wa[k], wb[k], rtol=0, atol=0)
    assert not all(torch.equal(wa[k], w_first[k]) for k in wa)
    other = ModelConfig(encoder="seq", attention=True, encoder_hidden=32, embed_dim=16, decoder_hidden=16)
    with pytest.raises(ValueError, match="other model settings"):
        train(other, _cfg(iterations=1, init_from=first["checkpoint"]), tmp_path / "other", progress=False)
    with pytest.raises(ValueError, match="does not exist"):
        train(MODEL, _cfg(iterations=1, init_from=str(tmp_path / "nowhere")), tmp_path / "none", progress=False)


def test_init_from_carries_weights_to_other_starts_but_not_to_another_system(tmp_path: Path) -> None:
    from control.files import problem_from_dict
    from control.problem import ControlProblem
    from control.systems import DoubleIntegrator

    first = train(MODEL, _cfg(iterations=2), tmp_path / "first", progress=False)
    box = problem_from_dict({"system": {"kind": "unicycle", "v_max": 1.5, "omega_max": 1.5708, "dt": 1.0}, "T": 16,
                             "x0": {"uniform": {"low": [0, 0, -0.5], "high": [1, 1, 0.5]}},
                             "disturbance": {"kind": "gaussian", "std": [0.1, 0.1, 0]}})  # omega rounded: a unicycle
    moved = train(MODEL, _cfg(iterations=0, init_from=first["checkpoint"]), tmp_path / "box", progress=False,
                  problem=box)
    got, _ = load_checkpoint(moved["checkpoint"], problem=box)
    want = load_checkpoint(first["checkpoint"])[0].state_dict()
    assert got.problem == box and all(torch.equal(got.state_dict()[k], want[k]) for k in want)
    with pytest.raises(ValueError, match="another system or horizon"):
        train(MODEL, _cfg(iterations=0, init_from=first["checkpoint"]), tmp_path / "di", progress=False,
              problem=ControlProblem(system=DoubleIntegrator()))
    with pytest.raises(ValueError, match="another system or horizon"):
        train(MODEL, _cfg(iterations=0, init_from=first["checkpoint"]), tmp_path / "t20", progress=False,
              problem=ControlProblem(T=20))


def test_oracle_objective_needs_demonstrations_only_when_it_imitates(tmp_path: Path) -> None:
    for kw in ({}, {"imitation_iterations": 0, "imitation_weight": 0.5}):
        with pytest.raises(ValueError, match="needs demonstrations"):
            _cfg(objective="oracle", **kw)
    cfg = _cfg(objective="oracle", imitation_iterations=0, iterations=3)  # a robustness phase only
    assert not cfg.needs_demonstrations and cfg.demonstrations is None
    summary = train(MODEL, cfg, tmp_path, progress=False)
    assert summary["finished"] and set(pd.read_csv(tmp_path / "log.csv").phase) == {"robustness"}


def test_oracle_objective_imitates_then_trains(tmp_path: Path) -> None:
    cfg = _cfg(objective="oracle", demonstrations=DEV, imitation_iterations=40, imitation_batch=32, iterations=5)
    summary = train(MODEL, cfg, tmp_path, progress=False)
    log = pd.read_csv(tmp_path / "log.csv")
    imit = log[log.phase == "imitation"]
    assert summary["finished"] and len(imit) >= 2
    assert imit.loss.iloc[-1] < imit.loss.iloc[0]


def test_the_log_is_never_left_empty_and_a_cut_row_is_dropped(tmp_path: Path,
                                                                monkeypatch: pytest.MonkeyPatch) -> None:
    log = tmp_path / "log.csv"
    with monkeypatch.context() as m:  # a kill before the first row lands: no file, not an empty one
        m.setattr(os, "replace", lambda *a: (_ for _ in ()).throw(KeyboardInterrupt()))
        with pytest.raises(KeyboardInterrupt):
            append_log_row(log, {"phase": "robustness", "iteration": 0, "loss": 1.0})
    assert not log.exists() and not list(tmp_path.iterdir())
    for it in (0, 5):
        append_log_row(log, {"phase": "robustness", "iteration": it, "loss": 1.0 / (it + 1)})
    assert pd.read_csv(log).iteration.tolist() == [0, 5]
    with log.open("a") as fh:  # a row cut off by a kill
        fh.write("robustness,10")
    trim_log(log, ["robustness"], "robustness", 10)
    assert pd.read_csv(log).iteration.tolist() == [0, 5]


def test_checkpoint_round_trip(tmp_path: Path) -> None:
    torch.manual_seed(0)
    m = STLController(MODEL)
    save_checkpoint(tmp_path / "c.pt", m, None, {})
    m2, payload = load_checkpoint(tmp_path / "c.pt")
    assert m2.cfg == MODEL
    spec = load_specs(DEV, limit=4)
    pd.testing.assert_frame_equal(evaluate(m, spec), evaluate(m2, spec))


def test_corrupt_and_mismatched_checkpoints_fail_clearly(tmp_path: Path) -> None:
    torch.manual_seed(0)
    m = STLController(MODEL)
    good = tmp_path / "c.pt"
    save_checkpoint(good, m, None, {})
    cut = tmp_path / "cut.pt"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(ValueError, match="not a readable controller checkpoint"):
        load_checkpoint(cut)
    payload = torch.load(good, weights_only=True)
    payload["model_config"]["encoder_hidden"] = 64
    bad = tmp_path / "bad.pt"
    torch.save(payload, bad)
    with pytest.raises(ValueError, match="does not match"):
        load_checkpoint(bad)
    other = tmp_path / "other.pt"
    torch.save({"weights": {}}, other)
    with pytest.raises(ValueError, match="not a controller checkpoint"):
        load_checkpoint(other)


class _Evil:
    def __reduce__(self):  # runs a command when unpickled by a trusting loader
        return (os.system, (f"touch {os.environ['EVIL_MARKER']}",))


def test_code_carrying_pickle_is_refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    marker = tmp_path / "pwned"
    monkeypatch.setenv("EVIL_MARKER", str(marker))
    path = tmp_path / "evil.pt"
    with path.open("wb") as fh:
        pickle.dump({"format": "stl-controller/1", "payload": _Evil()}, fh)
    with pytest.raises(ValueError, match="not a readable controller checkpoint"):
        load_checkpoint(path)
    assert not marker.exists()


def test_adaptation_reaches_target_on_an_easy_spec() -> None:
    torch.manual_seed(0)
    m = STLController(MODEL)
    phi = stl.parse("F[0,16] in(A)")
    regions = {"A": (2.0, 3.5, 0.5, 2.0)}
    enc_before = [p.detach().clone() for p in m.encoder.parameters()]
    steps, rho = adapt(m, Spec(phi, regions), c=0.05, max_steps=300, lr=3e-3)
    assert rho >= 0.05 and 0 <= steps < 300
    for p, q in zip(m.encoder.parameters(), enc_before):
        assert torch.equal(p, q)  # only the decoder changes


def test_load_specs_needs_the_two_columns(tmp_path: Path) -> None:
    csv = tmp_path / "d.csv"
    csv.write_text("formula\nF[0,2] in(A)\n")
    with pytest.raises(ValueError, match="regions"):
        load_specs(csv)
    csv.write_text('formula,regions\nF[0,2] in(A),"{""B"": [0, 1, 0, 1]}"\n')
    with pytest.raises(ValueError, match="row 1"):
        load_specs(csv)


def test_hard_variants_follow_the_failures_of_the_training_batches() -> None:
    from neural.train import HardVariants
    from neural.train_config import HARD_DECAY, HARD_FLOOR

    hard = HardVariants(3)
    rng = np.random.default_rng(0)
    assert np.bincount(hard.draw(3000, rng), minlength=3).min() > 900  # no failures yet: uniform
    for _ in range(200):  # variant 2 fails half of its specs, variant 0 none; variant 1 is never seen
        hard.observe(np.array([0, 0, 2, 2]), np.array([0.3, 0.1, -0.2, 0.4]))
    np.testing.assert_allclose(hard.rate, [0.0, 0.0, 0.5 * (1 - HARD_DECAY ** 200)])
    counts = np.bincount(hard.draw(20000, rng), minlength=3) / 20000
    expected = (hard.rate + HARD_FLOOR) / (hard.rate + HARD_FLOOR).sum()
    np.testing.assert_allclose(counts, expected, atol=0.01)
    with pytest.raises(ValueError, match="per variant"):
        HardVariants(3, [0.1, 0.2])
    with pytest.raises(ValueError, match="hard_specs"):
        TrainConfig(hard_specs=-1)


def test_training_with_hard_specs_resumes_exactly_and_leaves_the_default_draws(tmp_path: Path) -> None:
    from control.problem import ControlProblem
    from neural.train import Trainer

    cfg = _cfg(iterations=12, hard_specs=8, checkpoint_every=5, eval_every=12)
    a = train(MODEL, cfg, tmp_path / "a", progress=False)
    train(MODEL, cfg, tmp_path / "b", progress=False, stop_after=7)  # "killed" after 7: resumes from 5
    b = train(MODEL, cfg, tmp_path / "b", progress=False)
    wa, wb = (load_checkpoint(r["checkpoint"])[0].state_dict() for r in (a, b))
    for k in wa:
        torch.testing.assert_close(wa[k], wb[k], rtol=0, atol=0)
    trainer = Trainer(MODEL, cfg, tmp_path / "a", False, ControlProblem())  # the finished run's state
    assert trainer.hard is not None and trainer.hard.rate.shape == (54,) and trainer.hard.rate.max() > 0
    batch = trainer._next_batch()
    assert len(batch) == 54 + 8 and len(trainer._batch_variants) == 62
    assert [s.variant for s in batch] == [trainer.variants[i].id for i in trainer._batch_variants]
    plain = Trainer(MODEL, _cfg(iterations=12), tmp_path / "c", False, ControlProblem())
    assert plain.hard is None and len(plain._next_batch()) == 54


def test_a_run_resumes_when_its_files_are_named_another_way(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Runs recorded the relative data/dev.parquet; study train now passes the repository's absolute path."""
    from neural.train_config import same_training

    root = Path(__file__).resolve().parents[2]
    monkeypatch.chdir(root)
    relative = TrainConfig(eval_set="data/dev.parquet", objective="oracle", demonstrations="data/train_demos_40.parquet")
    absolute = TrainConfig(eval_set=str(root / "data/dev.parquet"), objective="oracle",
                           demonstrations=str(root / "data" / "train_demos_40.parquet"))
    assert same_training(relative, absolute)
    assert not same_training(relative, TrainConfig(eval_set=str(tmp_path / "dev.parquet"), objective="oracle",
                                                   demonstrations=absolute.demonstrations))


def test_a_refused_run_writes_no_directory(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="held-out set"):
        train(ModelConfig(encoder="tree", encoder_hidden=8), TrainConfig(iterations=1, eval_set=str(tmp_path / "no.parquet")),
              tmp_path / "run", progress=False)
    assert not (tmp_path / "run").exists()
