"""The STL-to-MILP encoding's own rules: merged max/min nodes and the predicates' pair cap.

Its values are checked against the exact semantics on random formulas and states in
test_relaxation.py (``milp_robustness``); these tests pin what the rules save."""

from __future__ import annotations


import numpy as np
import pytest

import stl
from oracle.milp import solve
from oracle.stl_milp import check_formula, coarsened, encode, pair_cap
from specs.spec import Spec
from stl.semantics import halfspaces
from stl.syntax import And, Eventually, InRegion

REGIONS = {"A": (0.0, 1.0, 0.0, 3.0), "B": (2.0, 4.0, 2.0, 4.0)}  # half-widths 0.5 and 1


def _binaries(text: str, T: int) -> int:
    phi = stl.parse(text)
    lo, hi = np.full((T + 1, 3), -10.0), np.full((T + 1, 3), 10.0)  # one enclosure everywhere: nothing pruned
    return sum(encode(phi, check_formula(Spec(phi, REGIONS)), lo, hi, "monotone").model.binary)


def test_pair_cap_is_a_boxs_half_width_and_bounds_its_robustness() -> None:
    rng = np.random.default_rng(0)
    for _ in range(20):
        x0, y0 = rng.uniform(-3, 3, size=2)
        w, h = rng.uniform(0.1, 4, size=2)
        box = (float(x0), float(x0 + w), float(y0), float(y0 + h))
        phi = stl.parse("in(R)")
        cap = pair_cap(halfspaces(phi, {"R": box}))
        assert cap == pytest.approx(min(w, h) / 2)
        states = np.column_stack([rng.uniform(x0 - 2, x0 + w + 2, 200), rng.uniform(y0 - 2, y0 + h + 2, 200),
                                  np.zeros(200)])
        rho = [stl.robustness(phi, s[None, :], {"R": box}) for s in states]
        assert max(rho) <= cap + 1e-12
        centre = np.array([[x0 + w / 2, y0 + h / 2, 0.0]])
        assert stl.robustness(phi, centre, {"R": box}) == pytest.approx(cap)  # and it is reached


def test_a_one_sided_predicate_has_no_cap() -> None:
    assert pair_cap(halfspaces(stl.parse("x[0] > 1"), {})) == float("inf")


def test_an_eventually_of_an_or_is_one_max_with_a_binary_per_operand() -> None:
    # 6 steps x 2 boxes: 12 binaries (nested: 2 per step for the or, 6 for the window: 18)
    assert _binaries("F[0,5] (in(A) | in(B))", 5) == 12
    # an or of ors is one max of its three operands
    assert _binaries("in(A) | (in(B) | x[0] > 1)", 0) == 3
    # under a negation the other kind merges: !(!in(B) & x[0] < 1) is max(in(B), -(x[0] < 1)),
    # so with in(A) one max of three operands (nested: 2 for the and, 2 for the or)
    assert _binaries("in(A) | !(!in(B) & x[0] < 1)", 0) == 3
    # a predicate keeps its own min (and its cap): !(in(A) & in(B)) is a max of -in(A) and -in(B),
    # each a max of its box's four sides
    assert _binaries("!(in(A) & in(B))", 0) == 2 + 4 + 4


def test_a_value_read_by_several_windows_is_built_once() -> None:
    # G[0,2] F[0,2] (A | B) at T = 4: the or at steps 1-3 is read by two or three windows, so it
    # keeps its own 2 binaries (6); the or at steps 0 and 4, read once, merges into its window:
    # F at 0 has operands A(0), B(0), or(1), or(2): 4; F at 1: or(1..3): 3; F at 2: 4. In all 17.
    assert _binaries("G[0,2] F[0,2] (in(A) | in(B))", 4) == 17


def test_the_cap_is_the_root_bound_before_any_branching() -> None:
    """Over free states the best value of F (A | B) is B's half-width, 1; the linear relaxation alone
    (every binary a real in [0, 1]) gives it, where without the cap it gives about the states' range."""
    phi = stl.parse("F[0,5] (in(A) | in(B))")
    lo, hi = np.full((6, 3), -10.0), np.full((6, 3), 10.0)
    enc = encode(phi, check_formula(Spec(phi, REGIONS)), lo, hi, "monotone")
    enc.model.binary[:] = [False] * len(enc.model.binary)  # the LP relaxation
    status, bound, _ = solve(enc.model, enc.root, 10.0)
    assert status == "optimal" and bound == pytest.approx(1.0, abs=1e-9)


