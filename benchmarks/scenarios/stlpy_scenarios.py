"""stlpy 0.3.0's benchmark scenarios (Kurtz & Lin) in our grammar, and the files they are kept in.

    .venv/bin/python benchmarks/scenarios/stlpy_scenarios.py          # rewrite the files
    .venv/bin/python benchmarks/scenarios/stlpy_scenarios.py --check  # exit 1 if one is stale

Each :class:`Scenario` is one stlpy benchmark class with the parameters of stlpy's own example
script (``examples/*.py``: regions, horizon, ``x0``, control and state bounds), translated as
README.md beside this file explains. :func:`formula_text` scales a formula to any horizon the
way stlpy's constructor does (its ``T`` argument). :func:`write` puts, per scenario,

* ``<slug>/problem.json``: a problem file (README, "Problems"), stlpy's DoubleIntegrator
  as a ``linear`` system (stlpy's A, B: *not* our exact ``double_integrator``);
* ``<slug>/regions.json``: the named boxes (a regions file);
* ``<slug>/formula.stl``: the formula at the default horizon, canonical text, one line;
* ``<slug>/problem_T<k>.json`` and ``formula_T<k>.stl`` for each extra horizon of the sweep;

and ``index.json``: every scenario's files and the stlpy constructor that builds the same
scenario (``benchmarks/scenarios/stlpy_worker.py`` reads it). Only numpy is needed here: the
random scenarios redraw stlpy's instances with numpy's legacy global generator, which is what
stlpy seeds (``np.random.seed``), in stlpy's order of draws.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

ROOT = Path(__file__).resolve().parent
Box = tuple[float, float, float, float]

#: stlpy's ``DoubleIntegrator(2)``: x = (p_x, p_y, v_x, v_y), p' = p + v, v' = v + u (no 1/2 u term).
STLPY_A = [[1.0, 0.0, 1.0, 0.0], [0.0, 1.0, 0.0, 1.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
STLPY_B = [[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]
#: The horizons the benchmark sweeps for the scenarios whose formulas scale with T.
SWEEP = (25, 50, 100)


@dataclass(frozen=True)
class Scenario:
    """One stlpy benchmark: its regions, a formula builder, the problem around it."""

    name: str
    """stlpy's class name (``RandomMultitarget`` twice: two seeds, two names)"""
    slug: str
    """folder under benchmarks/scenarios/"""
    T: int
    """stlpy's example horizon"""
    regions: dict[str, Box]
    build: Callable[[int], str]
    """horizon -> formula text (named regions), as stlpy's constructor builds it for that T"""
    x0: tuple[float, ...]
    x_min: tuple[float, ...]
    x_max: tuple[float, ...]
    workspace: tuple[float, float, float, float]
    """stlpy's plot limits (``add_to_plot``)"""
    stlpy: dict[str, Any]
    """``{"class": ..., "kwargs": {...}, "simplify": bool}``: stlpy's constructor (``T`` filled in per
    horizon) and whether the example script calls ``spec.simplify()``"""
    horizons: tuple[int, ...] = ()
    """extra horizons written to files (the sweep)"""
    u_max: float = 0.5
    notes: str = ""
    extra: dict[str, Any] = field(default_factory=dict)
    """instance data worth recording (seeds, draws)"""

    def problem(self, T: int | None = None) -> dict[str, Any]:
        """The problem file's object at horizon T (default: the scenario's)."""
        return {"system": {"kind": "linear", "A": STLPY_A, "B": STLPY_B,
                           "u_min": [-self.u_max, -self.u_max], "u_max": [self.u_max, self.u_max]},
                "T": self.T if T is None else T, "x0": list(self.x0), "x_min": list(self.x_min),
                "x_max": list(self.x_max), "workspace": list(self.workspace)}

    def formula(self, T: int | None = None) -> str:
        """Canonical text of the formula at horizon T (default: the scenario's)."""
        import stl

        return str(stl.parse(self.build(self.T if T is None else T)))

    def files(self, T: int | None = None) -> tuple[str, str]:
        """(problem file, formula file) names at horizon T, relative to benchmarks/scenarios/."""
        if T is None or T == self.T:
            return f"{self.slug}/problem.json", f"{self.slug}/formula.stl"
        return f"{self.slug}/problem_T{T}.json", f"{self.slug}/formula_T{T}.stl"


# ------------------------------------------------------------ helpers ----


