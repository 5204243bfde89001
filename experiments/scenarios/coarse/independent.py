"""The targeted search's coarse grids on instances drawn independently of the committed scenarios
(results/scenarios/README.md, "Coarse grids first"): stlpy's RandomMultitarget with other seeds, and
NarrowPassage, EitherOr and DoorPuzzle with their regions moved by seeded draws. Each grid ladder
given (comma-separated steps, "" for none: the search before) runs through
``oracle.relaxation.relaxation_bound`` on every instance, alternated per instance in one process
(HiGHS limit 20 s per solve). ``--fresh``: the next seeds instead (as many instances, none shared
with the first set, on which the grids were chosen).

    .venv/bin/python -m experiments.scenarios.coarse.independent "" 3,2 > results/scenarios/coarse/independent.txt
    .venv/bin/python -m experiments.scenarios.coarse.independent --fresh "" 3,2 > results/scenarios/coarse/fresh.txt
"""
import math
import sys
import time

import numpy as np

import benchmarks.scenarios.stlpy_scenarios as S
import oracle.relaxation as R
import stl
from control.files import problem_from_dict
from specs.spec import Spec

LIMIT_S = 20.0


def _moved(regions, rng, scale, which):
    return {k: (tuple(float(c) for c in np.add(v, np.repeat(rng.uniform(-scale, scale, 2), 2))) if which(k) else v)
            for k, v in regions.items()}


def instances(fresh: bool = False):
    """(label, T, formula text, regions, problem dict); ``fresh``: the seeds after the first set's."""
    rmt, np_, eo, dp = ((30, 58, 18, 34), (13, 25), (8, 15), (7, 13)) if fresh else ((2, 30, 2, 18), (1, 13), (1, 8), (1, 7))
    for seed, T in [(s, 25) for s in range(rmt[0], rmt[1])] + [(s, 50) for s in range(rmt[2], rmt[3])]:
        sc = S._random_multitarget("RandomMultitarget", "-", seed, (), "")
        yield f"RandomMultitarget seed {seed}", T, sc.formula(T), dict(sc.regions), sc.problem(T)
    base = S.narrow_passage()
    for seed in range(*np_):
        regs = _moved(base.regions, np.random.default_rng(seed), 0.3, lambda k: k.startswith("O"))
        for T in (25, 50):
            yield f"NarrowPassage obstacles moved, seed {seed}", T, base.formula(T), regs, base.problem(T)
    base = S.either_or()
    for seed in range(*eo):
        regs = _moved(base.regions, np.random.default_rng(100 + seed), 0.5, lambda k: True)
        for T in (20, 50):
            yield f"EitherOr regions moved, seed {seed}", T, base.formula(T), regs, base.problem(T)
    base = S.door_puzzle()
    for seed in range(*dp):
        regs = _moved(base.regions, np.random.default_rng(200 + seed), 0.3, lambda k: k.startswith("K"))
        yield f"DoorPuzzle keys moved, seed {seed}", 25, base.formula(25), regs, base.problem(25)


def main() -> None:
    args = sys.argv[1:]
    fresh = "--fresh" in args
    ladders = [tuple(int(x) for x in arg.split(",") if x) for arg in args if arg != "--fresh"] or [(), R.RelaxationConfig().coarse_grids]
    warm = S.reach_avoid()
    R.relaxation_bound(Spec(stl.parse(warm.formula()), dict(warm.regions)), problem_from_dict(warm.problem()))
    names = [str(g) if g else "none" for g in ladders]
    print("| instance | T | " + " | ".join(f"{n} (s)" for n in names) + " | status, robustness |")
    print("|---|---|" + "---:|" * len(names) + "---|")
    times: list[list[float]] = []
    agree = 0
    for label, T, text, regs, prob in instances(fresh):
        phi, problem = stl.parse(text), problem_from_dict(prob)
        row, results = [], []
        for grids in ladders:
            t0 = time.perf_counter()
            r = R.relaxation_bound(Spec(phi, regs), problem, R.RelaxationConfig(time_limit_s=LIMIT_S, coarse_grids=grids))
            row.append(time.perf_counter() - t0)
            results.append(r)
        first = results[0]
        same = all(r.status is first.status and (r.robustness is None) == (first.robustness is None) and
                   (r.robustness is None or abs(r.robustness - first.robustness) <= 1e-3) for r in results)
        agree += same
        times.append(row)
        rob = "-" if first.robustness is None else f"{first.robustness:.4f}"
        print(f"| {label} | {T} | " + " | ".join(f"{t:.2f}" for t in row) +
              f" | {first.status.name.lower()} {rob}{'' if same else ' (differ)'} |", flush=True)
    print(f"\n{len(times)} instances; status and robustness (to 1e-3) agree on {agree}")
    for j, n in enumerate(names):
        geo = math.exp(sum(math.log(t[0] / t[j]) for t in times) / len(times))
        faster = sum(t[j] < t[0] for t in times)
        print(f"- {n}: {sum(t[j] for t in times):.1f} s in all, geometric mean of {names[0]} / it {geo:.2f}x, "
              f"faster than {names[0]} on {faster}, median {sorted(t[j] for t in times)[len(times) // 2]:.2f} s")


if __name__ == "__main__":
    main()
