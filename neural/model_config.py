"""The controller's config (:class:`ModelConfig`), the paper's six models, and reading a config
back from a checkpoint; the model itself is :class:`neural.model.STLController`."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from control.systems import HORIZON
from neural.encoding import EncodingConfig

#: GNN aggregation steps a config may ask for (the paper uses K = 3).
MAX_GNN_STEPS = 100
#: Hypotheses a config may ask for (each is one more decoder rollout per spec).
MAX_HYPOTHESES = 64
#: what ``relative_attention`` adds to the decoder's input and output layer: the attended box's
#: centre minus the position (2, in encoding units), and its half-sizes (2)
RELATIVE_DIM = 4


@dataclass(frozen=True)
class ModelConfig:
    """Sizes of the controller; every field is a constructor argument."""

    encoder: str = "tree"
    """formula encoder: seq (LSTM over tokens), gnn (relational GNN) or tree (child-sum Tree-LSTM)"""
    attention: bool = True
    """Bahdanau attention of the decoder over the encoder's per-token / per-node states"""
    embed_dim: int = 32
    """token / node embedding size (seq, tree; the GNN's initial embedding has the hidden size)"""
    encoder_hidden: int = 128
    """encoder state size H"""
    gnn_steps: int = 3
    """aggregation steps K of the GNN"""
    decoder_hidden: int = 32
    """decoder LSTM state size"""
    decoder_layers: int = 2
    """decoder LSTM layers"""
    attention_dim: int = 32
    """size of the attention's hidden layer (W3, W4 rows)"""
    time_scale: float = float(HORIZON)
    """interval bounds in the formula encoding are divided by this"""
    space_scale: float = 5.0
    """box coordinates in the formula encoding are divided by this"""
    time_input: bool = False
    """feed the decoder the step t / T besides the state (not in the paper: our variant)"""
    hypotheses: int = 1
    """trajectories proposed per specification from one encoding, best kept by exact robustness
    (1: the paper's controller)"""
    hypothesis_dim: int = 16
    """size of the learned per-hypothesis embedding fed to the decoder (only when hypotheses > 1)"""
    relative_attention: bool = False
    """a second attention over the formula's predicates gives the decoder, at every step, the
    attended box's centre relative to the position and its half-sizes (not in the paper: our
    variant; needs attention and an encoder with ``entry_boxes``)"""
    steer: bool = False
    """the controls get, before their bounds, a feedback term toward the centre of the box that
    relative attention attends (the system's ``steer``), gated by the decoder at every step (not in
    the paper: our variant; needs relative_attention and a system with ``steer``)"""

    def __post_init__(self) -> None:
        from neural.encoders import ENCODERS

        if self.encoder not in ENCODERS:
            raise ValueError(f"encoder must be one of {', '.join(ENCODERS)}, got {self.encoder!r}")
        for name in ("embed_dim", "encoder_hidden", "gnn_steps", "decoder_hidden", "decoder_layers", "attention_dim",
                     "hypotheses", "hypothesis_dim"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        if self.gnn_steps > MAX_GNN_STEPS:  # a crafted checkpoint must not make every forward pass hang
            raise ValueError(f"gnn_steps must be at most {MAX_GNN_STEPS}, got {self.gnn_steps}")
        if self.hypotheses > MAX_HYPOTHESES:
            raise ValueError(f"hypotheses must be at most {MAX_HYPOTHESES}, got {self.hypotheses}")
        flags = (self.attention, self.time_input, self.relative_attention, self.steer)
        if not all(isinstance(v, bool) for v in flags):
            raise ValueError("attention, time_input, relative_attention and steer must be true or false, got "
                             + ", ".join(repr(v) for v in flags))
        if self.relative_attention and not (self.attention and self.encoder == "tree"):
            raise ValueError("relative_attention needs attention and the tree encoder")
        if self.steer and not self.relative_attention:
            raise ValueError("steer needs relative_attention (it steers toward the attended box)")
        for name in ("time_scale", "space_scale"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and not isinstance(value, bool) and 0 < value < math.inf):
                raise ValueError(f"{name} must be a positive finite number, got {value!r}")

    @property
    def name(self) -> str:
        return f"{self.encoder}{'_attn' if self.attention else ''}"

    @property
    def encoding(self) -> EncodingConfig:
        return EncodingConfig(self.time_scale, self.space_scale)


#: The paper's six models, by the names of specs.templates.PAPER_MODEL_LABELS.
PAPER_MODELS = {f"{e}{'_attn' if a else ''}": ModelConfig(encoder=e, attention=a)
                for e in ("seq", "gnn", "tree") for a in (False, True)}


def model_config_for(name: str) -> ModelConfig:
    """``ENCODER`` or ``ENCODER_attn`` for any registered encoder (the paper's six among them)."""
    from neural.encoders import ENCODERS

    encoder, attention = (name[:-5], True) if name.endswith("_attn") else (name, False)
    if encoder not in ENCODERS:
        names = ", ".join(f"{e}, {e}_attn" for e in ENCODERS)
        raise ValueError(f"unknown model {name!r}; choose from {names}")
    return ModelConfig(encoder=encoder, attention=attention)


def model_config_from_dict(d: dict[str, Any]) -> ModelConfig:
    """Rebuild a ModelConfig from a checkpoint, refusing unknown fields clearly."""
    names = {f.name for f in dataclasses.fields(ModelConfig)}
    unknown = sorted(set(d) - names)
    if unknown:
        raise ValueError(f"checkpoint model config has unknown fields {unknown}")
    return ModelConfig(**d)


