"""The TeLoGraF benchmark form's specifications: circles, horizon 64, four families, random starts.

Drawn as its facts state them (``docs/telograf_form.md`` has the facts and where we differ):

* regions are circles in the workspace less a 5% margin, every two at least ``gap`` apart edge to
  edge; goals of radius U[0.5, 0.75], obstacles of radius U[0.75, 1.5];
* 0-6 obstacles per specification (probabilities ``OBSTACLE_COUNTS``), each ``G[0,T-1] !in(O)``,
  conjoined with the family's formula;
* a reach of goal g: ``F[ta,tb] in(g)``, ta in 0..T-2 and tb in ta+1..T-1; with probability 0.5
  ``F[ta,tb] G[0,d] in(g)`` (reach, then stay d steps, d in 3..9; tb is cut so that tb + d < T);
* the families: ``reach`` (one goal), ``and_or`` (an AND or OR root, even odds; a child slot opens
  a node of the other kind; at most 3 AND/OR levels and 8 goals), ``sequential`` (2-4 goals in
  turn, ``F[a1,e1](in(g1) & F[1,e2](in(g2) & ...))``) and ``until`` (one of :data:`UNTIL_PATTERNS`
  over 2-5 regions: "stay out of X until Y" pairs ``!in(X) U[0,T-1] in(Y)`` and "reach X"
  singles ``F[0,T-1] in(X)``);
* a start: the position uniform in the workspace less the margin, redrawn until it is more than
  ``gap`` outside every circle; for a state of 4 components (the Dubins car) a heading in
  [-pi, pi] and a speed in [0, 1] after it.

Our semantics nest time: a window inside a window counts from the outer one's moment, so the
sequential family's windows split one span of 56-63 steps (its first window starts in 0..7) rather
than all ending in 56..63 as TeLoGraF's absolute windows do. Every draw is seeded by its key
(:func:`draw`), like the templates' (:mod:`specs.sampler`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from specs.sampler import Specification

FAMILIES = ("reach", "and_or", "sequential", "until")
#: P(number of obstacles = 0, 1, ..., 6)
OBSTACLE_COUNTS = (0.20, 0.15, 0.15, 0.15, 0.15, 0.10, 0.10)
#: The until family's patterns: (pairs "stay out of X until Y", singles "reach X") over regions named
#: by letters (K keys, D doors, G the goal); 2 to 5 regions each.
UNTIL_PATTERNS: tuple[tuple[tuple[tuple[str, str], ...], tuple[str, ...]], ...] = (
    ((("D", "K"),), ("D",)),                                   # the door only after the key
    ((("G", "K"),), ("G",)),                                   # the goal only after the key
    ((("D", "K"),), ("D", "G")),                               # key, door, and the goal too
    ((("D", "K"), ("G", "D")), ("G",)),                        # key, then door, then goal
    ((("G", "K1"), ("G", "K2")), ("G",)),                      # both keys before the goal
    ((("D1", "K"), ("D2", "K")), ("D1", "D2")),                # one key opens two doors
    ((("D1", "K1"), ("D2", "K2")), ("D1", "D2")),              # two keys, two doors
    ((("K2", "K1"), ("G", "K2")), ("G",)),                     # a chain of keys to the goal
    ((("D1", "K1"), ("D2", "K2")), ("D1", "D2", "G")),         # two doors and a goal
    ((("D", "K"), ("G", "D")), ("G", "K2")),                   # key, door, goal, and a second key
    ((("G", "K1"), ("G", "K2"), ("G", "K3")), ("G",)),         # three keys before the goal
    ((("D1", "K1"), ("D2", "D1"), ("G", "D2")), ("G",)),       # key, door, door, goal in turn
)


@dataclass(frozen=True)
class FormConfig:
    """The form's sizes: horizon, workspace, radii, gaps and counts (the facts sheet's by default)."""

    T: int = 64
    workspace: tuple[float, float, float, float] = (-5.0, 5.0, -5.0, 5.0)
    margin: float = 0.05
    """share of the workspace's side left free at each edge for centres and starts"""
    gap: float = 1.05
    """edge-to-edge distance between circles, and from a start to every circle"""
    goal_radius: tuple[float, float] = (0.5, 0.75)
    obstacle_radius: tuple[float, float] = (0.75, 1.5)
    max_goals: int = 8
    stay: tuple[int, int] = (3, 9)
    """steps a stay-reach stays, inclusive"""
    tries: int = 2000
    """placements tried per circle (and starts per spec) before a draw starts over"""

    def __post_init__(self) -> None:
        if self.T < 12:
            raise ValueError(f"the TeLoGraF form needs T >= 12, got {self.T}")


