"""The paper's published tables: the 19 specification types of Table VII (:data:`PAPER_TYPES`),
its model labels, and the numbers of Tables II, VI and VII (what the study compares with)."""

from __future__ import annotations

import re
from dataclasses import dataclass

from specs.type_keys import type_key
from stl.syntax import Formula


@dataclass(frozen=True)
class PaperType:
    """One row of the paper's Table VII: a specification type (bounds omitted)."""

    row: int
    label: str
    key: str


_PAPER_LABELS = (
    "F∧(F∨F)", "(F∧F)∨F", "F∨F∨F", "F∧(F∨G)", "(F∧F)∨G", "(F∨F)∧G", "F∨(F∧G)", "F∨F∨G",
    "F∧(G∨G)", "(F∧G)∨G", "(F∨G)∧G", "F∨(G∧G)", "F∨G∨G", "G∧(G∨G)", "(G∧G)∨G", "G∨G∨G",
    "FG∧(FG∨FG)", "(FG∧FG)∨FG", "FG∨FG∨FG",
)


def label_formula(label: str) -> Formula:
    """A formula of a Table VII label (``"F∧(F∨G)"``), with dummy bounds and region A."""
    from stl.parser import parse

    leaf = {"FG": "(F[0,8] G[0,8] in(A))", "F": "(F[0,1] in(A))", "G": "(G[0,1] in(A))"}
    text = re.sub(r"FG|F|G", lambda m: leaf[m.group()], label)
    return parse(text.replace("∧", " & ").replace("∨", " | "))


#: Table VII's rows 1..19 in the paper's order; every T1-T4 variant has exactly one.
PAPER_TYPES: tuple[PaperType, ...] = tuple(
    PaperType(i + 1, lab, type_key(label_formula(lab))) for i, lab in enumerate(_PAPER_LABELS)
)
PAPER_ROW_BY_KEY: dict[str, int] = {t.key: t.row for t in PAPER_TYPES}


def paper_type(key_or_formula: str | Formula) -> PaperType:
    """The Table VII row of a type key or formula; ValueError when it is not one of the 19."""
    key = key_or_formula if isinstance(key_or_formula, str) else type_key(key_or_formula)
    row = PAPER_ROW_BY_KEY.get(key)
    if row is None:
        raise ValueError(f"type {key!r} is not one of the paper's 19 Table VII types")
    return PAPER_TYPES[row - 1]


#: Model ids used for the paper's numbers, and the paper's names for them.
PAPER_MODELS = ("seq", "gnn", "tree", "seq_attn", "gnn_attn", "tree_attn")
PAPER_MODEL_LABELS = {
    "seq": "(I) LSTM", "gnn": "(II) GNN", "tree": "(III) Tree LSTM",
    "seq_attn": "(I) Attention LSTM", "gnn_attn": "(II) Attention GNN",
    "tree_attn": "(III) Attention Tree LSTM",
}


@dataclass(frozen=True)
class PaperCell:
    """One Table VII entry as printed (negated robustness) and its sign-flipped robustness."""

    negative_robustness: float
    success: float

    @property
    def robustness(self) -> float:
        return -self.negative_robustness


