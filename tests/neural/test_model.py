"""The controller: bounded controls, attention, gradients, and the rollout's dynamics."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from neural.model import PAPER_MODELS, ModelConfig, STLController
from stl import templates
from stl.systems import Unicycle, rollout

SPECS = templates.sample_batch(None, np.random.default_rng(3))[:12]


@pytest.fixture(params=sorted(PAPER_MODELS))
def model(request: pytest.FixtureRequest) -> STLController:
    torch.manual_seed(0)
    return STLController(PAPER_MODELS[request.param])


def test_controls_within_bounds_and_states_follow_dynamics(model: STLController) -> None:
    with torch.no_grad():
        # large weights push tanh to saturation: bounds must still hold
        for p in model.out.parameters():
            p.mul_(50.0)
        roll = model(model.prepare(SPECS))
    u = roll.controls.numpy()
    assert roll.controls.shape == (len(SPECS), 16, 2) and roll.states.shape == (len(SPECS), 17, 3)
    sys_ = Unicycle()
    assert (np.abs(u[..., 0]) <= sys_.v_max + 1e-6).all() and (np.abs(u[..., 1]) <= sys_.omega_max + 1e-6).all()
    np.testing.assert_allclose(roll.states.numpy(), rollout(sys_, u.astype(np.float64)), atol=1e-4)


def test_attention_sums_to_one_and_ignores_padding(model: STLController) -> None:
    if not model.cfg.attention:
        pytest.skip("no attention")
    batch = model.prepare(SPECS)
    roll = model(batch)
    mask = model.encoder(batch).mask
    w = roll.attention
    assert w.shape[:2] == (len(SPECS), 16) and w.shape[2] == mask.shape[1]
    torch.testing.assert_close(w.sum(-1), torch.ones(len(SPECS), 16))
    assert (w[~mask.unsqueeze(1).expand_as(w)] == 0).all()


def test_gradients_reach_every_parameter(model: STLController) -> None:
    roll = model(model.prepare(SPECS))
    (roll.states[..., :2].sum() + roll.controls.sum()).backward()
    missing = [n for n, p in model.named_parameters() if p.grad is None or not torch.isfinite(p.grad).all()
               or p.grad.abs().sum() == 0]
    assert not missing


def test_batch_items_are_independent() -> None:
    torch.manual_seed(0)
    m = STLController(ModelConfig(encoder="seq", attention=True))
    with torch.no_grad():
        full = m(m.prepare(SPECS)).controls
        one = m(m.prepare(SPECS[3:4])).controls
    torch.testing.assert_close(full[3:4], one, atol=1e-5, rtol=1e-5)


def test_decoder_parameters_exclude_encoder() -> None:
    m = STLController(ModelConfig(encoder="seq"))
    ids = {id(p) for p in m.decoder_parameters()}
    assert ids and not ids & {id(p) for p in m.encoder.parameters()}
    assert ids | {id(p) for p in m.encoder.parameters()} == {id(p) for p in m.parameters()}


def test_time_input_reaches_the_decoder_and_old_configs_load() -> None:
    import dataclasses

    from neural.model import model_config_from_dict

    cfg = dataclasses.replace(PAPER_MODELS["tree_attn"], time_input=True)
    torch.manual_seed(0)
    model = STLController(cfg)
    first = model.cells[0]
    assert first.input_size == STLController(PAPER_MODELS["tree_attn"]).cells[0].input_size + 1
    # teacher-forced with the same state at every step, only t/T can change the decoder's input
    batch = model.prepare(SPECS[:2])
    same = model.x0.expand(2, 17, -1).clone()
    with torch.no_grad():
        first.weight_ih[:, -1].add_(5.0)  # make the time column matter
        u = model(batch, teacher_states=same).controls
        first.weight_ih[:, -1].zero_()
        u0 = model(batch, teacher_states=same).controls
    assert not torch.allclose(u, u0)
    old = {k: v for k, v in dataclasses.asdict(PAPER_MODELS["seq"]).items() if k != "time_input"}
    assert model_config_from_dict(old) == PAPER_MODELS["seq"]  # checkpoints from before the option
