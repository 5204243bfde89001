"""Extension points: a new encoder, registered in one place, trains through `study train`."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from torch import nn

from neural import encoders
from neural.encoders.base import EncoderOutput
from neural.encoders.sequential import SequenceInput, SequentialEncoder


class BagEncoder(SequentialEncoder):
    """Mean of the token embeddings (order-blind): a deliberately different encoder."""

    def __init__(self, embed_dim: int = 32, hidden: int = 128) -> None:
        super().__init__(embed_dim, hidden)
        self.proj = nn.Linear(embed_dim, hidden)

    def forward(self, batch: SequenceInput) -> EncoderOutput:
        memory = torch.tanh(self.proj(self.embed(batch.features))) * batch.mask.unsqueeze(-1)
        summary = memory.sum(1) / batch.mask.sum(1, keepdim=True).clamp_min(1)
        return EncoderOutput(summary, memory, batch.mask)


def test_a_new_encoder_is_one_registry_line_away_from_study_train(monkeypatch: pytest.MonkeyPatch,
                                                                   tmp_path: Path) -> None:
    from neural.checkpoint import load_checkpoint
    from study.cli import main

    monkeypatch.setitem(encoders.ENCODERS, "bag", (BagEncoder, ("embed_dim", "hidden")))
    out = tmp_path / "bag"
    code = main(["train", "--model", "bag_attn", "--iterations", "2", "--eval-every", "2", "--checkpoint-every", "2",
                 "--encoder-hidden", "16", "--eval-set", "data/dev.parquet", "--out", str(out), "--json"])
    assert code == 0
    model, _ = load_checkpoint(out / "checkpoint.pt")
    assert model.cfg.encoder == "bag" and model.cfg.attention and isinstance(model.encoder, BagEncoder)
    assert (out / "log.csv").read_text().count("\n") == 2  # header + one evaluation
    assert main(["train", "--model", "nope", "--out", str(tmp_path / "x")]) == 2  # unregistered: refused