# Table VII ("Negative averaged robustness and success rate ..."): the robustness column is
# the NEGATIVE of the mean robustness, stored exactly as printed; use PaperCell.robustness
# for the sign-flipped value. Columns: LSTM, GNN, Tree LSTM, then the attention versions.
_TABLE_VII_ROWS = (
    (0.327976, 0.04, -0.301471, 0.84, -0.423321, 0.96, -0.541322, 0.975, -0.227308, 0.86, -0.474158, 0.94),
    (-0.696736, 1.0, -0.626746, 1.0, -0.70485, 1.0, -0.713727, 0.995, -0.6754, 1.0, -0.694092, 1.0),
    (-0.690055, 0.995098, -0.63336, 1.0, -0.702956, 1.0, -0.710401, 1.0, -0.669008, 1.0, -0.689601, 1.0),
    (0.381445, 0.03, -0.284011, 0.84, -0.417159, 0.92, -0.448311, 0.925, -0.167249, 0.8, -0.465502, 0.92),
    (-0.103956, 0.45, -0.254708, 0.86, -0.364633, 0.92, -0.347309, 0.815, -0.144392, 0.76, -0.249271, 0.82),
    (0.656914, 0.065, 0.100892, 0.5, -0.155257, 0.64, -0.103916, 0.67, 0.591498, 0.08, -0.213135, 0.76),
    (-0.701816, 1.0, -0.617034, 1.0, -0.700855, 1.0, -0.721272, 1.0, -0.680011, 1.0, -0.693411, 1.0),
    (-0.692943, 1.0, -0.583235, 1.0, -0.652931, 1.0, -0.706845, 1.0, -0.652286, 1.0, -0.654281, 1.0),
    (0.683614, 0.0, 0.31907, 0.2, -0.162956, 0.6, -0.166623, 0.71, 0.587816, 0.02, -0.015224, 0.56),
    (-0.402167, 0.78, -0.491718, 0.86, -0.454669, 0.82, -0.375936, 0.785, -0.474956, 0.84, -0.517188, 0.86),
    (0.606332, 0.02, 0.050534, 0.54, -0.21149, 0.78, -0.180167, 0.705, 0.569004, 0.04, -0.22129, 0.8),
    (-0.705601, 1.0, -0.628041, 1.0, -0.701515, 1.0, -0.7172, 1.0, -0.683054, 1.0, -0.694087, 1.0),
    (-0.67938, 1.0, -0.59546, 1.0, -0.635411, 1.0, -0.700237, 1.0, -0.634373, 1.0, -0.661482, 1.0),
    (0.397373, 0.0, -0.10246, 0.62, -0.27755, 0.76, -0.173673, 0.725, 0.283947, 0.2, -0.278279, 0.8),
    (-0.49999, 0.855, -0.487519, 0.94, -0.564431, 0.92, -0.478985, 0.9, -0.472312, 0.88, -0.527234, 0.94),
    (-0.603754, 0.97549, -0.42549, 0.882353, -0.400755, 0.931373, -0.60662, 0.955882, -0.471917, 0.95098,
     -0.474357, 0.941176),
    (0.388273, 0.0, -0.47417, 1.0, -0.483941, 0.96, -0.553777, 0.99, 0.043371, 0.46, -0.505987, 0.98),
    (-0.678117, 1.0, -0.623349, 1.0, -0.703507, 1.0, -0.69522, 1.0, -0.653996, 1.0, -0.68987, 1.0),
    (-0.631755, 0.985294, -0.621294, 1.0, -0.696392, 1.0, -0.606398, 0.97549, -0.641196, 1.0, -0.676629, 1.0),
)

#: model id -> 19 cells, row 1 first (row i is ``PAPER_TYPES[i-1]``).
PAPER_TABLE_VII: dict[str, tuple[PaperCell, ...]] = {
    m: tuple(PaperCell(r[2 * j], r[2 * j + 1]) for r in _TABLE_VII_ROWS) for j, m in enumerate(PAPER_MODELS)
}

#: Table II: model id -> (mean robustness, success rate) over the T1-T4 test set.
PAPER_TABLE_II: dict[str, tuple[float, float]] = {
    "seq": (0.23, 0.62), "gnn": (0.46, 0.89), "tree": (0.50, 0.92),
    "seq_attn": (0.51, 0.91), "gnn_attn": (0.27, 0.70), "tree_attn": (0.52, 0.93),
}

#: Table VI: model id -> template -> (mean robustness, success rate) on T'1-T'3
#: (models trained on T1-T4 only).
PAPER_TABLE_VI: dict[str, dict[str, tuple[float, float]]] = {
    "seq_attn": {"T'1": (0.59, 1.00), "T'2": (0.42, 0.85), "T'3": (0.37, 0.81)},
    "tree_attn": {"T'1": (-0.35, 0.32), "T'2": (-0.18, 0.56), "T'3": (0.44, 0.89)},
}
