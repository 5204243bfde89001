"""One oracle call: the NLP looks for a witness, the MILP relaxation for a proof and a bound.

For a linear system the MILP is exact (:mod:`oracle.relaxation`): besides the proof it gives
the best robustness and, re-simulated, a witness of it. Such a witness is kept when the NLP
found none or a weaker one (``witness_from = "milp"``), and once the MILP has one
the NLP's random restarts are skipped. Asked for the optimum and the bound (``best`` and
``bound``), an exact program runs first, and where it proves infeasibility or its witness is
within :data:`OPTIMALITY_GAP` of its proven bound the NLP is not run at all (it could gain at
most that gap; ``nlp_skipped``). An exact program that runs after the NLP
starts from the NLP's best point, witness or not (a MIP start, ``milp_start = "nlp"``),
and one that stopped at its time limit with neither a witness nor a proof, while the NLP has no
witness either, runs once more from the NLP's best point. The unicycle's relaxation never gives
witnesses, so its path is the one below without those steps.

Asked for a bound with a witness in hand, the relaxation is skipped where the witness is within
:data:`OPTIMALITY_GAP` of the regions' ceiling (:func:`stl.ceiling.robustness_ceiling`: no
trajectory does better than the goals' sizes allow), which is then the bound (``bound_from =
"ceiling"``). The relaxation could prove no lower bound than the witness, so it could tighten
the bound by at most that gap; at T = 64 it took 40-60 s on a Dubins car where the ceiling takes
under a millisecond.

Two strategies order the NLP's starts and the relaxation (:class:`CertifyStrategy`):
``PROVE_FIRST`` (the default) runs the relaxation after the first start and before the random
restarts; ``RESTARTS_FIRST`` runs every start first, then the relaxation: the path the committed
sets in ``data/`` were made with (:mod:`oracle.dataset`).
"""

from __future__ import annotations

import enum
import math
from dataclasses import replace

import numpy as np

from control.problem import ControlProblem
from oracle.nlp import NLPOracle
from oracle.relaxation import LIMIT_STATUS, RelaxationConfig, RelaxationResult, relaxation_bound, relaxation_for
from oracle.result import OracleResult, OracleStatus, RelaxationSummary
from specs.spec import Spec
from stl.ceiling import robustness_ceiling

#: an exact program's witness this close to its proven bound is the optimum for ``best``:
#: the NLP, which could improve on it by at most this much, is skipped
OPTIMALITY_GAP = 1e-3


class CertifyStrategy(str, enum.Enum):
    """In which order one call runs the NLP's starts and the relaxation."""

    PROVE_FIRST = "prove_first"
    """when the first start finds no witness, the relaxation before the random restarts, which are
    skipped once it proves the spec infeasible or gives a witness; an exact program starts from the
    NLP's best point"""
    RESTARTS_FIRST = "restarts_first"
    """every start first, then the relaxation (the path before #14; the committed sets' path)"""


def certify(
    spec: Spec,
    problem: ControlProblem = ControlProblem(),
    nlp: NLPOracle | None = None,
    bound: bool = True,
    best: bool = False,
    rng: np.random.Generator | int | None = None,
    strategy: CertifyStrategy = CertifyStrategy.PROVE_FIRST,
    relaxation: RelaxationConfig = RelaxationConfig(),
) -> OracleResult:
    """Certify one specification (from its start ``spec.x0`` where it has one).

    ``feasible`` carries an exact witness (from the NLP); ``infeasible`` a proof (the
    relaxation has no trajectory with robustness > 0); anything else is ``unknown``.
    ``bound``: also record the relaxation's upper bound for certified specs (the
    relaxation always runs when the NLP finds no witness). ``best``: run the NLP's
    full beta continuation of the first start for near-optimal robustness, falling back
    to restarts that stop at a witness; with ``bound`` on a linear system the exact MILP
    runs first and, where it settles the spec (a proof, or its optimum), is the answer
    alone; where it stops at its limit with nothing, it runs once more after the NLP, from the
    NLP's best point (see the module docstring). ``rng`` seeds the restarts.
    ``strategy``: :class:`CertifyStrategy` (with ``PROVE_FIRST`` the same starts in the same order
    as ``RESTARTS_FIRST`` where the relaxation settles nothing).
    ``relaxation``: the MILP's settings; ``relaxation.time_limit_s`` is HiGHS's wall-time limit per
    MILP solve (an exact program's witness retry can be a second solve, and one stopped at its
    limit runs once more from the NLP's point, so the MILP can take a few times it).
    A solve stopped there still gives its proven bound (``upper_bound``, HiGHS's dual bound),
    a proof when that bound is <= 0, and a witness when its incumbent re-simulates to one.
    Usage errors raise ValueError.
    """
    if not isinstance(relaxation, RelaxationConfig):
        raise ValueError(f"relaxation must be a RelaxationConfig, got {type(relaxation).__name__}")
    strategy = CertifyStrategy(strategy)
    if not isinstance(spec, Spec):
        raise ValueError(f"expected a specs.Spec, got {type(spec).__name__}")
    problem = spec.started(problem)
    oracle = nlp if nlp is not None else NLPOracle()
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(
        oracle.config.seed if rng is None else rng)
    exact = relaxation_for(problem.system).exact
    relax = None
    if best and bound and exact:
        relax = relaxation_bound(spec, problem, config=relaxation)
        if relax.proved_infeasible or _settled(relax):
            return _combine(OracleResult(OracleStatus.UNKNOWN, reason="no NLP run", nlp_skipped=True), relax)
    call = _Call(spec, problem, oracle, gen, relaxation, exact)
    if strategy is CertifyStrategy.RESTARTS_FIRST:
        return call.restarts_first(best, bound, relax)
    return call.prove_first(best, bound, relax)


