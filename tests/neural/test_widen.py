"""neural.widen: a wider decoder that computes what the narrow one did, and can learn more."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from neural.checkpoint import load_checkpoint, save_checkpoint
from neural.losses import robustness_loss
from neural.model import PAPER_MODELS, ModelConfig, STLController
from neural.train_config import TrainConfig
from neural.widen import main, widen_decoder
from specs import sampler

SPECS = sampler.sample_batch(None, np.random.default_rng(5))[:8]
SMALL = dict(encoder_hidden=32, embed_dim=16)


def _rollout(model: STLController, k: int | None = None) -> torch.Tensor:
    with torch.no_grad():
        return model(model.prepare(SPECS), hypotheses=k).states


@pytest.mark.parametrize("cfg", [
    PAPER_MODELS["tree_attn"],
    dataclasses.replace(PAPER_MODELS["tree_attn"], hypotheses=3, time_input=True, **SMALL),
    ModelConfig(encoder="gnn", attention=False, decoder_layers=3, **SMALL),
])
def test_the_widened_decoder_rolls_out_what_the_narrow_one_did(cfg: ModelConfig) -> None:
    torch.manual_seed(0)
    narrow = STLController(cfg).eval()
    wide = widen_decoder(narrow, 2 * cfg.decoder_hidden + 3).eval()
    assert wide.cfg.decoder_hidden == 2 * cfg.decoder_hidden + 3 and all(
        c.hidden_size == wide.cfg.decoder_hidden for c in wide.cells)
    torch.testing.assert_close(_rollout(wide), _rollout(narrow), atol=1e-5, rtol=1e-5)
    # not a copy of zeros: the new units move, and their outgoing weights learn
    loss = robustness_loss(wide.train(), SPECS, 10.0, TrainConfig())
    loss.backward()
    h = cfg.decoder_hidden
    assert wide.out.weight.grad[:, h:wide.cfg.decoder_hidden].abs().sum() > 0
    assert wide.cells[0].weight_hh.grad[:, h:wide.cfg.decoder_hidden].abs().sum() > 0


def test_widening_refuses_to_shrink_and_writes_a_checkpoint_that_loads(tmp_path) -> None:  # noqa: ANN001
    torch.manual_seed(1)
    narrow = STLController(dataclasses.replace(PAPER_MODELS["tree_attn"], **SMALL))
    with pytest.raises(ValueError, match="only grow"):
        widen_decoder(narrow, 16)
    src = tmp_path / "narrow.pt"
    save_checkpoint(src, narrow, None, {})
    assert main([str(src), str(tmp_path / "wide.pt"), "--decoder-hidden", "48"]) == 0
    wide, _ = load_checkpoint(tmp_path / "wide.pt")
    assert wide.cfg == dataclasses.replace(narrow.cfg, decoder_hidden=48)
    torch.testing.assert_close(_rollout(wide.eval()), _rollout(narrow.eval()), atol=1e-5, rtol=1e-5)
    with pytest.raises(SystemExit) as e:
        main([str(src), str(tmp_path / "bad.pt"), "--decoder-hidden", "8"])
    assert e.value.code == 2
