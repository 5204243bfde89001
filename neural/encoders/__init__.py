"""Formula encoders (paper Section IV-A): sequence LSTM, graph network, Tree-LSTM.

Every encoder is a :class:`FormulaEncoder`: ``enc(enc.prepare(specs))`` gives an
:class:`EncoderOutput` (summary (B, H), memory (B, N, H), mask (B, N)).
"""

from __future__ import annotations

from neural.encoders.base import EncoderOutput, FormulaEncoder
from neural.encoders.gnn import GraphEncoder
from neural.encoders.sequential import SequentialEncoder
from neural.encoders.treelstm import TreeLSTMEncoder

#: kind -> (class, the size keywords it takes).
ENCODERS: dict[str, tuple[type[FormulaEncoder], tuple[str, ...]]] = {
    "seq": (SequentialEncoder, ("embed_dim", "hidden", "layers")),
    "gnn": (GraphEncoder, ("hidden", "steps")),
    "tree": (TreeLSTMEncoder, ("embed_dim", "hidden")),
}


def build_encoder(kind: str, **sizes: int) -> FormulaEncoder:
    """An encoder by kind, with the paper's sizes unless given.

    * ``"seq"``  :class:`SequentialEncoder`: ``embed_dim`` (32), ``hidden`` (128), ``layers`` (1);
    * ``"gnn"``  :class:`GraphEncoder`: ``hidden`` (128; also the size of h_0, which the
      paper concatenates to h_t at every step), ``steps`` K (3);
    * ``"tree"`` :class:`TreeLSTMEncoder`: ``embed_dim`` (32), ``hidden`` (128).

    A size the kind does not take raises ValueError (rather than being silently ignored).
    """
    if kind not in ENCODERS:
        raise ValueError(f"unknown encoder kind {kind!r}; expected one of {tuple(ENCODERS)}")
    cls, allowed = ENCODERS[kind]
    extra = sorted(set(sizes) - set(allowed))
    if extra:
        raise ValueError(f"encoder {kind!r} takes sizes {allowed}, not {extra}")
    return cls(**sizes)


__all__ = ["ENCODERS", "EncoderOutput", "FormulaEncoder", "GraphEncoder", "SequentialEncoder",
           "TreeLSTMEncoder", "build_encoder"]
