"""Formulas as stlcg++ (``stlcgpp`` 0.0.2) formula modules, for the comparison tests and the benchmark.

stlcg++ is imported inside :func:`to_stlcgpp`, so that ``stl`` never needs it (it is a test
dependency only). What stlcg++ 0.0.2 does, read from ``stlcgpp/formula.py`` and pinned by
``tests/stl/test_stlcgpp.py``:

* A formula is a ``torch.nn.Module`` evaluated on one signal ``(L, n)``, time first and
  forward in time (no reversal); ``robustness_trace`` gives ``(L,)``, ``robustness`` its
  entry at t = 0. It does not batch: a batch goes through ``torch.vmap``.
* ``approx_method="true"`` is the exact max/min; ``"logsumexp"`` with ``temperature=beta``
  is ours (``max ~ (1/beta) logsumexp(beta a)``). ``And``/``Or`` flatten nested chains into
  one n-ary min/max, which equals our nested binary one (log-sum-exp is associative).
* ``F[a,b]`` / ``G[a,b]`` take the max / min over ``t+a .. t+b``; ``p U[a,b] q`` is the max
  over ``t1`` of ``min(q(t1), min over [t, t1] of p)``, p at ``t1`` included, as ours.
* Past the end of the signal it pads with ``-large_number`` (``-1e9``) for F, G and U alike
  (``padding=None``). For F and U that is our cut window (an empty one gives ``-1e9`` for
  our ``-inf``); for G it is not: a G window that runs past T gives ``-1e9``, where ours
  takes the min over the part inside. The two agree on formulas whose windows fit.

Our predicates are written with stlcg++'s ``GreaterThan`` (``x - c``) and ``LessThan``
(``c - x``): the same floating-point operations as ours. stlcg++ has no Boolean constants,
so ``true``/``false`` raise. A circle is stlcg++'s ``GreaterThan`` of a ``Predicate`` whose
function is the signed distance ``r - |q - c|`` (written with torch here: stlcg++ has no circle).
"""

from __future__ import annotations

from typing import Any, Mapping

from stl.shapes import Circle
from stl.syntax import (
    Always, And, Compare, Eventually, FalseF, Formula, InBox, InCircle, InRegion, Not, Or, TrueF, Until, Visitor,
)


class _Component:
    """State component ``index`` of a ``(L, n)`` signal: the function of an stlcg++ ``Predicate``."""

    def __init__(self, index: int) -> None:
        self.index = index

    def __call__(self, signal: Any) -> Any:
        return signal[..., self.index]


class _SignedDistance:
    """``r - |q - c|`` of a ``(L, n)`` signal's position: the function of a circle's stlcg++ ``Predicate``."""

    def __init__(self, circle: Circle) -> None:
        self.cx, self.cy, self.r = (float(v) for v in circle.params)

    def __call__(self, signal: Any) -> Any:
        return self.r - ((signal[..., 0] - self.cx) ** 2 + (signal[..., 1] - self.cy) ** 2).sqrt()


class _StlcgppModules(Visitor):
    def __init__(self, regions: Mapping[str, Any], module: Any) -> None:
        self.regions, self.f = regions, module
        self.components: dict[int, Any] = {}

    def component(self, index: int) -> Any:
        if index not in self.components:
            self.components[index] = self.f.Predicate(f"x{index}", _Component(index))
        return self.components[index]

    def box(self, x0: float, x1: float, y0: float, y1: float) -> Any:
        f, px, py = self.f, self.component(0), self.component(1)
        return f.And(f.And(f.GreaterThan(px, float(x0)), f.LessThan(px, float(x1))),
                     f.And(f.GreaterThan(py, float(y0)), f.LessThan(py, float(y1))))

    def visit_TrueF(self, node: TrueF) -> Any:
        raise ValueError("stlcg++ has no Boolean constants: true cannot be translated")

    def visit_FalseF(self, node: FalseF) -> Any:
        raise ValueError("stlcg++ has no Boolean constants: false cannot be translated")

    def circle(self, circle: Circle) -> Any:
        return self.f.GreaterThan(self.f.Predicate("circle", _SignedDistance(circle)), 0.0)

    def visit_InRegion(self, node: InRegion) -> Any:
        if node.name not in self.regions:
            raise ValueError(f"unknown region {node.name!r}")
        region = self.regions[node.name]
        return self.circle(region) if isinstance(region, Circle) else self.box(*region)

    def visit_InCircle(self, node: InCircle) -> Any:
        return self.circle(node.circle)

    def visit_InBox(self, node: InBox) -> Any:
        return self.box(*node.box)

    def visit_Compare(self, node: Compare) -> Any:
        cls = self.f.GreaterThan if node.op in (">", ">=") else self.f.LessThan
        return cls(self.component(node.index), float(node.value))

    def visit_Not(self, node: Not) -> Any:
        return self.f.Negation(self.visit(node.arg))

    def visit_And(self, node: And) -> Any:
        return self.f.And(self.visit(node.left), self.visit(node.right))

    def visit_Or(self, node: Or) -> Any:
        return self.f.Or(self.visit(node.left), self.visit(node.right))

    def visit_Eventually(self, node: Eventually) -> Any:
        return self.f.Eventually(self.visit(node.arg), [node.a, node.b])

    def visit_Always(self, node: Always) -> Any:
        return self.f.Always(self.visit(node.arg), [node.a, node.b])

    def visit_Until(self, node: Until) -> Any:
        return self.f.Until(self.visit(node.left), self.visit(node.right), [node.a, node.b])


def to_stlcgpp(phi: Formula, regions: Mapping[str, Any] | None = None) -> Any:
    """stlcg++'s formula module for ``phi``; evaluate it on one ``(L, n)`` signal."""
    from stlcgpp import formula as module  # a test dependency: imported only here

    return _StlcgppModules(regions or {}, module).visit(phi)