class _Placement(Exception):
    """No room left for one more circle (or a start): the draw starts over."""


class _Draw:
    """One specification's draws: its circles as they are placed, and its rng."""

    def __init__(self, rng: np.random.Generator, cfg: FormConfig) -> None:
        self.rng, self.cfg = rng, cfg
        self.circles: dict[str, tuple[float, float, float]] = {}

    def _box(self) -> tuple[float, float, float, float]:
        x0, x1, y0, y1 = self.cfg.workspace
        mx, my = self.cfg.margin * (x1 - x0), self.cfg.margin * (y1 - y0)
        return x0 + mx, x1 - mx, y0 + my, y1 - my

    def circle(self, name: str, radius: tuple[float, float]) -> str:
        """Place circle ``name`` of radius U[radius] at least ``gap`` from the others; its name."""
        r = float(self.rng.uniform(*radius))
        x0, x1, y0, y1 = self._box()
        for _ in range(self.cfg.tries):
            c = (float(self.rng.uniform(x0, x1)), float(self.rng.uniform(y0, y1)))
            if all(math.hypot(c[0] - o[0], c[1] - o[1]) - r - o[2] >= self.cfg.gap for o in self.circles.values()):
                self.circles[name] = (c[0], c[1], r)
                return name
        raise _Placement

    def window(self) -> tuple[int, int]:
        T = self.cfg.T
        ta = int(self.rng.integers(0, T - 1))
        return ta, int(self.rng.integers(ta + 1, T))

    def reach(self, goal: str) -> str:
        """``F[ta,tb] in(goal)``, or with probability 0.5 reach-and-stay ``F[ta,tb] G[0,d] in(goal)``."""
        ta, tb = self.window()
        if self.rng.random() < 0.5:
            d = int(self.rng.integers(self.cfg.stay[0], self.cfg.stay[1] + 1))
            tb = min(tb, self.cfg.T - 1 - d)
            ta = min(ta, tb - 1)
            return f"F[{ta},{tb}] G[0,{d}] in({goal})"
        return f"F[{ta},{tb}] in({goal})"

    def goal(self) -> str:
        return self.circle(f"G{sum(n.startswith('G') for n in self.circles)}", self.cfg.goal_radius)

    def start(self, state_dim: int) -> tuple[float, ...]:
        """The position outside every circle by more than ``gap``; a Dubins car's heading and speed after it."""
        x0, x1, y0, y1 = self._box()
        for _ in range(self.cfg.tries):
            p = (float(self.rng.uniform(x0, x1)), float(self.rng.uniform(y0, y1)))
            if all(math.hypot(p[0] - c[0], p[1] - c[1]) - c[2] > self.cfg.gap for c in self.circles.values()):
                rest = (float(self.rng.uniform(-math.pi, math.pi)), float(self.rng.uniform(0.0, 1.0)))
                return (*p, *rest[:max(0, state_dim - 2)], *(0.0,) * max(0, state_dim - 4))
        raise _Placement


def _and_or(d: _Draw, kind: str, level: int, budget: list[int]) -> str:
    """An AND/OR node of ``kind`` at ``level`` (1-based) over 2-3 slots; ``budget[0]``: goals left.
    A slot opens a node of the other kind (while levels and goals allow) or reaches a new goal."""
    other = "|" if kind == "&" else "&"
    parts: list[str] = []
    for _ in range(int(d.rng.integers(2, 4))):
        if budget[0] <= 0:
            break
        if level < 3 and budget[0] >= 2 and d.rng.random() < 0.4:
            parts.append(f"({_and_or(d, other, level + 1, budget)})")
        else:
            budget[0] -= 1
            parts.append(d.reach(d.goal()))
    return f" {kind} ".join(parts)  # one part (the goals ran out): that part alone


