"""A mixed-integer linear program over affine expressions with interval enclosures, and its solve.

:class:`Model` collects bounded (optionally binary) variables and rows; :class:`Expr` is an
affine expression with an interval ``[lo, hi]`` known to enclose its value, so ``max``/``min``
are written with a big-M per constraint that is the width of a true enclosure (see
:mod:`oracle.relaxation` for the STL encoding built on them). :func:`solve` maximises one
expression with HiGHS through highspy, which, unlike a modelling layer, takes a starting point.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Hashable, Sequence

import numpy as np

#: Absolute MIP gap asked of HiGHS (the bound used is the dual bound anyway).
MIP_ABS_GAP = 1e-7
#: :func:`solve`'s status for a solve HiGHS stopped at a limit (time, nodes): its dual bound still holds.
LIMIT_STATUS = "user_limit"



class Expr:
    """An affine expression over the continuous variables with an interval enclosure."""

    __slots__ = ("coeffs", "const", "lo", "hi")

    def __init__(self, coeffs: dict[int, float], const: float, lo: float, hi: float) -> None:
        self.coeffs, self.const, self.lo, self.hi = coeffs, const, lo, hi

    def at(self, x: Sequence[float]) -> float:
        """The expression's value at the point ``x`` (every variable's value, by id)."""
        return self.const + sum(c * float(x[k]) for k, c in self.coeffs.items())

    def neg(self) -> "Expr":
        return Expr({k: -v for k, v in self.coeffs.items()}, -self.const, -self.hi, -self.lo)


Value = Any  # float (a constant, possibly +-inf) or Expr


@dataclass(frozen=True)
class Choice:
    """The binaries of one ``max`` (one per operand it kept) and where each operand is read, so that
    a search can be restricted to some of them (:func:`oracle.stl_milp.coarsened`)."""

    binaries: tuple[int, ...]
    steps: tuple[int | None, ...]
    """each operand's time step (None: a constant operand)"""
    operands: tuple[int, ...]
    """each operand's index among the items handed to ``max_of`` (-1: the folded constant)"""
    key: Hashable
    """the same ``max`` at other steps has the same key"""


def neg(v: Value) -> Value:
    return -v if isinstance(v, float) else v.neg()


