"""Drawing specifications: regions, bounds and formulas of the templates' variants, every draw
from an explicit Generator or seed (:func:`as_generator`); :func:`sampler_for` a problem's sampler."""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING, Mapping, Sequence

import numpy as np

from control.systems import HORIZON
from specs.spec import Spec
from specs.templates import LeafBound, Variant, check_fg_window, variant_by_id, variants
from specs.type_keys import type_key, variant_key
from stl.measures import region_names
from stl.regions import regions_to_json
from stl.syntax import Box, Formula

if TYPE_CHECKING:
    from control.problem import ControlProblem


@dataclass(frozen=True)
class SamplerConfig:
    """How bounds and regions are drawn (defaults: the paper's experiment)."""

    horizon: int = HORIZON
    """T: F/G leaves draw integers 0 <= tau < tau' <= T; FG leaves F[0,T-tau] G[0,tau]."""
    fg_tau_min: int = 1
    """Smallest tau of an FG leaf."""
    fg_tau_max: int | None = None
    """Largest tau of an FG leaf; None means T // 2 (the paper's 8 for T = 16)."""
    workspace: tuple[float, float] = (0.0, 5.0)
    """Regions lie inside [lo, hi]^2."""
    side: float = 1.5
    """Side of the square regions."""
    max_tries: int = 10_000
    """Region configurations drawn before giving up (rejection sampling)."""
    fg_window: str = "table"
    """FG leaves: ``table`` is Table III's ``F[0,T-tau] G[0,tau]`` (the stay ends by T);
    ``figure`` is ``F[0,T] G[0,tau]``, the form of the paper's Figure 3 caption (e.g.
    ``F[0,16] G[0,2]`` at T = 16), whose stay may be cut short by the end of the trajectory
    when windows are cut at T (as here, :func:`stl.semantics.window_steps`, and as stlcg's
    last-value padding does). That formula's horizon is T + tau, which synthesis refuses, so
    the leaf is written as its equal at t = 0 within the horizon, robustness included:
    ``(F[0,T-tau] G[0,tau] in(A)) | (G[T,T] in(A))``."""

    def __post_init__(self) -> None:
        if self.horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {self.horizon}")
        if not 0 <= self.fg_tau_min <= self.fg_tau_hi <= self.horizon:
            raise ValueError(f"need 0 <= fg_tau_min <= fg_tau_max <= horizon, got "
                             f"{self.fg_tau_min}, {self.fg_tau_hi}, {self.horizon}")
        check_fg_window(self.fg_window)
        lo, hi = self.workspace
        if not (self.side > 0 and hi - lo >= self.side):
            raise ValueError(f"a square of side {self.side} does not fit in [{lo}, {hi}]")

    @property
    def fg_tau_hi(self) -> int:
        return self.horizon // 2 if self.fg_tau_max is None else self.fg_tau_max


@dataclass(frozen=True)
class Specification(Spec):
    """A sampled specification: a :class:`~specs.spec.Spec` with the template, variant and type
    key it was drawn from."""

    template: str = ""
    variant: str = ""
    type: str = ""

    def to_record(self) -> dict[str, str]:
        """Dataset columns: formula, regions (JSON text), template, variant, type."""
        return {"formula": self.text, "regions": regions_to_json(self.regions),
                "template": self.template, "variant": self.variant, "type": self.type}

    def __str__(self) -> str:
        return self.text


def as_generator(rng: np.random.Generator | int) -> np.random.Generator:
    """An explicit Generator, or a fresh one from an integer seed; never global state."""
    if isinstance(rng, np.random.Generator):
        return rng
    if isinstance(rng, (int, np.integer)) and not isinstance(rng, bool):
        return np.random.default_rng(int(rng))
    raise ValueError(f"pass a numpy.random.Generator or an integer seed, got {rng!r}")


def interval_pairs(horizon: int = HORIZON) -> np.ndarray:
    """All integer pairs 0 <= tau < tau' <= horizon, shape (P, 2) (P = 136 for T = 16)."""
    return np.array([(a, b) for a in range(horizon + 1) for b in range(a + 1, horizon + 1)], dtype=np.int64)