def _all(parts: list[str], op: str) -> str:
    """``a op b op c``, each part bracketed (our & and | are binary, left-associative: the
    value is the min / max over all parts either way)."""
    return f" {op} ".join(f"({p})" for p in parts)


def _avoid(names: list[str]) -> str:
    """stlpy's ``outside_rectangle_formula``: the max of the four outward distances, which is
    exactly our ``!in(O)`` (the negated min of the inward ones)."""
    return _all([f"!in({n})" for n in names], "&")


def _stlpy_until(p: str, q: str, a: int, b: int) -> str:
    """stlpy's ``p.until(q, 0, b)``: max over t' in [0, b] of min(q(t'), min over [0, t') of p).

    Ours requires p on [0, t'] (inclusive). ``(p | q) U[0,b] q`` is stlpy's value exactly: at t'
    the extra ``p | q >= q`` cannot lower the min; before t', where ``p | q`` draws on q instead
    of p, the first step s with q(s) >= w (w the value reached) is a t' with p >= w on [0, s).
    Only for a = 0: stlpy's left operand then starts at the current step, as ours does."""
    if a != 0:
        raise ValueError("stlpy's until with a > 0 checks p only from t + a on: no translation here")
    return f"(({p}) | ({q})) U[{a},{b}] ({q})"


def _legacy_uniform(seed: int) -> Callable[[float, float], float]:
    """stlpy's draws: ``np.random.seed(seed)`` then ``np.random.uniform(lo, hi)`` one at a time.
    A RandomState with the same seed gives the same stream without touching the global one."""
    state = np.random.RandomState(seed)
    return lambda lo, hi: float(state.uniform(lo, hi))


# ----------------------------------------------------------- scenarios ----

# examples/*.py's bounds: |u_i| <= 0.5; 0 <= p <= 10, |v_i| <= 1 (DoorPuzzle: p <= (15, 10), |v_i| <= 2)
_X_MIN = (0.0, 0.0, -1.0, -1.0)
_X_MAX = (10.0, 10.0, 1.0, 1.0)


def reach_avoid() -> Scenario:
    goal, obstacle = (7.0, 8.0, 8.0, 9.0), (3.0, 5.0, 4.0, 6.0)
    return Scenario(
        "ReachAvoid", "reach_avoid", 10, {"G": goal, "O": obstacle},
        lambda T: f"(G[0,{T}] !in(O)) & (F[0,{T}] in(G))",
        (1.0, 2.0, 0.0, 0.0), _X_MIN, _X_MAX, (0.0, 10.0, 0.0, 10.0),
        {"class": "ReachAvoid", "kwargs": {"goal_bounds": list(goal), "obstacle_bounds": list(obstacle)}},
        notes="examples/reach_avoid.py defines these bounds but leaves AddControlBounds/AddStateBounds "
              "commented out; we impose them (a problem file needs control bounds)")


def either_or() -> Scenario:
    goal, t1, t2, obstacle, dwell = (7.0, 8.0, 8.0, 9.0), (1.0, 2.0, 6.0, 7.0), (7.0, 8.0, 4.5, 5.5), \
        (3.0, 5.0, 4.0, 6.0), 5
    return Scenario(
        "EitherOr", "either_or", 20, {"G": goal, "T1": t1, "T2": t2, "O": obstacle},
        lambda T: f"(F[0,{T - dwell}] ((G[0,{dwell}] in(T1)) | (G[0,{dwell}] in(T2)))) & (G[0,{T}] !in(O)) "
                  f"& (F[0,{T}] in(G))",
        (2.0, 2.0, 0.0, 0.0), _X_MIN, _X_MAX, (0.0, 10.0, 0.0, 10.0),
        {"class": "EitherOr", "kwargs": {"goal": list(goal), "target_one": list(t1), "target_two": list(t2),
                                         "obstacle": list(obstacle), "T_dwell": dwell},
         "simplify": True},
        horizons=SWEEP, extra={"T_dwell": dwell},
        notes="the dwell time stays 5 at every horizon (stlpy's T_dwell argument); F's window is [0, T - 5]")


