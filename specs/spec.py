"""One specification as one value: the formula, the regions it names and, where the problem has a
start distribution, its start. Functions that need a formula with its regions take a :class:`Spec`."""

from __future__ import annotations

import math
import numbers
from collections import abc
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Mapping, Sequence

from stl.parser import parse
from stl.regions import check_regions, regions_for, regions_from_json
from stl.syntax import Box, Formula

if TYPE_CHECKING:
    from control.problem import ControlProblem

Regions = tuple[tuple[str, Box], ...]


@dataclass(frozen=True)
class Spec:
    """A formula (regions by name), its regions and an optional start; frozen and hashable.

    Built from a mapping or pairs, ``regions`` is stored as checked pairs in the given order;
    every region the formula names must be there, and ``x0``, when given, is finite numbers
    (ValueError otherwise). Text for ``formula`` is parsed.
    """

    formula: Formula
    regions: Regions = ()
    x0: tuple[float, ...] | None = field(default=None, kw_only=True)
    """the start (n,) of a problem with a start distribution; None: the problem's own"""

    def __post_init__(self) -> None:
        phi = parse(self.formula) if isinstance(self.formula, str) else self.formula
        if not isinstance(phi, Formula):
            raise ValueError(f"formula must be an stl.Formula or text, got {type(phi).__name__}")
        regs = self.regions
        pairs = regs.items() if isinstance(regs, abc.Mapping) else regs
        if not isinstance(pairs, (tuple, list, abc.ItemsView)) or not all(
                isinstance(p, tuple) and len(p) == 2 for p in pairs):
            raise ValueError(f"regions must be a mapping name -> [x0, x1, y0, y1] or such pairs, "
                             f"got {type(regs).__name__}")
        checked = regions_for(phi, dict(pairs))
        object.__setattr__(self, "formula", phi)
        object.__setattr__(self, "regions", tuple((str(k), checked[str(k)]) for k, _ in pairs))
        if self.x0 is not None:
            object.__setattr__(self, "x0", _start(self.x0))

    @property
    def regions_dict(self) -> dict[str, Box]:
        """The regions as a fresh dict, in their order."""
        return dict(self.regions)

    @property
    def text(self) -> str:
        """Canonical text of the formula (README, Formulas)."""
        return str(self.formula)

    def started(self, problem: "ControlProblem") -> "ControlProblem":
        """``problem`` from this spec's start (``problem.starting_at(x0)``); itself where x0 is None."""
        return problem if self.x0 is None else problem.starting_at(self.x0)

    @classmethod
    def from_row(cls, formula: Formula | str, regions: str | Mapping[str, Sequence[float]],
                 x0: Sequence[float] | None = None) -> "Spec":
        """A dataset row's spec: formula text, regions as JSON text (or a mapping), an optional start."""
        if isinstance(regions, str):
            regions = regions_from_json(regions)
        elif not isinstance(regions, abc.Mapping):
            raise ValueError(f"regions must be a JSON object as text, got {type(regions).__name__}")
        return cls(formula, check_regions(regions), x0=x0)  # type: ignore[arg-type]


def _start(x0: Any) -> tuple[float, ...]:
    """``x0`` as a tuple of floats, or ValueError: a non-empty sequence of finite real numbers."""
    items = None if isinstance(x0, (str, bytes, abc.Mapping)) or not hasattr(x0, "__len__") else list(x0)
    if not items or not all(isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v)
                            for v in items):
        raise ValueError(f"x0 must be a non-empty sequence of finite numbers (one per state component), "
                         f"got {str(x0)[:60]}")
    return tuple(float(v) for v in items)


def spec_list(formulas: Sequence[Formula | str], regions: Sequence[Mapping[str, Sequence[float]]],
              x0: Any = None) -> list[Spec]:
    """Parallel formulas, regions maps and optional starts (B, n) as specs."""
    if len(formulas) != len(regions):
        raise ValueError(f"{len(formulas)} formulas but {len(regions)} regions maps")
    starts = [None] * len(formulas) if x0 is None else [tuple(float(v) for v in row) for row in x0]
    if len(starts) != len(formulas):
        raise ValueError(f"{len(formulas)} formulas but {len(starts)} starts")
    return [Spec(f, r, x0=s) for f, r, s in zip(formulas, regions, starts)]  # type: ignore[arg-type]


def starts_of(specs: Sequence[Spec]) -> tuple[tuple[float, ...], ...] | None:
    """The specs' starts (B, n) as tuples, None where none has one; ValueError where only some do."""
    given = [s.x0 is not None for s in specs]
    if not any(given):
        return None
    if not all(given):
        raise ValueError(f"{given.count(False)} of {len(specs)} specs have no x0: give every spec a start or none")
    return tuple(s.x0 for s in specs)  # type: ignore[misc]
