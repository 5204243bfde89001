"""The TeLoGraF form's specifications: circles placed and sized as its facts state, the four families'
shapes, starts clear of every circle, and draws seeded by key."""

from __future__ import annotations

import math
import re
from collections import Counter

import numpy as np
import pytest

import stl
from specs import telograf
from specs.telograf import FAMILIES, OBSTACLE_COUNTS, FormConfig, draw

CFG = FormConfig()
N = 150  # draws per family


def _circles(spec: telograf.Specification) -> dict[str, tuple[float, float, float]]:
    out = {}
    for name, region in spec.regions:
        cx, cy, r = (region.cx, region.cy, region.r) if hasattr(region, "cx") else tuple(region)
        out[name] = (cx, cy, r)
    return out


@pytest.fixture(scope="module")
def draws() -> dict[str, list[telograf.Specification]]:
    return {f: [draw(f, i, seed=5, state_dim=4) for i in range(N)] for f in FAMILIES}


def test_circles_are_sized_spaced_and_inside_the_margin(draws: dict) -> None:
    x0, x1, y0, y1 = CFG.workspace
    m = CFG.margin * (x1 - x0)
    for family, specs in draws.items():
        for s in specs:
            circles = _circles(s)
            for name, (cx, cy, r) in circles.items():
                lo, hi = CFG.obstacle_radius if name.startswith("O") else CFG.goal_radius
                assert lo <= r <= hi, (family, name, r)
                assert x0 + m <= cx <= x1 - m and y0 + m <= cy <= y1 - m
            items = list(circles.values())
            for i in range(len(items)):
                for j in range(i):
                    (a, b, r), (c, d, q) = items[i], items[j]
                    assert math.hypot(a - c, b - d) - r - q >= CFG.gap - 1e-9


def test_starts_are_clear_of_every_circle_and_a_dubins_cars_heading_and_speed_follow(draws: dict) -> None:
    for specs in draws.values():
        for s in specs:
            px, py, th, v = s.x0
            assert all(math.hypot(px - cx, py - cy) - r > CFG.gap for cx, cy, r in _circles(s).values())
            assert -math.pi <= th <= math.pi and 0.0 <= v <= 1.0
    assert len(draw("reach", 0, state_dim=2).x0) == 2 and len(draw("reach", 0, state_dim=3).x0) == 3


def test_every_formula_fits_the_horizon_and_avoids_its_obstacles_always(draws: dict) -> None:
    for specs in draws.values():
        for s in specs:
            assert s.formula.horizon <= CFG.T - 1
            obstacles = [n for n, _ in s.regions if n.startswith("O")]
            for o in obstacles:
                assert f"G[0,{CFG.T - 1}] !in({o})" in s.text
            assert stl.parse(s.text) == s.formula  # the canonical text round-trips


def test_obstacle_counts_follow_the_facts_probabilities() -> None:
    counts = Counter(sum(n.startswith("O") for n, _ in draw("reach", i, seed=9).regions) for i in range(1500))
    for k, p in enumerate(OBSTACLE_COUNTS):
        assert abs(counts[k] / 1500 - p) < 0.04, (k, counts[k])


def _goals(s: telograf.Specification) -> int:
    return sum(n.startswith("G") for n, _ in s.regions)


def test_the_families_have_their_shapes(draws: dict) -> None:
    assert all(_goals(s) == 1 for s in draws["reach"])
    assert any("G[0," in s.text.split("!in")[0] for s in draws["reach"])  # some reaches stay
    and_or = [s for s in draws["and_or"]]
    assert all(1 <= _goals(s) <= CFG.max_goals for s in and_or)
    assert any("|" in s.text for s in and_or) and any(_goals(s) >= 4 for s in and_or)
    seq = draws["sequential"]
    assert {_goals(s) for s in seq} == {2, 3, 4}
    for s in seq:  # nested reaches, the span of the goals' windows 56-63 steps
        body = s.text
        windows = [(int(a), int(b)) for a, b in re.findall(r"F\[(\d+),(\d+)\]", body)]
        assert len(windows) == _goals(s) and 56 <= sum(b for _, b in windows) <= 63
        assert windows[0][0] <= 7 and all(a == 1 for a, _ in windows[1:])
    for s in draws["until"]:
        named = [n for n, _ in s.regions if not n.startswith("O")]
        assert 2 <= len(named) <= 5 and " U[0,63] " in s.text
    assert len(telograf.UNTIL_PATTERNS) == 12


def test_draws_are_seeded_by_their_key() -> None:
    a, b = draw("until", 3, seed=1), draw("until", 3, seed=1)
    assert a == b and a.x0 == b.x0
    assert draw("until", 4, seed=1) != a and draw("until", 3, seed=2) != a
    assert a.template == "telograf" and a.variant == a.type == "until"


def test_bad_input_is_refused() -> None:
    with pytest.raises(ValueError, match="unknown family"):
        draw("sideways", 0)
    with pytest.raises(ValueError, match="T >= 12"):
        FormConfig(T=4)
    with pytest.raises(ValueError, match="no room"):
        telograf.sample("and_or", np.random.default_rng(0), FormConfig(workspace=(0.0, 2.0, 0.0, 2.0), tries=5))
