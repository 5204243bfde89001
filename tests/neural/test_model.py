"""The controller: bounded controls, attention, gradients, and the rollout's dynamics."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from control.systems import Unicycle, rollout
from neural.model import PAPER_MODELS, ModelConfig, STLController
from specs import sampler
from specs.spec import spec_list

SPECS = sampler.sample_batch(None, np.random.default_rng(3))[:12]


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


# ---- relative attention (our variant) ----

REL = ModelConfig(encoder="tree", attention=True, relative_attention=True)


def test_relative_attention_needs_attention_and_the_tree_encoder() -> None:
    for bad in (dict(encoder="seq", attention=True), dict(encoder="tree", attention=False)):
        with pytest.raises(ValueError, match="relative_attention"):
            ModelConfig(relative_attention=True, **bad)
    assert STLController(PAPER_MODELS["tree_attn"]).box_attention is None  # off: the paper's modules only


def test_entry_boxes_are_the_predicates_regions() -> None:
    import re

    m = STLController(REL)
    batch = m.prepare(SPECS)
    boxes = m.encoder.entry_boxes(batch).numpy()
    for b, spec in enumerate(SPECS):
        names = re.findall(r"in\((\w+)\)", str(spec.formula))
        want = sorted([(r[0] + r[1]) / 10, (r[2] + r[3]) / 10, (r[1] - r[0]) / 10, (r[3] - r[2]) / 10]
                      for r in (spec.regions_dict[n] for n in names))
        got = sorted(row[:4].tolist() for row in boxes[b] if row[4] == 1)
        np.testing.assert_allclose(np.array(got), np.array(want), atol=1e-6)
        assert set(np.unique(boxes[b][:, 4])) <= {0.0, 1.0}


def test_relative_attention_feeds_the_box_relative_to_the_position() -> None:
    """With every other path silenced, the first control is tanh of (box centre - position) x."""
    spec = next(s for s in SPECS if str(s.formula).count("in(") >= 1)
    torch.manual_seed(0)
    m = STLController(REL)
    batch = m.prepare([spec])
    states = torch.rand(1, 17, 3) * 5
    rel_col = m.out.in_features - 4  # the output layer reads [h, context, rel]
    with torch.no_grad():
        m.out.weight.zero_()
        m.out.bias.zero_()
        m.out.weight[0, rel_col] = 1.0
        u = m(batch, teacher_states=states).controls[0, :, 0]
        alpha_boxes = m.encoder.entry_boxes(batch)[0]
    # the box attention's weights over the predicates are unknown, but each control lies within
    # the range the attended centres allow, and moves one for one with the position
    cx = alpha_boxes[alpha_boxes[:, 4] == 1, 0]
    pre = torch.atanh((u - m.u_min[0]) / (m.u_max[0] - m.u_min[0]) * 2 - 1) + states[0, :16, 0] / 5
    assert ((pre >= cx.min() - 1e-4) & (pre <= cx.max() + 1e-4)).all()


def test_relative_attention_rolls_out_and_propose_falls_back_to_the_models_pass() -> None:
    from neural.fast import FastRollout
    from neural.propose import propose

    torch.manual_seed(0)
    m = STLController(dataclasses_replace(REL, hypotheses=3))
    with pytest.raises(ValueError, match="relative_attention"):
        FastRollout(m)
    fs, rs = [s.formula for s in SPECS[:4]], [s.regions_dict for s in SPECS[:4]]
    prop = propose(m, spec_list(fs, rs))
    with torch.no_grad():
        roll = m(m.prepare(fs, rs))
    rows = np.arange(4) * 3 + prop.chosen
    np.testing.assert_allclose(prop.states, roll.states.double().numpy()[rows], atol=1e-6)
    (m(m.prepare(fs, rs)).states.sum()).backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in m.box_attention.parameters())


def dataclasses_replace(cfg: ModelConfig, **kw: object) -> ModelConfig:
    import dataclasses

    return dataclasses.replace(cfg, **kw)


# ---- steering toward the attended box (our variant) ----

STEER = dataclasses_replace(REL, steer=True)


def test_steer_needs_relative_attention_and_a_system_that_steers() -> None:
    from control.files import problem_from_dict

    with pytest.raises(ValueError, match="steer needs relative_attention"):
        ModelConfig(steer=True)
    with pytest.raises(ValueError, match="true or false"):
        dataclasses_replace(REL, steer=1)
    linear = problem_from_dict({"system": {"kind": "linear", "A": [[1, 0], [0, 1]], "B": [[1, 0], [0, 1]],
                                           "u_min": [-1, -1], "u_max": [1, 1]}, "T": 16, "x0": [0, 0],
                                "workspace": [0, 5, 0, 5]})
    with pytest.raises(ValueError, match="has no steer"):
        STLController(STEER, linear)
    plain = STLController(REL)
    assert plain.steer_gate is None and plain.steer_gain is None
    # the modules come last: a model without steer draws the same weights as before
    torch.manual_seed(0)
    a = STLController(REL).state_dict()
    torch.manual_seed(0)
    b = STLController(STEER).state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.parametrize("system, x", [(Unicycle(), (1.0, 2.0, 0.3)),
                                       (__import__("control.systems", fromlist=["DoubleIntegrator"]).DoubleIntegrator(),
                                        (1.0, 2.0, 0.2, -0.1))])
def test_steer_is_one_function_for_numpy_and_torch(system, x) -> None:
    from control.systems import NUMPY, math_for

    target = (3.0, 1.0)
    ref = system.steer(x, target, NUMPY)
    got = system.steer(tuple(torch.tensor([v], dtype=torch.float64) for v in x),
                       tuple(torch.tensor([v], dtype=torch.float64) for v in target), math_for("torch"))
    np.testing.assert_allclose([float(g[0]) for g in got], ref, atol=1e-12)


def test_the_unicycles_steer_turns_toward_the_target_and_drives_along() -> None:
    u = Unicycle()
    along, err = u.steer((0.0, 0.0, 0.0), (2.0, 2.0))  # ahead and to the left
    assert along == pytest.approx(2.0) and err == pytest.approx(np.pi / 4, abs=1e-3)
    along, err = u.steer((0.0, 0.0, 0.0), (-2.0, -0.5))  # behind, to the right
    assert along < 0 and err < -np.pi / 2
    assert u.steer((1.0, 1.0, 0.7), (1.0, 1.0)) == (0.0, 0.0)  # on it: no pull, no spin


def test_steer_drives_into_the_attended_box_and_its_parameters_learn() -> None:
    """With the decoder's own output silenced and the gate open, the feedback term alone reaches a
    single region's centre from x0 and stays there."""
    torch.manual_seed(0)
    m = STLController(STEER)
    phi, regions = stl_parse("F[0,16] in(A)"), {"A": (3.0, 4.0, 2.0, 3.0)}
    with torch.no_grad():
        m.out.weight.zero_()
        m.out.bias.zero_()
        m.steer_gate.weight.zero_()
        m.steer_gate.bias.fill_(20.0)
        states = m(m.prepare([phi], [regions])).states[0].double().numpy()
    np.testing.assert_allclose(states[-4:, :2], [[3.5, 2.5]] * 4, atol=0.05)
    m2 = STLController(STEER)
    specs = SPECS[:4]
    m2(m2.prepare(specs)).states.pow(2).mean().backward()
    assert m2.steer_gain.grad.abs().sum() > 0 and m2.steer_gate.weight.grad.abs().sum() > 0


