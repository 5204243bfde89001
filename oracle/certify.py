"""One oracle call: the NLP looks for a witness, the MILP relaxation for a proof and a bound.

For a linear system the MILP is exact (:mod:`oracle.relaxation`): besides the proof it gives
the best robustness and, re-simulated, a witness of it. Such a witness is kept when the NLP
found none or a weaker one (``extras["witness_from"] = "milp"``), and once the MILP has one
the NLP's random restarts are skipped. Asked for the optimum and the bound (``best`` and
``bound``), an exact program runs first, and where it proves infeasibility or its witness is
within :data:`OPTIMALITY_GAP` of its proven bound the NLP is not run at all (it could gain at
most that gap; ``extras["nlp_skipped"] = True``). An exact program that runs after the NLP
starts from the NLP's best point, witness or not (a MIP start, ``extras["milp_start"] = "nlp"``),
and one that stopped at its time limit with neither a witness nor a proof, while the NLP has no
witness either, runs once more from the NLP's best point. The unicycle's relaxation never gives
witnesses, so its path is the one below without those steps.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Mapping, Sequence

import numpy as np

import stl
from control.problem import ControlProblem
from oracle.nlp import NLPOracle
from oracle.relaxation import LIMIT_STATUS, MILP_TIME_LIMIT_S, RelaxationResult, relaxation_bound, relaxation_for
from oracle.result import OracleResult, OracleStatus
from stl.syntax import Formula

#: an exact program's witness this close to its proven bound is the optimum for ``best``:
#: the NLP, which could improve on it by at most this much, is skipped
OPTIMALITY_GAP = 1e-3


def certify(
    formula: Formula | str,
    regions: Mapping[str, Sequence[float]] | None,
    problem: ControlProblem = ControlProblem(),
    nlp: NLPOracle | None = None,
    bound: bool = True,
    best: bool = False,
    rng: np.random.Generator | int | None = None,
    prove_before_restarts: bool = True,
    milp_time_limit_s: float = MILP_TIME_LIMIT_S,
) -> OracleResult:
    """Certify one specification.

    ``feasible`` carries an exact witness (from the NLP); ``infeasible`` a proof (the
    relaxation has no trajectory with robustness > 0); anything else is ``unknown``.
    ``bound``: also record the relaxation's upper bound for certified specs (the
    relaxation always runs when the NLP finds no witness). ``best``: run the NLP's
    full beta continuation of the first start for near-optimal robustness, falling back
    to restarts that stop at a witness; with ``bound`` on a linear system the exact MILP
    runs first and, where it settles the spec (a proof, or its optimum), is the answer
    alone; where it stops at its limit with nothing, it runs once more after the NLP, from the
    NLP's best point (see the module docstring). ``rng`` seeds the restarts.
    ``prove_before_restarts``: when the first start finds no witness, run the relaxation
    before the random restarts and skip them once it proves the spec infeasible (no
    restart can find a witness then); the same starts in the same order otherwise.
    False: every start first, then the relaxation (the path before #14).
    ``milp_time_limit_s``: HiGHS's wall-time limit per MILP solve (seconds, > 0; an exact
    program's witness retry can be a second solve, and one stopped at its limit runs once more
    from the NLP's point, so the MILP can take a few times it).
    A solve stopped there still gives its proven bound (``upper_bound``, HiGHS's dual bound),
    a proof when that bound is <= 0, and a witness when its incumbent re-simulates to one.
    Usage errors raise ValueError.
    """
    if isinstance(milp_time_limit_s, bool) or not isinstance(milp_time_limit_s, (int, float)) \
            or not milp_time_limit_s > 0:
        raise ValueError(f"milp_time_limit_s must be a positive number of seconds, got {milp_time_limit_s!r}")
    milp = {"time_limit_s": float(milp_time_limit_s)}
    phi = stl.parse(formula) if isinstance(formula, str) else formula
    oracle = nlp if nlp is not None else NLPOracle()
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(
        oracle.config.seed if rng is None else rng)
    exact = relaxation_for(problem.system).exact
    relax = None
    if best and bound and exact:
        relax = relaxation_bound(phi, regions, problem, **milp)
        if relax.proved_infeasible or _settled(relax):
            skipped = OracleResult(OracleStatus.UNKNOWN, reason="no NLP run", extras={"nlp_skipped": True})
            return _combine(skipped, relax)
    if not prove_before_restarts:
        result = oracle.solve(phi, regions, problem, best=best, starts=1 if best else None, rng=gen)
        if best and not result.certified:  # no witness from the first start: restarts, counting both calls
            first = result
            result = oracle.solve(phi, regions, problem, rng=gen)
            result = replace(result, solve_time_s=first.solve_time_s + result.solve_time_s,
                             iterations=first.iterations + result.iterations, starts=first.starts + result.starts)
        if result.certified and not bound:
            return result
        return _combine(result, relax if relax is not None else relaxation_bound(phi, regions, problem, **milp))

    started: list[np.ndarray] = []  # the controls an exact program was started from

    def program(result: OracleResult) -> RelaxationResult:
        """The MILP, from the NLP's best point where the program is exact."""
        start = result.controls if exact else None
        if start is not None:
            started.append(start)
        return relaxation_bound(phi, regions, problem, start=start, **milp)

    result = oracle.solve(phi, regions, problem, best=best, starts=1, rng=gen)
    if not result.certified:
        relax = relax if relax is not None else program(result)
        if not relax.proved_infeasible and not relax.has_witness:
            if best:  # every start again, stopping at a witness
                result = _then(result, oracle.solve(phi, regions, problem, rng=gen))
            elif oracle.config.restarts > 0:  # the random restarts one call would have drawn next
                result = _then(result, oracle.solve(phi, regions, problem, starts=oracle.config.restarts, rng=gen,
                                                    init_controls=oracle.random_guess(problem, gen)))
    if result.certified and not bound:
        return result
    relax = relax if relax is not None else program(result)
    if (exact and not result.certified and result.controls is not None
            and not any(result.controls is c for c in started) and _stopped(relax)):
        # the program stopped at its limit with nothing: once more, from the NLP's best point
        relax = _later(relax, program(result))
    combined = _combine(result, relax)
    return replace(combined, extras={**combined.extras, "milp_start": "nlp"}) if started else combined


def _stopped(relax: RelaxationResult) -> bool:
    """A program HiGHS stopped at its limit with neither a witness nor a proof."""
    return relax.solver_status == LIMIT_STATUS and not relax.has_witness and not relax.proved_infeasible


def _later(first: RelaxationResult, more: RelaxationResult) -> RelaxationResult:
    """Two solves of one program as one: the later one unless it stopped with a weaker bound, times summed."""
    b1, b2 = (math.inf if r.proven_bound is None else r.proven_bound for r in (first, more))
    kept = first if _stopped(more) and b1 < b2 else more
    return replace(kept, solve_time_s=first.solve_time_s + more.solve_time_s)


def _settled(relax: RelaxationResult) -> bool:
    """An exact program's witness within :data:`OPTIMALITY_GAP` of its proven bound."""
    bound = relax.proven_bound
    return (relax.exact and relax.has_witness and bound is not None and relax.robustness is not None
            and relax.robustness >= bound - OPTIMALITY_GAP)


def _then(first: OracleResult, more: OracleResult) -> OracleResult:
    """Two NLP calls as one: the later one's answer if it certified or got closer, counts summed."""
    rob = [-math.inf if r.robustness is None else r.robustness for r in (first, more)]
    if not more.certified and rob[0] >= rob[1] and first.robustness is not None:
        kept = first
    else:
        extras = dict(more.extras)
        if isinstance(extras.get("best_start"), int):  # numbered across both calls
            extras["best_start"] += first.starts
        kept = replace(more, extras=extras)
    return replace(kept, solve_time_s=first.solve_time_s + more.solve_time_s,
                   iterations=first.iterations + more.iterations, starts=first.starts + more.starts)


def _combine(result: OracleResult, relax: RelaxationResult) -> OracleResult:
    """The NLP's answer with the relaxation's verdict and proven bound (and an exact MILP's witness
    where it beats the NLP's). A time-limited MILP keeps its dual bound; solver trouble gives none."""
    extras = {**result.extras, "relaxation_status": relax.status.value, "relaxation_time_s": relax.solve_time_s,
              "relaxation_reason": relax.reason, "relaxation_solver_status": relax.solver_status}
    if relax.exact:
        extras["relaxation_exact"] = True
    solve_time_s = result.solve_time_s + relax.solve_time_s
    if relax.has_witness and not (result.certified and result.robustness is not None
                                  and result.robustness >= relax.robustness):  # type: ignore[operator]
        extras["witness_from"] = "milp"
        return replace(result, status=OracleStatus.FEASIBLE, robustness=relax.robustness, smooth_robustness=None,
                       controls=relax.controls, states=relax.states, solve_time_s=solve_time_s, reason="",
                       solver_status=relax.solver_status, upper_bound=relax.proven_bound, extras=extras)
    if relax.proved_infeasible:
        if result.certified:  # a sound relaxation cannot refute an exact witness
            return replace(result, status=OracleStatus.UNKNOWN, solve_time_s=solve_time_s,
                           reason="witness and relaxation proof disagree (a bug): " + relax.reason,
                           upper_bound=relax.upper_bound, extras=extras)
        status, reason = OracleStatus.INFEASIBLE, relax.reason
    else:
        status, reason = result.status, result.reason
    return replace(result, status=status, solve_time_s=solve_time_s, reason=reason, upper_bound=relax.proven_bound,
                   extras=extras)