class _Call:
    """One certify call's inputs, shared by the two strategies."""

    def __init__(self, spec: Spec, problem: ControlProblem, oracle: NLPOracle, gen: np.random.Generator,
                 config: RelaxationConfig, exact: bool) -> None:
        self.spec, self.problem, self.oracle, self.gen = spec, problem, oracle, gen
        self.config, self.exact = config, exact
        self.started: list[np.ndarray] = []  # the controls an exact program was started from

    def nlp(self, **kwargs) -> OracleResult:
        return self.oracle.solve(self.spec, self.problem, rng=self.gen, **kwargs)

    def program(self, result: OracleResult | None = None) -> RelaxationResult:
        """The MILP, from the NLP's best point where the program is exact (and ``result`` given)."""
        start = result.controls if result is not None and self.exact else None
        if start is not None:
            self.started.append(start)
        return relaxation_bound(self.spec, self.problem, config=self.config, start=start)

    def at_ceiling(self, result: OracleResult) -> OracleResult | None:
        """``result`` with the ceiling as its bound, where its witness is within the gap of it."""
        if not result.certified or result.robustness is None:
            return None
        ceiling = robustness_ceiling(self.spec.formula, self.spec.regions_dict, self.problem.T)
        if result.robustness < ceiling - OPTIMALITY_GAP:
            return None
        return replace(result, upper_bound=ceiling, bound_from="ceiling")

    def restarts_first(self, best: bool, bound: bool, relax: RelaxationResult | None) -> OracleResult:
        """:attr:`CertifyStrategy.RESTARTS_FIRST`: every start, then the relaxation (no MIP start)."""
        result = self.nlp(best=best, starts=1 if best else None)
        if best and not result.certified:  # no witness from the first start: restarts, counting both calls
            first = result
            result = self.nlp()
            result = replace(result, solve_time_s=first.solve_time_s + result.solve_time_s,
                             iterations=first.iterations + result.iterations, starts=first.starts + result.starts)
        if result.certified and not bound:
            return result
        if relax is None and (capped := self.at_ceiling(result)) is not None:
            return capped
        return _combine(result, relax if relax is not None else self.program())

    def prove_first(self, best: bool, bound: bool, relax: RelaxationResult | None) -> OracleResult:
        """:attr:`CertifyStrategy.PROVE_FIRST`: the relaxation before the restarts, from the NLP's point."""
        oracle = self.oracle
        result = self.nlp(best=best, starts=1)
        if not result.certified:
            relax = relax if relax is not None else self.program(result)
            if not relax.proved_infeasible and not relax.has_witness:
                if best:  # every start again, stopping at a witness
                    result = _then(result, self.nlp())
                elif oracle.config.restarts > 0:  # the random restarts one call would have drawn next
                    result = _then(result, self.nlp(starts=oracle.config.restarts,
                                                    init_controls=oracle.random_guess(self.problem, self.gen)))
        if result.certified and not bound:
            return result
        if relax is None and (capped := self.at_ceiling(result)) is not None:
            return capped
        relax = relax if relax is not None else self.program(result)
        if (self.exact and not result.certified and result.controls is not None
                and not any(result.controls is c for c in self.started) and _stopped(relax)):
            # the program stopped at its limit with nothing: once more, from the NLP's best point
            relax = _later(relax, self.program(result))
        combined = _combine(result, relax)
        return replace(combined, milp_start="nlp") if self.started else combined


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
    elif more.best_start is not None:  # numbered across both calls
        kept = replace(more, best_start=more.best_start + first.starts)
    else:
        kept = more
    return replace(kept, solve_time_s=first.solve_time_s + more.solve_time_s,
                   iterations=first.iterations + more.iterations, starts=first.starts + more.starts)


def _combine(result: OracleResult, relax: RelaxationResult) -> OracleResult:
    """The NLP's answer with the relaxation's verdict and proven bound (and an exact MILP's witness
    where it beats the NLP's). A time-limited MILP keeps its dual bound; solver trouble gives none."""
    summary = RelaxationSummary(relax.status, relax.solve_time_s, relax.reason, relax.solver_status, relax.exact)
    solve_time_s = result.solve_time_s + relax.solve_time_s
    if relax.has_witness and not (result.certified and result.robustness is not None
                                  and result.robustness >= relax.robustness):  # type: ignore[operator]
        return replace(result, status=OracleStatus.FEASIBLE, robustness=relax.robustness, smooth_robustness=None,
                       controls=relax.controls, states=relax.states, solve_time_s=solve_time_s, reason="",
                       solver_status=relax.solver_status, upper_bound=relax.proven_bound, relaxation=summary,
                       witness_from="milp")
    if relax.proved_infeasible:
        if result.certified:  # a sound relaxation cannot refute an exact witness
            return replace(result, status=OracleStatus.UNKNOWN, solve_time_s=solve_time_s,
                           reason="witness and relaxation proof disagree (a bug): " + relax.reason,
                           upper_bound=relax.upper_bound, relaxation=summary)
        status, reason = OracleStatus.INFEASIBLE, relax.reason
    else:
        status, reason = result.status, result.reason
    return replace(result, status=status, solve_time_s=solve_time_s, reason=reason, upper_bound=relax.proven_bound,
                   relaxation=summary)