class Model:
    """Variables with bounds, and rows ``sum coeffs * vars <= rhs`` (or ``== rhs``)."""

    def __init__(self, encoding: str) -> None:
        self.encoding = encoding
        self.lo: list[float] = []
        self.hi: list[float] = []
        self.binary: list[bool] = []
        self.rows: list[tuple[dict[int, float], float, bool]] = []  # (coeffs, rhs, is_eq)
        self.choices: list[Choice] = []  # the maxes given steps, with their binaries

    def restricted(self, rows: Sequence[tuple[dict[int, float], float, bool]], zero: Sequence[int]) -> "Model":
        """This model with more rows and the binaries ``zero`` fixed to 0: every point of it is a
        point of this model (the variables keep their ids)."""
        out = Model(self.encoding)
        out.lo, out.hi, out.binary = list(self.lo), list(self.hi), list(self.binary)
        for z in zero:
            out.hi[z] = 0.0
        out.rows = self.rows + list(rows)
        return out

    def var(self, lo: float, hi: float, binary: bool = False) -> int:
        self.lo.append(lo)
        self.hi.append(hi)
        self.binary.append(binary)
        return len(self.lo) - 1

    def expr_of(self, i: int) -> Expr:
        return Expr({i: 1.0}, 0.0, self.lo[i], self.hi[i])

    def row(self, terms: Sequence[tuple[Expr | None, float]], extra: dict[int, float], rhs: float,
            eq: bool = False) -> None:
        """``sum scale * expr + sum extra + ... <= rhs`` (constants move to the right)."""
        coeffs: dict[int, float] = dict(extra)
        for e, scale in terms:
            for k, v in e.coeffs.items():
                coeffs[k] = coeffs.get(k, 0.0) + scale * v
            rhs -= scale * e.const
        self.rows.append((coeffs, rhs, eq))

    # ---- max / min, with constant folding ----
    def max_of(self, items: Sequence[Value], pol: int, steps: Sequence[int] | None = None,
               key: Hashable = None) -> Value:
        """``max`` of values; ``pol`` +1 needs ``r <= max``, -1 ``r >= max``, 0 both. ``steps``: each
        item's time step; with them, binaries made here are recorded in :attr:`choices` under ``key``."""
        exprs: list[tuple[int, Expr]] = []  # (index among items, expression)
        best_const = -math.inf
        for i, v in enumerate(items):
            if isinstance(v, float):
                if v == math.inf:
                    return math.inf
                best_const = max(best_const, v)
            else:
                exprs.append((i, v))
        if not exprs:
            return best_const
        if best_const > -math.inf:
            exprs.append((-1, Expr({}, best_const, best_const, best_const)))
        # an item that can never exceed the largest lower end never decides the max
        best = max(exprs, key=lambda ie: ie[1].lo)[1]
        exprs = [(i, e) for i, e in exprs if e is best or e.hi > best.lo]
        if len(exprs) == 1:
            return exprs[0][1]
        lo, hi = max(e.lo for _, e in exprs), max(e.hi for _, e in exprs)
        r = self.var(lo, hi)
        re = self.expr_of(r)
        if self.encoding == "exact":
            pol = 0
        if pol <= 0:  # r >= a_i
            for _, e in exprs:
                self.row([(e, 1.0), (re, -1.0)], {}, 0.0)
        if pol >= 0:  # r <= a_i + M_i (1 - z_i), sum z_i = 1, M_i = hi(r) - lo(a_i)
            zs = [self.var(0.0, 1.0, binary=True) for _ in exprs]
            for (_, e), z in zip(exprs, zs):
                big_m = max(hi - e.lo, 0.0)
                self.row([(re, 1.0), (e, -1.0)], {z: big_m}, big_m)
            self.row([], {z: 1.0 for z in zs}, 1.0, eq=True)
            if steps is not None:
                self.choices.append(Choice(tuple(zs), tuple(None if i < 0 else steps[i] for i, _ in exprs),
                                           tuple(i for i, _ in exprs), key))
        return re

    def capped(self, v: Value, cap: float) -> Value:
        """``v`` with its enclosure's upper end lowered to ``cap``, a bound the value obeys on every
        trajectory (so the exact values stay feasible). Only a variable of this model's own (a
        max/min, with coefficient +-1) is tightened, through its variable bound; other values are
        returned as they are."""
        if isinstance(v, float) or cap >= v.hi or v.const != 0.0 or len(v.coeffs) != 1:
            return v
        (k, c), = v.coeffs.items()
        if abs(c) != 1.0 or self.binary[k]:
            return v
        if c > 0:  # v = x_k
            self.hi[k] = max(min(self.hi[k], cap), self.lo[k])
            return Expr(v.coeffs, 0.0, self.lo[k], self.hi[k])
        self.lo[k] = min(max(self.lo[k], -cap), self.hi[k])  # v = -x_k
        return Expr(v.coeffs, 0.0, -self.hi[k], -self.lo[k])

    def min_of(self, items: Sequence[Value], pol: int, steps: Sequence[int] | None = None,
               key: Hashable = None) -> Value:
        return neg(self.max_of([neg(v) for v in items], -pol, steps, key))


def solve(model: Model, root: Expr, time_limit_s: float, solution: list[np.ndarray] | None = None,
           lo_hi: tuple[Sequence[float], Sequence[float]] | None = None,
           fix_binaries: np.ndarray | None = None, start: np.ndarray | None = None, relax: bool = False,
           at_least: float | None = None, gap: float = MIP_ABS_GAP,
           cut_pool: int | None = None) -> tuple[str, float | None, float]:
    """Maximise ``root`` with HiGHS: (status, upper bound on its optimum or None, seconds).

    ``status``: ``optimal``, ``infeasible``, ``unbounded``, :data:`LIMIT_STATUS` (a time limit:
    the bound is HiGHS's dual bound) or ``solver_error: ...``. ``solution``: a list that receives
    every variable's value (by model variable id) when the solver returns a point (an incumbent
    after a limit). ``lo_hi``: variable bounds to use instead of the model's; ``fix_binaries``:
    values (by variable id) the binaries are fixed to (rounded), which leaves an LP. ``start``:
    a value for every variable (by id), handed to HiGHS as its first incumbent (a MIP start;
    HiGHS checks it and ignores one that is not feasible). ``relax``: the binaries as reals in [0, 1]
    (the linear relaxation, whose optimum bounds the program's). ``at_least``: a target for the
    root (HiGHS's objective bound: every node that cannot reach it is pruned). Only a point in
    ``solution`` whose root reaches it means anything then: HiGHS may end "optimal" with a point
    below it and a bound that is no bound, so the caller checks the point and ignores the status
    and the bound (:func:`oracle.search.targeted`). ``gap``: the absolute gap at which HiGHS
    stops (its incumbent that close to its dual bound). ``cut_pool``: HiGHS's soft limit on its cut
    pool (``mip_pool_soft_limit``), None for its default."""
    try:
        import highspy
    except ImportError:
        return "solver_error: highspy not installed", None, 0.0
    binary = np.array(model.binary, dtype=bool)
    var_lo, var_hi = (model.lo, model.hi) if lo_hi is None else lo_hi
    lo, hi = np.array(var_lo, dtype=np.float64), np.array(var_hi, dtype=np.float64)
    if fix_binaries is not None:
        lo[binary] = hi[binary] = np.round(np.asarray(fix_binaries, dtype=np.float64)[binary])
    is_mip = fix_binaries is None and not relax and bool(binary.any())
    lp = _highs_lp(highspy, model, root, lo, hi, binary if is_mip else None)
    h = highspy.Highs()
    begin = time.perf_counter()
    try:
        h.setOptionValue("output_flag", False)
        h.setOptionValue("time_limit", float(time_limit_s))
        h.setOptionValue("mip_rel_gap", 0.0)
        h.setOptionValue("mip_abs_gap", float(gap))
        if cut_pool is not None:
            h.setOptionValue("mip_pool_soft_limit", int(cut_pool))
        if at_least is not None:  # HiGHS minimises -root (its constant aside)
            h.setOptionValue("objective_bound", -(float(at_least) - root.const))
        h.passModel(lp)
        if start is not None and is_mip:
            guess = highspy.HighsSolution()
            guess.col_value = np.nan_to_num(np.clip(np.asarray(start, dtype=np.float64), lo, hi)).tolist()
            guess.value_valid = True
            h.setSolution(guess)
        h.run()
    except Exception as exc:  # solver trouble is a result, not a crash
        return f"solver_error: {type(exc).__name__}: {exc}", None, time.perf_counter() - begin
    elapsed = time.perf_counter() - begin
    return (*_read(highspy, h, root, is_mip, solution), elapsed)