def _sequential(d: _Draw) -> str:
    """2-4 goals in turn: ``F[a,e1](in(g1) & F[1,e2](in(g2) & ...))``, the windows' lengths (each at
    least 2) splitting one span of 56 to 63 steps, the first window starting in 0..7."""
    k = int(d.rng.integers(2, 5))
    span = int(d.rng.integers(56, 64))
    ends = (2 + d.rng.multinomial(span - 2 * k, np.full(k, 1.0 / k))).tolist()
    goals = [d.goal() for _ in range(k)]
    text = f"F[1,{ends[-1]}] in({goals[-1]})"
    for i in range(k - 2, -1, -1):
        lo = min(int(d.rng.integers(0, 8)), ends[i] - 1) if i == 0 else 1
        text = f"F[{lo},{ends[i]}] (in({goals[i]}) & {text})"
    return text


def _until(d: _Draw) -> str:
    pairs, singles = UNTIL_PATTERNS[int(d.rng.integers(len(UNTIL_PATTERNS)))]
    names = sorted({n for p in pairs for n in p} | set(singles))
    for n in names:
        d.circle(n, d.cfg.goal_radius)
    end = d.cfg.T - 1
    parts = [f"(!in({x}) U[0,{end}] in({y}))" for x, y in pairs] + [f"F[0,{end}] in({x})" for x in singles]
    return " & ".join(parts)


def _formula(d: _Draw, family: str) -> str:
    if family == "reach":
        return d.reach(d.goal())
    if family == "and_or":
        return _and_or(d, "&" if d.rng.random() < 0.5 else "|", 1, [d.cfg.max_goals])
    if family == "sequential":
        return _sequential(d)
    return _until(d)


@dataclass(frozen=True)
class Family:
    """A family as a training variant: the trainer batches specs per variant ``id``, and a certified
    set's ``variant`` column names a pair's family (:func:`sample`)."""

    id: str

    def __post_init__(self) -> None:
        if self.id not in FAMILIES:
            raise ValueError(f"unknown family {self.id!r}; choose from {', '.join(FAMILIES)}")


def sample(family: str, rng: np.random.Generator, cfg: FormConfig = FormConfig(), state_dim: int = 2) -> Specification:
    """One specification of ``family`` (:data:`FAMILIES`) with its circles, obstacles and a start."""
    if family not in FAMILIES:
        raise ValueError(f"unknown family {family!r}; choose from {', '.join(FAMILIES)}")
    for _ in range(100):  # a draw without room for its circles or a start starts over (rare at these sizes)
        d = _Draw(rng, cfg)
        try:
            body = _formula(d, family)
            n_obs = int(rng.choice(len(OBSTACLE_COUNTS), p=OBSTACLE_COUNTS))
            obstacles = [d.circle(f"O{i}", cfg.obstacle_radius) for i in range(n_obs)]
            x0 = d.start(state_dim)
        except _Placement:
            continue
        avoid = [f"G[0,{cfg.T - 1}] !in({o})" for o in obstacles]
        text = " & ".join([f"({body})" if ("|" in body or " & " in body) and avoid else body, *avoid])
        regions: dict[str, Any] = {n: {"circle": list(c)} for n, c in d.circles.items()}
        return Specification(text, regions, x0=x0, template="telograf", variant=family, type=family)
    raise ValueError(f"the workspace {cfg.workspace} has no room for the {family} family's circles "
                     f"(radii {cfg.goal_radius} and {cfg.obstacle_radius}, {cfg.gap} apart)")


def draw(family: str, index: int, seed: int = 0, cfg: FormConfig = FormConfig(), state_dim: int = 2) -> Specification:
    """Specification ``index`` of ``family`` for ``seed``: the same in every process (seeded by its key)."""
    key = (FAMILIES.index(family) if family in FAMILIES else -1, int(index))
    if key[0] < 0:
        raise ValueError(f"unknown family {family!r}; choose from {', '.join(FAMILIES)}")
    return sample(family, np.random.default_rng(np.random.SeedSequence(seed, spawn_key=key)), cfg, state_dim)