def narrow_passage() -> Scenario:
    obstacles = [(2.0, 5.0, 4.0, 6.0), (5.5, 9.0, 3.8, 5.7), (4.6, 8.0, 0.5, 3.5), (2.2, 4.4, 6.4, 11.0)]
    goals = [(7.0, 8.0, 8.0, 9.0), (9.5, 10.5, 1.5, 2.5)]
    regions = {f"O{i + 1}": b for i, b in enumerate(obstacles)} | {f"G{i + 1}": b for i, b in enumerate(goals)}
    return Scenario(
        "NarrowPassage", "narrow_passage", 25, regions,
        lambda T: f"(F[0,{T}] ({_all(['in(G1)', 'in(G2)'], '|')})) & (G[0,{T}] ({_avoid(['O1', 'O2', 'O3', 'O4'])}))",
        (3.0, 3.6, 0.0, 0.0), _X_MIN, _X_MAX, (0.0, 12.0, 0.0, 12.0),
        {"class": "NarrowPassage", "kwargs": {}, "simplify": True}, horizons=SWEEP,
        notes="G2 reaches past the state bound p_x <= 10: inside it the best robustness is 0.5 at p_x = 10")


def _random_multitarget(name: str, slug: str, seed: int, horizons: tuple[int, ...], notes: str) -> Scenario:
    n_obstacles, n_groups, per_group, T = 1, 5, 2, 25  # examples/multitarget.py
    draw = _legacy_uniform(seed)
    obstacles = []
    for _ in range(n_obstacles):
        x, y = draw(0, 9), draw(0, 9)
        obstacles.append((x, x + 2, y, y + 2))
    groups = []
    for _ in range(n_groups):
        group = []
        for _ in range(per_group):
            x, y = draw(0, 9), draw(0, 9)
            group.append((x, x + 1, y, y + 1))
        groups.append(group)
    regions = {f"O{k + 1}": b for k, b in enumerate(obstacles)}
    for i, group in enumerate(groups):
        regions |= {f"T{i + 1}_{j + 1}": b for j, b in enumerate(group)}
    onames = [f"O{k + 1}" for k in range(n_obstacles)]

    def build(T: int) -> str:
        # stlpy: G[0,T] (avoid all) & F[0,T] (T1_1 | T1_2) & F[0,T] (T2_1 | T2_2) & ...
        reach = [f"F[0,{T}] ({_all([f'in(T{i + 1}_{j + 1})' for j in range(per_group)], '|')})"
                 for i in range(n_groups)]
        return _all([f"G[0,{T}] ({_avoid(onames)})", *reach], "&")

    return Scenario(
        name, slug, T, regions, build, (5.0, 2.0, 0.0, 0.0), _X_MIN, _X_MAX, (0.0, 10.0, 0.0, 10.0),
        {"class": "RandomMultitarget", "kwargs": {"num_obstacles": n_obstacles, "num_groups": n_groups,
                                                  "targets_per_group": per_group, "seed": seed}},
        horizons=horizons, notes=notes,
        extra={"seed": seed, "num_obstacles": n_obstacles, "num_groups": n_groups, "targets_per_group": per_group})


def multitarget() -> Scenario:
    return _random_multitarget("MultiTarget", "multitarget", 0, SWEEP,
                               "stlpy's RandomMultitarget as examples/multitarget.py draws it (seed 0)")


def random_multitarget() -> Scenario:
    return _random_multitarget("RandomMultitarget", "random_multitarget", 1, (),
                               "a second draw of RandomMultitarget with the example's parameters, seed 1 "
                               "(our choice: seed 0 is MultiTarget)")


def door_puzzle() -> Scenario:
    n_pairs = 2  # examples/door_puzzle.py
    regions = {"G": (14.1, 14.9, 4.1, 5.9),
               "O1": (8.0, 15.01, -0.01, 4.0), "O2": (8.0, 15.01, 6.0, 10.01), "O3": (3.5, 5.0, -0.01, 2.5),
               "O4": (-0.01, 2.5, 4.0, 6.0), "O5": (3.5, 5.0, 7.5, 10.01),
               "D1": (12.8, 14.0, 3.99, 6.01), "D2": (11.5, 12.7, 3.99, 6.01),
               "D3": (10.2, 11.4, 3.99, 6.01), "D4": (8.9, 10.1, 3.99, 6.01),
               "K1": (1.0, 2.0, 1.0, 2.0), "K2": (1.0, 2.0, 8.0, 9.0), "K3": (6.0, 7.0, 8.0, 9.0),
               "K4": (6.0, 7.0, 1.0, 2.0)}
    used = {k: v for k, v in regions.items() if k[0] in "GO" or int(k[1]) <= n_pairs}

    def build(T: int) -> str:
        keys = [_stlpy_until(f"!in(D{i})", f"in(K{i})", 0, T) for i in range(1, n_pairs + 1)]
        return _all([f"G[0,{T}] ({_avoid([f'O{j}' for j in range(1, 6)])})", *keys, f"F[0,{T}] in(G)"], "&")

    return Scenario(
        "DoorPuzzle", "door_puzzle", 25, used, build, (6.0, 1.0, 0.0, 0.0), (0.0, 0.0, -2.0, -2.0),
        (15.0, 10.0, 2.0, 2.0), (0.0, 15.0, 0.0, 10.0), {"class": "DoorPuzzle", "kwargs": {"N": n_pairs}, "simplify": True},
        extra={"N": n_pairs},
        notes="stlpy's until written as (p | q) U q (exact); N = 4 would hit stlpy 0.3.0's typo `elf.N`")


