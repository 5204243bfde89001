"""Circles in the encoders: a box encodes exactly as before (the paper's controllers stay
reproducible), a circle as its bounding box in the same four columns (the width stays 14)."""

from __future__ import annotations

import numpy as np

from neural.encoding import VECTOR_DIM, encode_graphs, encode_trees
from neural.sequences import encode_sequences
from specs.spec import Spec

BOXES = {"A": [1.0, 2.0, 3.0, 4.5], "B": [0.0, 0.5, 0.25, 1.0]}


def test_boxes_encode_as_table_one() -> None:
    """The Table I rows written out by hand: one-hot, interval / 16, box / 5, in float32."""
    got = encode_trees(Spec("F[0,4] in(A) & G[2,8] in(B)", BOXES)).features
    want = np.zeros((5, VECTOR_DIM), dtype=np.float32)
    want[0, 1] = 1.0  # &
    want[1, 3], want[1, 8:10] = 1.0, (0 / 16, 4 / 16)  # F[0,4]
    want[2, 10:14] = np.array([1.0, 2.0, 3.0, 4.5]) / 5.0
    want[3, 4], want[3, 8:10] = 1.0, (2 / 16, 8 / 16)  # G[2,8]
    want[4, 10:14] = np.array([0.0, 0.5, 0.25, 1.0]) / 5.0
    np.testing.assert_array_equal(got, want)


def test_circles_encode_as_their_bounding_boxes() -> None:
    regions = {**BOXES, "C": {"circle": [2.0, 1.0, 0.5]}}
    bbox = {**BOXES, "C": [1.5, 2.5, 0.5, 1.5]}
    for encode in (encode_trees, encode_graphs, encode_sequences):
        for text, twin in (("F[0,4] in(C) & G[0,3] !in(A)", "F[0,4] in(C) & G[0,3] !in(A)"),
                           ("in_circle(2, 1, 0.5) | in(B)", "in(1.5, 2.5, 0.5, 1.5) | in(B)")):
            got = encode([Spec(text, regions), Spec("in(A)", regions)])
            ref = encode([Spec(twin, bbox), Spec("in(A)", bbox)])
            assert got.features.shape[-1] == VECTOR_DIM
            np.testing.assert_array_equal(got.features, ref.features)