def test_the_exact_program_bounds_every_witness_and_its_own_is_one_on_random_formulas() -> None:
    """Merged operators, caps and the targeted search on random formulas through a double
    integrator's dynamics: the program's bound is never below a witness the NLP finds, and its
    own witness re-simulates to the robustness it reports, within that bound."""
    from control.problem import ControlProblem
    from control.systems import DoubleIntegrator, rollout
    from oracle.nlp import NLPConfig, NLPOracle
    from oracle.relaxation import RelaxationConfig, relaxation_bound
    from tests.oracle.test_relaxation import _random_formula

    problem = ControlProblem(system=DoubleIntegrator(), T=8, workspace=(-2.0, 6.0, -2.0, 6.0))
    regions = {"A": (0.5, 2.0, 0.5, 2.0), "B": (2.0, 4.0, -1.0, 1.5)}
    nlp = NLPOracle(NLPConfig(restarts=2))
    rng = np.random.default_rng(3)
    checked = witnesses = 0
    while checked < 14:
        phi = _random_formula(rng, int(rng.integers(1, 4)))
        if phi.horizon > problem.T or isinstance(phi, (stl.syntax.TrueF, stl.syntax.FalseF)):
            continue
        checked += 1
        relax = relaxation_bound(Spec(phi, regions), problem, RelaxationConfig(time_limit_s=20.0))
        found = nlp.solve(Spec(phi, regions), problem, best=True)  # near the optimum: a bound below it shows
        if found.certified and relax.upper_bound is not None:
            assert relax.upper_bound >= found.robustness - 1e-6, (str(phi), relax.upper_bound, found.robustness)
        if relax.has_witness:
            witnesses += 1
            rho = stl.robustness(phi, rollout(problem.system, relax.controls), regions)
            assert rho == relax.robustness and 0 < rho <= relax.upper_bound, str(phi)
    assert witnesses >= 3


def _encoded(text: str, T: int):
    phi = stl.parse(text)
    lo, hi = np.full((T + 1, 3), -10.0), np.full((T + 1, 3), 10.0)
    return encode(phi, check_formula(Spec(phi, REGIONS)), lo, hi, "monotone")


def test_a_window_keeps_only_the_operands_on_the_coarse_grid_and_its_last_step() -> None:
    enc = _encoded("F[0,5] (in(A) | in(B))", 5)
    (window,) = enc.model.choices
    assert sorted(s for s in window.steps) == [0, 0, 1, 1, 2, 2, 3, 3, 4, 4, 5, 5]
    coarse = coarsened(enc.model, 2)
    fixed = {s for z, s in zip(window.binaries, window.steps) if coarse.hi[z] == 0.0}
    assert fixed == {1, 3}  # 5 is the window's last step
    assert all(coarse.hi[z] == 1.0 for z, s in zip(window.binaries, window.steps) if s not in fixed)
    assert enc.model.hi[window.binaries[0]] == 1.0 and len(coarse.rows) == len(enc.model.rows)  # a copy
    assert coarsened(enc.model, 1) is None and coarsened(_encoded("in(A)", 0).model, 2) is None


def test_a_choice_at_one_step_repeats_the_choice_at_the_grid_step_before() -> None:
    """``G !in(B)``: each step picks a side of B. On a grid of 3 the choices at steps 1, 2 and 4 are
    tied to those at 0, 0 and 3; solving the coarse program keeps them equal, and its point is a
    point of the program with the same root value."""
    T = 4
    enc = _encoded("G[0,4] !in(B)", T)
    by_step = {c.steps[0]: dict(zip(c.operands, c.binaries)) for c in enc.model.choices}
    assert sorted(by_step) == list(range(T + 1)) and all(len(b) == 4 for b in by_step.values())
    coarse = coarsened(enc.model, 3)
    assert len(coarse.rows) - len(enc.model.rows) == 3 * 4
    point: list = []
    status, bound, _ = solve(coarse, enc.root, 10.0, point)
    assert status == "optimal" and point
    x = point[0]
    for s, base in ((1, 0), (2, 0), (4, 3)):
        for i, z in by_step[s].items():
            assert round(x[z]) == round(x[by_step[base][i]])
    whole: list = []
    solve(enc.model, enc.root, 10.0, whole, fix_binaries=x)  # the coarse point's choices fit the program
    assert whole and enc.root.at(whole[0]) == pytest.approx(bound, abs=1e-6)


def test_the_read_count_lists_an_operators_operands() -> None:
    """The count of each value's reads dispatches through the strict visitor (a node class it has no
    case for raises: tests/stl/test_dispatch.py, "milp read counts")."""
    from oracle.stl_milp import _Reads

    node = Eventually(0, 2, InRegion("B"))
    assert _Reads(16).visit(And(InRegion("A"), node), 0, 1) == [(InRegion("A"), 0, 1), (node, 0, 1)]