def stepping_stones() -> Scenario:
    n_stones, seed = 15, 1  # examples/stepping_stones.py
    draw = _legacy_uniform(seed)
    stones = []
    for _ in range(n_stones):
        x, y = draw(0, 9), draw(0, 9)
        stones.append((x, x + 1, y, y + 1))
    regions = {f"S{i + 1}": b for i, b in enumerate(stones)}
    target = f"S{n_stones}"  # stlpy: the target is the last stone
    return Scenario(
        "SteppingStones", "stepping_stones", 15, regions,
        lambda T: f"(G[0,{T}] ({_all([f'in(S{i + 1})' for i in range(n_stones)], '|')})) & (F[0,{T}] in({target}))",
        (2.0, 1.3, 0.0, 0.0), _X_MIN, _X_MAX, (0.0, 10.0, 0.0, 10.0),
        {"class": "SteppingStones", "kwargs": {"num_stones": n_stones, "seed": seed}, "simplify": True},
        extra={"seed": seed, "num_stones": n_stones, "target": target},
        notes="the target is the last stone drawn (S15), which is also a stone to stand on")


def scenarios() -> dict[str, Scenario]:
    """Every scenario by name, in stlpy's documentation order."""
    out = [reach_avoid(), either_or(), narrow_passage(), multitarget(), random_multitarget(), door_puzzle(),
           stepping_stones()]
    return {s.name: s for s in out}


# ------------------------------------------------------------- files ----


def _dump(obj: Any) -> str:
    """JSON, one top-level key a line (values compact): short files that diff well."""
    if not isinstance(obj, dict):
        return json.dumps(obj) + "\n"
    lines = [f" {json.dumps(k)}: {json.dumps(v)}" for k, v in obj.items()]
    return "{\n" + ",\n".join(lines) + "\n}\n"


def rendered() -> dict[str, str]:
    """Every file this module writes: path relative to benchmarks/scenarios/ -> its text."""
    out: dict[str, str] = {}
    index = []
    for sc in scenarios().values():
        out[f"{sc.slug}/regions.json"] = _dump({k: list(v) for k, v in sc.regions.items()})
        entry = {"name": sc.name, "slug": sc.slug, "T": sc.T, "regions": f"{sc.slug}/regions.json",
                 "stlpy": sc.stlpy, "notes": sc.notes, "instance": sc.extra, "horizons": {}}
        for T in dict.fromkeys((sc.T, *sc.horizons)):
            problem, formula = sc.files(T)
            out[problem] = _dump(sc.problem(T))
            out[formula] = sc.formula(T) + "\n"
            entry["horizons"][str(T)] = {"problem": problem, "formula": formula}
        index.append(entry)
    out["index.json"] = json.dumps({"source": "stlpy 0.3.0 (Kurtz & Lin), stlpy/benchmarks and examples/",
                                    "scenarios": index}, indent=1) + "\n"
    return out


def stale(root: Path = ROOT) -> list[str]:
    """Files under ``root`` that are missing or differ from :func:`rendered`."""
    return [p for p, text in rendered().items()
            if not (root / p).is_file() or (root / p).read_text(encoding="utf-8") != text]


def write(root: Path = ROOT) -> list[str]:
    """Write every file; the paths written."""
    for p, text in rendered().items():
        (root / p).parent.mkdir(parents=True, exist_ok=True)
        (root / p).write_text(text, encoding="utf-8")
    return sorted(rendered())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="only report stale files (exit 1 if any)")
    args = ap.parse_args()
    if args.check:
        bad = stale()
        print("\n".join(bad) if bad else "all scenario files current")
        sys.exit(1 if bad else 0)
    for p in write():
        print(p)


if __name__ == "__main__":
    main()
