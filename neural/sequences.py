"""The sequential encoder's input: a formula's canonical text as the paper's Table I tokens
(:func:`encode_sequences`; features as :mod:`neural.encoding` describes them)."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from neural.batches import SequenceBatch
from neural.encoding import (
    _BOX_OF, _ZERO2, _ZERO4, DEFAULT_CONFIG, TOK_INTERVAL, TOK_LPAREN, TOK_PAD, TOK_PREDICATE, TOK_RPAREN, TOKEN_TEXT,
    VECTOR_DIM, EncodingConfig, Item, RegionsArg, _features, _operator_token, _resolve,
)
from stl.syntax import Formula, bare_operand, node_info


def _operand(phi: Formula, parent: Formula) -> list:
    """The printer's bracket rule (:func:`stl.syntax.bare_operand`) as tokens."""
    return [phi] if bare_operand(phi, parent) else [TOK_LPAREN, phi, TOK_RPAREN]


def _tokens(phi: Formula) -> list[tuple[int, object]]:
    """Tokens of ``str(phi)`` in order: (code, None | (a, b) | predicate node). Iterative."""
    out: list[tuple[int, object]] = []
    stack: list = [phi]
    while stack:
        x = stack.pop()
        if isinstance(x, int):
            out.append((x, None))
            continue
        if isinstance(x, tuple):
            out.append((TOK_INTERVAL, x))
            continue
        info = node_info(x)
        if info.arity == 0:
            out.append((TOK_PREDICATE, x))
            continue
        head = [_operator_token(x)] + ([(x.a, x.b)] if info.temporal else [])
        if info.arity == 1:
            seq = head + _operand(x.children[0], x)
        else:
            left, right = x.children
            seq = _operand(left, x) + head + _operand(right, x)
        stack.extend(reversed(seq))
    return out


def token_texts(phi: Formula) -> list[str]:
    """Text of each sequence token (for plots of attention weights): ``['F', '[0,2]', 'in(A)']``."""
    texts = []
    for code, payload in _tokens(phi):
        if code == TOK_INTERVAL:
            texts.append(f"[{payload[0]},{payload[1]}]")  # type: ignore[index]
        elif code == TOK_PREDICATE:
            texts.append(str(payload))
        else:
            texts.append(TOKEN_TEXT[code])
    return texts




#: Nodes up to which :func:`_features` writes the rows in Python (batch 1 at inference: numpy's
#: per-call cost dominates there; ~5 against ~13 us for 8 nodes); above, in numpy. The same floats.


def encode_sequences(items: Item | Sequence[Item], regions: RegionsArg = None,
                     config: EncodingConfig = DEFAULT_CONFIG) -> SequenceBatch:
    """Token sequences of the canonical texts, padded to the longest: see :class:`SequenceBatch`."""
    pairs = _resolve(items, regions)
    kinds: list[int] = []
    onehot: list[int] = []
    iv: list = []
    box: list = []
    lengths = np.zeros(len(pairs), dtype=np.int64)
    for b, (phi, regs) in enumerate(pairs):
        toks = _tokens(phi)
        lengths[b] = len(toks)
        for code, payload in toks:
            kinds.append(code)
            if code == TOK_INTERVAL:
                onehot.append(-1)
                iv.append(payload)
                box.append(_ZERO4)
            elif code == TOK_PREDICATE:
                onehot.append(-1)
                iv.append(_ZERO2)
                box.append(_BOX_OF.visit(payload, regs))
            else:
                onehot.append(code)
                iv.append(_ZERO2)
                box.append(_ZERO4)
    flat = _features(onehot, iv, box, config)
    n_b = lengths.size
    n_max = int(lengths.max()) if n_b else 0
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]) if n_b else lengths
    row = np.repeat(np.arange(n_b), lengths)
    col = np.arange(flat.shape[0]) - np.repeat(starts, lengths)
    features = np.zeros((n_b, n_max, VECTOR_DIM), dtype=np.float32)
    features[row, col] = flat
    mask = np.zeros((n_b, n_max), dtype=bool)
    mask[row, col] = True
    kind_arr = np.full((n_b, n_max), TOK_PAD, dtype=np.int64)
    kind_arr[row, col] = kinds
    return SequenceBatch(features, lengths, mask, kind_arr)
