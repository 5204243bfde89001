"""One dispatch over the node classes: their metadata is complete, and a node class that a
place has no case for raises a TypeError naming it there, never a wrong value.

Three stand-ins for a node class added later: ``Next`` (an operator with full metadata),
``Near`` (a predicate with metadata, sharing the box rules' kind) and ``Bare`` (a Formula
subclass with no metadata at all).
"""

from __future__ import annotations

import dataclasses
from typing import Callable, ClassVar

import numpy as np
import pytest
import torch
from strategies import alt_text, naive_signal

import stl
from neural import encoding, sequences
from specs import type_keys
from specs.spec import Spec
from stl import smooth_torch, syntax
from stl.printer import to_text
from stl.rtamt_syntax import to_rtamt
from stl.semantics import KINDS, compile_plan, halfspaces, kind_of
from stl.stlcgpp_syntax import to_stlcgpp
from stl.syntax import (
    LOOSE, NODE_CLASSES, PREFIX, TIGHT, And, Formula, InRegion, NodeInfo, Visitor, bare_operand, node_info,
)

REGIONS = {"A": (0.0, 1.0, 0.0, 1.0)}
STATES = np.zeros((5, 3))


@dataclasses.dataclass(frozen=True, slots=True)
class Next(Formula):
    info: ClassVar[NodeInfo] = NodeInfo("X", 1, "X", temporal=True, binding=PREFIX)

    a: int
    b: int
    arg: Formula

    @property
    def children(self) -> tuple[Formula, ...]:
        return (self.arg,)

    @property
    def horizon(self) -> int:
        return self.b + self.arg.horizon


@dataclasses.dataclass(frozen=True, slots=True)
class Near(Formula):
    info: ClassVar[NodeInfo] = NodeInfo("box", 0, binding=TIGHT)

    name: str

    @property
    def horizon(self) -> int:
        return 0


@dataclasses.dataclass(frozen=True, slots=True)
class Bare(Formula):
    @property
    def horizon(self) -> int:
        return 0


DUMMIES = {
    "Next": And(InRegion("A"), Next(0, 2, InRegion("A"))),
    "Near": And(InRegion("A"), Near("A")),
    "Bare": And(InRegion("A"), Bare()),
}


# ------------------------------------------------------------ metadata ----


def _all_subclasses(cls: type) -> set[type]:
    out = set()
    for sub in cls.__subclasses__():
        out |= {sub} | _all_subclasses(sub)
    return out


def _example(cls: type) -> Formula:
    """One instance of each node class, from the canonical text of a formula that holds it."""
    texts = {"TrueF": "true", "FalseF": "false", "InRegion": "in(A)", "InBox": "in(0, 1, 2, 3)",
             "InCircle": "in_circle(0, 1, 2)",
             "Compare": "x[2] <= 1.5", "Not": "!in(A)", "And": "in(A) & in(B)", "Or": "in(A) | in(B)",
             "Eventually": "F[1,3] in(A)", "Always": "G[1,3] in(A)", "Until": "in(A) U[1,3] in(B)"}
    phi = stl.parse(texts[cls.__name__])
    assert type(phi) is cls
    return phi


def test_node_classes_are_every_formula_class_of_the_syntax() -> None:
    # (``slots=True`` leaves the pre-slots copy of each class behind as a subclass too)
    defined = {c for c in _all_subclasses(Formula) if vars(syntax).get(c.__name__) is c}
    assert set(NODE_CLASSES) == defined and len(NODE_CLASSES) == len(defined)


@pytest.mark.parametrize("cls", NODE_CLASSES, ids=lambda c: c.__name__)
def test_every_node_class_declares_consistent_metadata(cls: type) -> None:
    info = cls.__dict__.get("info")
    assert isinstance(info, NodeInfo)
    phi = _example(cls)
    assert node_info(phi) is info
    assert info.kind in KINDS and kind_of(phi) == info.kind
    assert info.arity == len(phi.children)
    assert (info.symbol is None) == (info.arity == 0)
    assert info.temporal == hasattr(phi, "a") == hasattr(phi, "b")
    assert info.binding in (LOOSE, PREFIX, TIGHT)
    assert stl.parse(str(phi)) == phi


def test_the_kinds_are_exactly_the_semantics_rules() -> None:
    assert {c.info.kind for c in NODE_CLASSES} == set(KINDS)


def test_bracket_rule() -> None:
    f, a, cmp, u = stl.parse("F[0,1] in(A)"), InRegion("A"), stl.parse("x[0] > 1"), stl.parse("in(A) U[0,1] in(B)")
    neg = stl.Not(a)
    assert bare_operand(a, neg) and bare_operand(f, neg) and not bare_operand(cmp, neg) and not bare_operand(u, neg)
    both = And(a, a)
    assert bare_operand(a, both) and not bare_operand(f, both) and not bare_operand(cmp, both)


