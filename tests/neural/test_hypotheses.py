"""Multi-hypothesis controllers: K rollouts from one encoding, exact selection, WTA training."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

import stl
from neural.checkpoint import load_checkpoint, save_checkpoint
from neural.data import load_specs
from neural.evaluation import evaluate, summarize
from neural.losses import imitation_loss, robustness_loss, wta_weights
from neural.model import PAPER_MODELS, ModelConfig, STLController
from neural.propose import propose, win_shares
from neural.train import train
from neural.train_config import TrainConfig
from specs import sampler
from specs.spec import spec_list

SPECS = sampler.sample_batch(None, np.random.default_rng(5))[:10]
SMALL = ModelConfig(encoder="tree", attention=True, encoder_hidden=32, embed_dim=16, hypotheses=3)


def _model(cfg: ModelConfig = SMALL, seed: int = 0) -> STLController:
    torch.manual_seed(seed)
    return STLController(cfg)


def test_single_hypothesis_model_is_the_paper_controller() -> None:
    one = _model(PAPER_MODELS["tree_attn"])
    assert one.hypothesis_embedding is None
    assert not any("hypothesis" in k for k in one.state_dict())
    old = {k: v for k, v in dataclasses.asdict(PAPER_MODELS["tree_attn"]).items()
           if k not in ("hypotheses", "hypothesis_dim")}
    assert ModelConfig(**old) == PAPER_MODELS["tree_attn"]  # configs from before the option
    with pytest.raises(ValueError, match="single hypothesis"):
        one(one.prepare(SPECS[:2]), hypotheses=2)


def test_rows_are_per_spec_hypotheses_and_match_a_loop_over_pick() -> None:
    m = _model()
    batch = m.prepare(SPECS)
    with torch.no_grad():
        allk = m(batch)
        assert allk.controls.shape == (len(SPECS) * 3, 16, 2) and allk.states.shape == (len(SPECS) * 3, 17, 3)
        for j in range(3):
            one = m(batch, pick=torch.full((len(SPECS),), j))
            torch.testing.assert_close(allk.states[j::3], one.states, atol=1e-5, rtol=1e-5)
        first2 = m(batch, hypotheses=2)
    torch.testing.assert_close(first2.states.view(len(SPECS), 2, 17, 3),
                               allk.states.view(len(SPECS), 3, 17, 3)[:, :2], atol=1e-5, rtol=1e-5)
    # the hypotheses differ from the start (their embeddings are drawn at random)
    assert (allk.states[0::3] - allk.states[1::3]).abs().max() > 1e-3
    for bad in (dict(hypotheses=0), dict(hypotheses=4), dict(pick=torch.full((len(SPECS),), 3))):
        with pytest.raises(ValueError):
            m(batch, **bad)


def test_propose_keeps_the_best_hypothesis_by_exact_robustness() -> None:
    m = _model()
    fs, rs = [s.formula for s in SPECS], [s.regions_dict for s in SPECS]
    prop = propose(m, spec_list(fs, rs), fast=False)  # the torch pass, so states match the loop below exactly
    with torch.no_grad():
        states = m(m.prepare(fs, rs)).states.double().numpy().reshape(len(fs), 3, 17, 3)
    naive = np.array([[stl.robustness(f, states[b, j], r) for j in range(3)] for b, (f, r) in enumerate(zip(fs, rs))])
    np.testing.assert_allclose(prop.all_robustness, naive, atol=1e-9)
    np.testing.assert_array_equal(prop.chosen, naive.argmax(1))
    np.testing.assert_allclose(prop.robustness, naive.max(1), atol=1e-9)
    np.testing.assert_allclose(prop.states, states[np.arange(len(fs)), naive.argmax(1)])
    # fewer hypotheses at evaluation: hypothesis 0 alone
    zero = propose(m, spec_list(fs, rs), hypotheses=1, fast=False)
    np.testing.assert_allclose(zero.robustness, naive[:, 0], atol=1e-5)  # float32, another batch shape
    assert (zero.chosen == 0).all()
    np.testing.assert_allclose(win_shares(prop.chosen, 3).sum(), 1.0)


def test_wta_weights_put_one_minus_eps_on_the_winner() -> None:
    s = torch.tensor([[0.1, 0.5, -1.0], [2.0, 1.0, 0.0]])
    w = wta_weights(s, 0.1, "max")
    torch.testing.assert_close(w, torch.tensor([[0.05, 0.9, 0.05], [0.9, 0.05, 0.05]]))
    torch.testing.assert_close(wta_weights(s, 0.0, "min"), torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]]))


def _embedding_grad(loss: torch.Tensor, m: STLController) -> torch.Tensor:
    m.zero_grad(set_to_none=True)
    loss.backward()
    return m.hypothesis_embedding.grad.abs().sum(1)  # (K,)


def test_pure_wta_trains_only_winners_and_relaxed_wta_trains_all() -> None:
    rng = np.random.default_rng(0)
    m = _model()
    one = [SPECS[0]]  # one spec: exactly one winner
    pure = _embedding_grad(robustness_loss(m, one, 10.0, TrainConfig(wta_epsilon=0.0)), m)
    assert (pure > 0).sum() == 1
    relaxed = _embedding_grad(robustness_loss(m, one, 10.0, TrainConfig(wta_epsilon=0.1)), m)
    assert (relaxed > 0).all()
    # imitation: the demonstration pulls its nearest hypothesis
    specs = load_specs("data/dev.parquet", limit=1)
    from neural.data import load_demonstrations

    demo = load_demonstrations("data/dev.parquet")
    demo = type(demo)(specs, demo.controls[:1], demo.states[:1])
    cfg = TrainConfig(wta_epsilon=0.0, imitation_batch=1)
    batch = m.prepare(list(specs.formulas), list(specs.regions))
    with torch.no_grad():
        u = m(batch, teacher_states=demo.states).controls
    scale = (m.u_max - m.u_min) / 2
    nearest = int((((u - demo.controls) / scale) ** 2).flatten(1).mean(1).argmin())
    grad = _embedding_grad(imitation_loss(m, demo, rng, cfg), m)
    assert int(grad.argmax()) == nearest and (grad > 0).sum() == 1


def test_training_evaluation_and_checkpoints_with_hypotheses(tmp_path) -> None:  # noqa: ANN001
    cfg = TrainConfig(iterations=4, eval_every=2, checkpoint_every=2, eval_set="data/dev.parquet", seed=1,
                      objective="oracle", demonstrations="data/dev.parquet", imitation_iterations=2,
                      imitation_batch=8)
    res = train(SMALL, cfg, tmp_path / "run", progress=False)
    assert res["finished"]
    log = (tmp_path / "run" / "log.csv").read_text().splitlines()
    assert log[0].endswith("live_hypotheses") and len(log) == 1 + 3
    model, _ = load_checkpoint(tmp_path / "run" / "checkpoint.pt")
    assert model.cfg.hypotheses == 3
    specs = load_specs("data/dev.parquet", limit=20)
    frame = evaluate(model, specs)
    assert set(frame["hypothesis"]) <= {0, 1, 2}
    summary = summarize(frame)
    assert abs(sum(summary["hypothesis_shares"].values()) - 1) < 1e-9
    only0 = evaluate(model, specs, hypotheses=1)
    # to float32 rounding: hypothesis 0 rolled out among three and alone rounds differently (1.5e-8 seen)
    assert (only0["hypothesis"] == 0).all() and (frame.robustness >= only0.robustness - 1e-6).all()


def test_a_checkpoint_whose_hypotheses_do_not_match_its_weights_is_refused(tmp_path) -> None:  # noqa: ANN001
    m = _model()
    path = tmp_path / "c.pt"
    save_checkpoint(path, m, None, {})
    payload = torch.load(path, weights_only=True)
    for k, expect in ((5, "hypothesis_embedding"), (1, "hypothesis_embedding")):
        payload["model_config"]["hypotheses"] = k
        torch.save(payload, path)
        with pytest.raises(ValueError, match=f"does not match its model config.*{expect}"):
            load_checkpoint(path)


@pytest.mark.parametrize("bad", [0, -1, 65, 2.5, True, "4"])
def test_bad_hypotheses_are_refused(bad: object) -> None:
    with pytest.raises(ValueError, match="hypotheses"):
        ModelConfig(hypotheses=bad)  # type: ignore[arg-type]


def test_propose_fast_path_equals_the_models_own_pass() -> None:
    m = _model()
    fs, rs = [s.formula for s in SPECS], [s.regions_dict for s in SPECS]
    a, b = propose(m, spec_list(fs, rs), fast=True), propose(m, spec_list(fs, rs), fast=False)
    np.testing.assert_allclose(a.all_robustness, b.all_robustness, atol=1e-5)
    np.testing.assert_allclose(a.states, b.states, atol=1e-5)


def test_sampled_hypotheses_extend_the_learned_ones_and_never_lose() -> None:
    from neural.propose import with_sampled_hypotheses

    m = _model()
    fs, rs = [s.formula for s in SPECS], [s.regions_dict for s in SPECS]
    base = propose(m, spec_list(fs, rs))
    wide = with_sampled_hypotheses(m, 5, seed=3)
    assert wide.cfg.hypotheses == 8 and m.cfg.hypotheses == 3 and m.hypothesis_embedding.shape == (3, 16)
    assert wide.cells[0].weight_ih is m.cells[0].weight_ih  # shared, not copied
    torch.testing.assert_close(wide.hypothesis_embedding[:3], m.hypothesis_embedding.detach())
    more = propose(wide, spec_list(fs, rs))
    # 30 rows against 80: on a host whose few-row products are its own kernels (neural.fast.kernels.
    # product_choice) the two batches take different products, equal to float32 rounding only
    np.testing.assert_allclose(more.all_robustness[:, :3], base.all_robustness, atol=1e-6)
    assert (more.robustness >= base.robustness - 1e-6).all()
    assert (more.all_robustness[:, 3:] != more.all_robustness[:, :3].max(1, keepdims=True)).any()
    # reproducible from the seed, different across seeds; sample s is centred on learned s mod K
    again, other = with_sampled_hypotheses(m, 5, seed=3), with_sampled_hypotheses(m, 5, seed=4)
    torch.testing.assert_close(again.hypothesis_embedding, wide.hypothesis_embedding)
    assert not torch.allclose(other.hypothesis_embedding, wide.hypothesis_embedding)
    zero = with_sampled_hypotheses(m, 5, spread=0.0)
    torch.testing.assert_close(zero.hypothesis_embedding[3:], m.hypothesis_embedding.detach()[[0, 1, 2, 0, 1]])
    assert with_sampled_hypotheses(m, 0) is m


@pytest.mark.parametrize("bad", [dict(samples=-1), dict(samples=62), dict(samples=2.0), dict(samples=2, spread=-1.0),
                                 dict(samples=2, spread=float("nan"))])
def test_bad_samples_are_refused(bad: dict) -> None:
    from neural.propose import with_sampled_hypotheses

    with pytest.raises(ValueError, match="samples|spread"):
        with_sampled_hypotheses(_model(), **bad)
    with pytest.raises(ValueError, match="multi-hypothesis"):
        with_sampled_hypotheses(_model(PAPER_MODELS["tree_attn"]), 2)


def test_early_rolls_out_the_rest_only_where_the_first_hypotheses_fail() -> None:
    from neural.propose import with_sampled_hypotheses

    m = with_sampled_hypotheses(_model(), 9, spread=2.0, seed=1)  # 12 varied hypotheses
    # an untrained controller: reach a random box; some of its 12 rollouts get there, mostly none
    corners = np.random.default_rng(0).uniform(-4, 4, size=(100, 2))
    fs = [stl.parse("F[0,16] in(D)")] * len(corners)
    rs = [{"D": (float(x), float(x + 1.5), float(y), float(y + 1.5))} for x, y in corners]
    full = propose(m, spec_list(fs, rs))
    staged = propose(m, spec_list(fs, rs), early=4)
    first_ok = full.all_robustness[:, :4].max(1) > 0
    later_only = ~first_ok & (full.robustness > 0)
    assert first_ok.any() and later_only.any(), "the draw should have specs of both kinds"
    # the same success everywhere; a spec the first 4 satisfy keeps their best, the others all 12's
    np.testing.assert_array_equal(staged.robustness > 0, full.robustness > 0)
    np.testing.assert_allclose(staged.robustness[first_ok], full.all_robustness[first_ok, :4].max(1), atol=1e-5)
    np.testing.assert_allclose(staged.robustness[~first_ok], full.robustness[~first_ok], atol=1e-5)
    assert (staged.chosen[first_ok] < 4).all()
    assert np.isnan(staged.all_robustness[first_ok, 4:]).all() and not np.isnan(staged.all_robustness[~first_ok]).any()
    np.testing.assert_allclose(staged.states[~first_ok], full.states[~first_ok], atol=1e-5)
    assert staged.states.shape == full.states.shape and staged.controls.shape == full.controls.shape
    # early >= k is all k; top may not exceed early
    np.testing.assert_allclose(propose(m, spec_list(fs, rs), early=12).all_robustness, full.all_robustness)
    with pytest.raises(ValueError, match="top"):
        propose(m, spec_list(fs, rs), early=2, top=3)
    with pytest.raises(ValueError, match="early"):
        propose(m, spec_list(fs, rs), early=0)