def _read(highspy: Any, h: Any, root: Expr, is_mip: bool,
          solution: list[np.ndarray] | None) -> tuple[str, float | None]:
    """A finished HiGHS run's (status, bound) as :func:`solve` gives them; its point into ``solution``."""
    model_status = h.getModelStatus()
    S = highspy.HighsModelStatus
    limits = (S.kTimeLimit, S.kIterationLimit, S.kSolutionLimit, S.kObjectiveBound, S.kObjectiveTarget,
              S.kInterrupt)
    if model_status == S.kOptimal:
        status = "optimal"
    elif model_status == S.kInfeasible:
        status = "infeasible"
    elif model_status in (S.kUnbounded, S.kUnboundedOrInfeasible):
        status = "unbounded"
    elif model_status in limits:
        status = LIMIT_STATUS
    else:
        return f"solver_error: HiGHS {h.modelStatusToString(model_status)}", None
    info = h.getInfo()
    bound: float | None = None
    if status == "optimal":
        bound = -float(info.objective_function_value)
    if is_mip and status in ("optimal", LIMIT_STATUS):
        # HiGHS minimises -root; its dual bound is a lower bound on that, i.e. -dual >= root
        dual = float(info.mip_dual_bound)
        if math.isfinite(dual):
            bound = -dual if bound is None else max(bound, -dual)
    if bound is not None:
        bound += root.const
    if solution is not None and info.primal_solution_status == 2:  # kSolutionStatusFeasible
        solution.append(np.asarray(h.getSolution().col_value, dtype=np.float64))
    return status, bound


def _highs_lp(highspy: Any, model: Model, root: Expr, lo: np.ndarray, hi: np.ndarray,
              binary: np.ndarray | None) -> Any:
    """The model as a HiGHS LP (rowwise) minimising ``-root`` over the variable bounds ``lo``/``hi``;
    ``binary`` (a mask by variable id): those variables integer, None for none (an LP)."""
    inf = highspy.kHighsInf
    starts, index, value, row_lo, row_hi = [0], [], [], [], []
    for coeffs, rhs, is_eq in model.rows:
        index.extend(coeffs.keys())
        value.extend(coeffs.values())
        starts.append(len(index))
        row_lo.append(rhs if is_eq else -inf)
        row_hi.append(rhs)
    n = len(model.lo)
    cost = np.zeros(n)
    for j, v in root.coeffs.items():
        cost[j] -= v  # HiGHS minimises -root
    lp = highspy.HighsLp()
    lp.num_col_, lp.num_row_ = n, len(model.rows)
    lp.col_cost_, lp.col_lower_, lp.col_upper_ = cost, lo, hi
    lp.row_lower_, lp.row_upper_ = np.array(row_lo, dtype=np.float64), np.array(row_hi, dtype=np.float64)
    lp.a_matrix_.format_ = highspy.MatrixFormat.kRowwise
    lp.a_matrix_.start_ = np.array(starts, dtype=np.int32)
    lp.a_matrix_.index_ = np.array(index, dtype=np.int32)
    lp.a_matrix_.value_ = np.array(value, dtype=np.float64)
    if binary is not None:
        kinds = (highspy.HighsVarType.kContinuous, highspy.HighsVarType.kInteger)
        lp.integrality_ = [kinds[int(b)] for b in binary]
    return lp