def test_metadata_is_not_inherited() -> None:
    @dataclasses.dataclass(frozen=True, slots=True)
    class MyAnd(And):
        pass

    with pytest.raises(TypeError, match="MyAnd"):
        node_info(MyAnd(InRegion("A"), InRegion("A")))
    with pytest.raises(TypeError, match="MyAnd"):
        stl.robustness(MyAnd(InRegion("A"), InRegion("A")), STATES, REGIONS)


def test_a_visitor_has_no_default_case() -> None:
    class OnlyAtoms(Visitor):
        def visit_InRegion(self, node: InRegion) -> str:
            return node.name

    assert OnlyAtoms().visit(InRegion("A")) == "A"
    with pytest.raises(TypeError, match="no case for And nodes in .*OnlyAtoms"):
        OnlyAtoms().visit(And(InRegion("A"), InRegion("A")))
    with pytest.raises(TypeError, match="not an STL formula node: int"):
        OnlyAtoms().visit(3)  # type: ignore[arg-type]


# ------------------------------------------------- an unhandled class ----


def _places() -> dict[str, Callable[[Formula], object]]:
    def casadi_robustness(phi: Formula) -> object:
        smooth_casadi = pytest.importorskip("stl.smooth_casadi")
        return smooth_casadi.robustness(phi, STATES, REGIONS, beta=10.0)

    return {
        "exact": lambda phi: stl.robustness(phi, STATES, REGIONS),
        "exact batch": lambda phi: stl.robustness_batch([phi], STATES[None], REGIONS),
        "plan": lambda phi: compile_plan([phi], REGIONS),
        "smooth torch": lambda phi: smooth_torch.robustness(phi, torch.as_tensor(STATES), REGIONS, 10.0),
        "smooth torch batch": lambda phi: smooth_torch.robustness_batch(
            [phi], torch.as_tensor(STATES[None]), REGIONS, 10.0),
        "smooth casadi": casadi_robustness,
        "type key": type_keys.type_key,
        "sequences": lambda phi: sequences.encode_sequences(phi, REGIONS),
        "trees": lambda phi: encoding.encode_trees(phi, REGIONS),
        "graphs": lambda phi: encoding.encode_graphs(phi, REGIONS),
        "token texts": sequences.token_texts,
        "rtamt text": lambda phi: to_rtamt(phi, REGIONS, 5),
        "stlcg++ modules": lambda phi: to_stlcgpp(phi, REGIONS),
        "naive reference": lambda phi: naive_signal(phi, STATES, REGIONS),
        "alternative text": lambda phi: alt_text(phi, np.random.default_rng(0)),
        "milp read counts": lambda phi: [_milp_reads(16).visit(node, 0, 1) for node in phi.walk()],
    }


def _milp_reads(T: int):  # noqa: ANN202  (oracle.stl_milp's count of each value's reads: a strict visitor)
    from oracle.stl_milp import _Reads

    return _Reads(T)


PLACES = _places()


@pytest.mark.parametrize("place", list(PLACES))
@pytest.mark.parametrize("dummy", list(DUMMIES))
def test_an_unhandled_node_class_raises_everywhere(place: str, dummy: str) -> None:
    with pytest.raises(TypeError, match=dummy):
        PLACES[place](DUMMIES[dummy])


def test_the_printer_writes_operators_from_their_metadata_alone() -> None:
    assert to_text(DUMMIES["Next"]) == "in(A) & (X[0,2] in(A))"
    for dummy in ("Near", "Bare"):  # an atom needs its own case
        with pytest.raises(TypeError, match=dummy):
            to_text(DUMMIES[dummy])


def test_semantics_helpers_raise_for_an_unhandled_class() -> None:
    with pytest.raises(TypeError, match="no semantic rule for Next"):
        kind_of(Next(0, 1, InRegion("A")))
    with pytest.raises(TypeError, match="Near"):
        halfspaces(Near("A"), REGIONS)
    with pytest.raises(TypeError, match="Bare"):
        kind_of(Bare())


@pytest.mark.parametrize("dummy", list(DUMMIES))
def test_the_oracle_raises_for_an_unhandled_class(dummy: str) -> None:
    pytest.importorskip("casadi")
    from oracle import nlp, relaxation
    from oracle.result import OracleStatus

    phi = DUMMIES[dummy]
    with pytest.raises(TypeError, match=dummy):
        nlp.skeleton(phi)
    with pytest.raises(TypeError, match=dummy):
        nlp.structure_key(phi)
    with pytest.raises(TypeError, match=dummy):
        relaxation.relaxation_bound(Spec(phi, REGIONS))
    with pytest.raises(TypeError, match=dummy):
        relaxation.milp_robustness(Spec(phi, REGIONS), np.zeros((17, 3)))
    res = nlp.NLPOracle().solve(Spec(phi, REGIONS))  # a crash is caught: unknown, with the reason
    assert res.status is OracleStatus.UNKNOWN and dummy in res.reason