def stl_parse(text: str):
    import stl

    return stl.parse(text)



def test_starts_and_noise_feed_the_rollout_and_the_decoder_reads_the_measured_state() -> None:
    from control.systems import Unicycle, rollout

    torch.manual_seed(0)
    model = STLController(ModelConfig(encoder="tree", encoder_hidden=16, embed_dim=8, hypotheses=2))
    specs = sampler.sample_batch(None, np.random.default_rng(1))[:4]
    batch = model.prepare(specs)
    x0 = torch.tensor([[0.5, 0.2, 0.3], [0.0, 1.0, -0.5], [1.0, 1.0, 0.0], [0.2, 0.8, 0.7]])
    noise = 0.1 * torch.randn(4, 16, 3)
    with torch.no_grad():
        plain = model(batch)
        same = model(batch, x0=torch.zeros(4, 3), noise=torch.zeros(4, 16, 3))
        moved = model(batch, x0=x0, noise=noise)
    assert torch.equal(plain.states, same.states) and torch.equal(plain.controls, same.controls)
    # each hypothesis's row starts at its spec's x0, and every step is f(x_t, u_t) + w_t
    torch.testing.assert_close(moved.states[:, 0], x0.repeat_interleave(2, 0))
    system = Unicycle()
    rows = noise.repeat_interleave(2, 0)
    for t in range(16):
        nominal = rollout(system, moved.controls[:, t:t + 1].double(), moved.states[:, t].double())[:, 1]
        torch.testing.assert_close(moved.states[:, t + 1].double(), nominal + rows[:, t].double(), atol=1e-5, rtol=0)
    # the controls react to the measured state: without the noise the same start gives other controls
    with torch.no_grad():
        quiet = model(batch, x0=x0)
    assert not torch.allclose(quiet.controls[:, 1:], moved.controls[:, 1:])
    torch.testing.assert_close(quiet.controls[:, 0], moved.controls[:, 0])
