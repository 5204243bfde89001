"""``bench_inference.py``'s paired timing: each path's calls interleaved with the others' and with
the oracle's, so that every ratio is taken under the same machine load."""

from __future__ import annotations

import math
import statistics
import time
from typing import Any, Callable


class _Oracle:
    """The oracle's time to certify (its own solve_time_s, warm cache), sampled between the
    network's calls so that every ratio to it is taken under the same machine load."""

    def __init__(self, warm: list, specs: list) -> None:
        from oracle.nlp import NLPOracle

        self.oracle, self.specs, self.next = NLPOracle(), specs, 0
        for s in warm:  # build the parametric NLPs first: their cache is warm in use
            self.oracle.solve(s)
        self.times: list[float] = []

    def start(self) -> int:
        """Begin a sample: from the first spec again (every sample covers the same specs)."""
        self.next = 0
        return len(self.times)

    def solve(self) -> None:
        s = self.specs[self.next % len(self.specs)]
        self.next += 1
        self.times.append(self.oracle.solve(s).solve_time_s)

    def median_ms(self, since: int) -> float:
        return statistics.median(self.times[since:]) * 1e3


class _Certify(_Oracle):
    """The same sampling with the whole oracle call, ``oracle.certify`` (the NLP, then the MILP
    relaxation for a proof or a bound), as ``study solve`` makes it: its ``solve_time_s`` over the
    calls that certify (a witness; as ``benchmarks/bench_oracle.py``'s medians), where a proof of
    infeasibility or an unknown would only lengthen it."""

    def __init__(self, nlp: _Oracle) -> None:
        from oracle.certify import certify
        from oracle.result import OracleStatus

        self.feasible = OracleStatus.FEASIBLE
        self.certify, self.oracle, self.specs, self.next = certify, nlp.oracle, nlp.specs, 0
        for s in self.specs:  # the relaxation's first solves too, before any is timed
            self.certify(s, nlp=self.oracle)
        self.times = []

    def solve(self) -> None:
        s = self.specs[self.next % len(self.specs)]
        self.next += 1
        result = self.certify(s, nlp=self.oracle)
        if result.status == self.feasible:
            self.times.append(result.solve_time_s)

    def median_ms(self, since: int) -> float:
        times = self.times[since:]
        return statistics.median(times) * 1e3 if times else math.nan  # none certified: no median


def _paired_ms(fns: dict[str, Callable[[Any], Any]], items: list, oracle: _Oracle | None = None,
               oracle_every: int = 10, warm: int = 10) -> tuple[dict[str, float], float | None]:
    """Median ms of each fn, every item run by all fns back to back (same load for each), and
    the oracle's median over solves taken every ``oracle_every`` items."""
    for s in items[:warm]:
        for fn in fns.values():
            fn(s)
    ts: dict[str, list[float]] = {k: [] for k in fns}
    since = oracle.start() if oracle else 0
    for i, s in enumerate(items):
        for k, fn in fns.items():
            t0 = time.perf_counter()
            fn(s)
            ts[k].append(time.perf_counter() - t0)
        if oracle and i % oracle_every == 0:
            oracle.solve()
    return {k: statistics.median(v) * 1e3 for k, v in ts.items()}, oracle.median_ms(since) if oracle else None


def _paired_best_ms(fns: dict[str, Callable[[], Any]], repeat: int = 3,
                    oracle: _Oracle | None = None) -> tuple[dict[str, float], float | None]:
    """Best of ``repeat`` ms of each fn, the fns taking turns in every round, and the oracle's
    median over its specs, solved a share after each round."""
    for fn in fns.values():
        fn()
    ts: dict[str, list[float]] = {k: [] for k in fns}
    since = oracle.start() if oracle else 0
    for _ in range(repeat):
        for k, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            ts[k].append(time.perf_counter() - t0)
        for _ in range(-(-len(oracle.specs) // repeat) if oracle else 0):
            oracle.solve()
    return {k: min(v) * 1e3 for k, v in ts.items()}, oracle.median_ms(since) if oracle else None