def sample_regions(names: Sequence[str], rng: np.random.Generator | int,
                   config: SamplerConfig = SamplerConfig()) -> tuple[tuple[str, Box], ...]:
    """Pairwise non-overlapping ``side x side`` squares inside the workspace.

    Lower-left corners are uniform, and whole configurations are redrawn until no two
    squares overlap (touching edges allowed), i.e. uniform over valid configurations.
    """
    rng = as_generator(rng)
    lo, hi = config.workspace
    s, n = config.side, len(names)
    chunk = 64
    for _ in range(0, config.max_tries, chunk):
        # the first configuration of the chunk without an overlap, checked in Python: the first
        # one usually is, and numpy's broadcast check of all 64 cost 5x the draw
        corners = rng.uniform(lo, hi - s, size=(chunk, n, 2))
        for k in range(chunk):
            c = corners[k].tolist()
            if not any(abs(c[i][0] - c[j][0]) < s and abs(c[i][1] - c[j][1]) < s
                       for i in range(n) for j in range(i + 1, n)):
                return tuple((name, (x, x + s, y, y + s)) for name, (x, y) in zip(names, c))
    raise RuntimeError(f"could not place {n} non-overlapping {s}x{s} squares in [{lo}, {hi}]^2 "
                       f"after {config.max_tries} tries")


def sample_bounds(v: Variant, rng: np.random.Generator | int,
                  config: SamplerConfig = SamplerConfig()) -> tuple[LeafBound, ...]:
    """Leaf bounds of a variant: (tau, tau') uniform over valid pairs, or tau for FG leaves."""
    rng = as_generator(rng)
    pairs = _pairs(config.horizon)
    out: list[LeafBound] = []
    for kind in v.leaves:
        if kind == "FG":
            out.append(int(rng.integers(config.fg_tau_min, config.fg_tau_hi + 1)))
        else:
            a, b = pairs[rng.integers(len(pairs))]
            out.append((int(a), int(b)))
    return tuple(out)


@lru_cache(maxsize=8)
def _pairs(horizon: int) -> np.ndarray:
    return interval_pairs(horizon)


def sample_spec(v: Variant | str, rng: np.random.Generator | int,
                config: SamplerConfig = SamplerConfig()) -> Specification:
    """One specification of a variant (or variant id): random bounds and regions."""
    v = variant_by_id(v) if isinstance(v, str) else v
    rng = as_generator(rng)
    bounds = sample_bounds(v, rng, config)
    phi = v.instantiate(bounds, horizon=config.horizon, fg_window=config.fg_window)
    regions = sample_regions(v.region_names, rng, config)
    return Specification(phi, regions, v.template, v.id, variant_key(v))


def sample_batch(vs: Sequence[Variant] | None, rng: np.random.Generator | int,
                 config: SamplerConfig = SamplerConfig()) -> list[Specification]:
    """One specification per variant (default: the 54 of T1-T4), as in each training iteration."""
    vs = variants() if vs is None else vs
    rng = as_generator(rng)
    return [sample_spec(v, rng, config) for v in vs]


def specification(formula: Formula | str, regions: Mapping[str, Sequence[float]],
                  template: str = "", variant: str = "") -> Specification:
    """Wrap any formula and regions map (e.g. a dataset row) as a Specification."""
    from stl.parser import parse
    from stl.regions import check_regions

    phi = parse(formula) if isinstance(formula, str) else formula
    regs = check_regions(regions)
    missing = [n for n in region_names(phi) if n not in regs]
    if missing:
        raise ValueError(f"formula names regions {missing} that the regions map lacks")
    return Specification(phi, tuple(sorted(regs.items())), template, variant, type_key(phi))


def sampler_for(problem: "ControlProblem") -> SamplerConfig:
    """The template sampler for a problem: its horizon, regions inside its workspace (the square
    both axes share). The paper's problem gives the paper's sampler."""
    x0, x1, y0, y1 = problem.workspace
    return SamplerConfig(horizon=problem.T, workspace=(max(x0, y0), min(x1, y1)))
