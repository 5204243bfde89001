"""The oracle on every kind of system: for a linear one the MILP is exact, so it proves
infeasibility, reaches the optimum of robustness and hands back a witness that re-simulates;
state bounds hold on every witness; datasets record their problem, and the committed ones stay
current."""

from __future__ import annotations

import numpy as np
import pytest

import stl
from control.files import problem_from_dict, problem_to_dict
from control.problem import ControlProblem
from control.systems import DoubleIntegrator, rollout
from oracle.certify import certify
from oracle.dataset import DatasetConfig, is_current, paper_groups, problem_record, run_attempt
from oracle.nlp import NLPConfig, NLPOracle
from oracle.relaxation import RelaxationConfig, RelaxationResult, relaxation_bound

TARGET_GAP = RelaxationConfig().target_gap
from oracle.result import OracleResult, OracleStatus
from specs.spec import Spec

DI = ControlProblem(system=DoubleIntegrator(), T=12, workspace=(0.0, 10.0, 0.0, 10.0))
#: a planar double integrator written out as a linear system, its speed bounded by 0.6 per axis
BOUNDED = problem_from_dict({
    "system": {"kind": "linear", "A": [[1, 0, 1, 0], [0, 1, 0, 1], [0, 0, 1, 0], [0, 0, 0, 1]],
               "B": [[0.5, 0], [0, 0.5], [1, 0], [0, 1]], "u_min": [-1, -1], "u_max": [1, 1]},
    "T": 12, "x0": [0, 0, 0, 0], "x_min": [None, None, -0.6, -0.6], "x_max": [None, None, 0.6, 0.6],
    "workspace": [0, 10, 0, 10]})
REGIONS = {"A": (3.0, 4.0, 3.0, 4.0), "B": (6.0, 7.0, 1.0, 2.0)}
REACH = stl.parse("F[0,12] in(A) & F[0,12] in(B)")


def _check_witness(problem: ControlProblem, phi: stl.Formula, res) -> None:
    assert res.controls is not None and res.states is not None
    lo, hi = np.asarray(problem.system.u_min), np.asarray(problem.system.u_max)
    assert (res.controls >= lo).all() and (res.controls <= hi).all()
    states = rollout(problem.system, res.controls)
    np.testing.assert_array_equal(states, res.states)
    rho = stl.robustness(phi, states, REGIONS)
    assert rho > 0 and rho == res.robustness and problem.admits(states)


@pytest.mark.parametrize("problem", [DI, BOUNDED], ids=["double_integrator", "linear_bounded"])
def test_the_exact_milp_gives_the_optimum_and_a_witness(problem: ControlProblem) -> None:
    relax = relaxation_bound(Spec(REACH, REGIONS), problem)
    assert relax.exact and relax.status is OracleStatus.FEASIBLE and relax.has_witness, relax.reason
    _check_witness(problem, REACH, relax)
    # the optimum: the witness reaches the bound up to TARGET_GAP (the search stops at the first point
    # that close to the linear relaxation's bound); 0.5 is the most a 1 x 1 box allows, and both boxes
    # can be visited within 12 steps (slowly enough for the speed bound)
    assert relax.upper_bound - TARGET_GAP <= relax.robustness <= relax.upper_bound
    assert relax.robustness == pytest.approx(0.5, abs=TARGET_GAP) and relax.upper_bound == pytest.approx(0.5, abs=1e-4)
    res = certify(Spec(REACH, REGIONS), problem)
    assert res.status is OracleStatus.FEASIBLE and res.relaxation.exact
    _check_witness(problem, REACH, res)
    # the MILP's optimum replaces a weaker NLP witness (started from the NLP's point, HiGHS may end at
    # another optimal vertex, whose witness the polish moves inside the bounds by up to its margin)
    assert res.robustness >= relax.upper_bound - 1e-4
    assert res.witness_from == "milp"


def test_the_exact_milp_proves_infeasibility_and_state_bounds_count() -> None:
    far = stl.parse("F[0,4] in(A)")  # (3.5, 3.5) within 4 steps: the double integrator can (a = 1: 8 m)...
    assert certify(Spec(far, REGIONS), DI).status is OracleStatus.FEASIBLE
    res = certify(Spec(far, REGIONS), BOUNDED)  # ... but not at speed <= 0.6 (at most 0.3 + 0.6 * 3 = 2.1 m)
    assert res.status is OracleStatus.INFEASIBLE and res.upper_bound <= 0
    assert res.relaxation.status is OracleStatus.INFEASIBLE
    # the NLP alone respects the bounds too: no witness of another kind can slip through
    nlp = NLPOracle(NLPConfig(restarts=1)).solve(Spec(far, REGIONS), BOUNDED)
    assert nlp.status is OracleStatus.UNKNOWN
    assert relaxation_bound(Spec(stl.parse("G[0,2] in(A)"), REGIONS), DI).proved_infeasible


@pytest.mark.parametrize("best", [False, True])
def test_the_nlp_witness_stays_within_the_state_bounds(best: bool) -> None:
    res = NLPOracle().solve(Spec(REACH, REGIONS), BOUNDED, best=best)  # the bounds are NLP variable bounds
    assert res.certified, res.reason
    _check_witness(BOUNDED, REACH, res)
    free = NLPOracle().solve(Spec(REACH, REGIONS), ControlProblem(system=DoubleIntegrator(), T=12), best=best)
    assert free.certified and np.abs(free.states[:, 2:]).max() > 0.6  # unbounded, it drives faster


def test_an_attempt_on_another_problem_samples_for_it_and_records_it() -> None:
    small = ControlProblem(system=DoubleIntegrator(), T=10, workspace=(0.0, 4.0, 0.0, 4.0))
    rec = run_attempt(DatasetConfig(groups="extra", per_group=1), 0, 0, small)
    phi = stl.parse(rec["formula"])
    assert phi.horizon <= 10 and rec["status"] in ("feasible", "infeasible"), rec.get("reason")
    if rec["status"] == "feasible":
        assert np.asarray(rec["controls"]).shape == (10, 2) and np.asarray(rec["states"]).shape == (11, 4)
    assert problem_record(small)["system"]["kind"] == "double_integrator"
    assert problem_record(ControlProblem()) == problem_to_dict(ControlProblem())  # the paper's as a problem file too


def test_the_committed_sets_are_current() -> None:
    """data/*.manifest.json record settings that generate() still takes as its own."""
    sets = {"data/dev": ("all", 5, 0), "data/test_main": ("main", 200, 0), "data/test_extra": ("extra", 200, 0),
            "data/train_demos_40": ("main", 40, 1), "data/train_demos_150": ("main", 150, 1)}
    for path, (groups, per_group, seed) in sets.items():
        assert is_current(path, DatasetConfig(groups=groups, per_group=per_group, seed=seed)), path
    assert not is_current("data/dev", DatasetConfig(groups="all", per_group=5), DI)  # another problem
    from control.files import load_problem

    di = load_problem("benchmarks/problems/double_integrator.json")  # the double-integrator controller's sets
    for path, per_group, seed in (("data/double_integrator/test_main", 25, 0),
                                  ("data/double_integrator/train_demos_60", 60, 1)):
        assert is_current(path, DatasetConfig(groups="main", per_group=per_group, seed=seed), di), path
        assert not is_current(path, DatasetConfig(groups="main", per_group=per_group, seed=seed)), path
    assert len(paper_groups("all")) == 22


class _CountingNLP(NLPOracle):
    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.calls = 0

    def solve(self, *args, **kwargs):
        self.calls += 1
        return super().solve(*args, **kwargs)


def test_best_on_an_exact_program_skips_the_nlp_once_the_milp_settles_it() -> None:
    nlp = _CountingNLP()
    res = certify(Spec(REACH, REGIONS), BOUNDED, nlp=nlp, best=True, bound=True)
    assert nlp.calls == 0 and res.nlp_skipped and res.witness_from == "milp"
    _check_witness(BOUNDED, REACH, res)
    assert res.upper_bound - 1e-3 <= res.robustness <= res.upper_bound  # the optimum, within the gap
    # the NLP-first path reaches no more than that (the optimum is 0.5)
    old = certify(Spec(REACH, REGIONS), BOUNDED, nlp=_CountingNLP(), best=False, bound=True)
    assert old.certified and old.robustness <= res.upper_bound
    # a proof needs no NLP either
    proof = certify(Spec(stl.parse("F[0,4] in(A)"), REGIONS), BOUNDED, nlp=nlp, best=True, bound=True)
    assert proof.status is OracleStatus.INFEASIBLE and nlp.calls == 0
    # without the bound, or on the unicycle (an inexact relaxation), the NLP runs first as before
    certify(Spec(REACH, REGIONS), BOUNDED, nlp=nlp, best=True, bound=False)
    assert nlp.calls == 1
    certify(Spec("F[0,10] in(A)", {"A": (2.0, 3.0, 2.0, 3.0)}), ControlProblem(), nlp=nlp, best=True, bound=True)
    assert nlp.calls == 2


class _FixedNLP(NLPOracle):
    """An NLP that always answers with the same controls: no witness, or a witness when they are one."""

    def __init__(self, controls: np.ndarray, phi: stl.Formula, regions, problem: ControlProblem) -> None:
        super().__init__(NLPConfig(restarts=0))
        self.controls, self.calls = controls, 0
        states = rollout(problem.system, controls)
        self.rho = float(stl.robustness(phi, states, regions))
        self.states = states

    def solve(self, *args, **kwargs) -> OracleResult:
        self.calls += 1
        status = OracleStatus.FEASIBLE if self.rho > 0 else OracleStatus.UNKNOWN
        return OracleResult(status, robustness=self.rho, controls=self.controls, states=self.states, starts=1)


def _recording(monkeypatch) -> list[tuple[RelaxationResult, object]]:
    """Every relaxation_bound call certify makes: (result, its start)."""
    import oracle.certify as certify_module

    calls = []

    def recorded(*args, **kwargs):
        calls.append((relaxation_bound(*args, **kwargs), kwargs.get("start")))
        return calls[-1][0]

    monkeypatch.setattr(certify_module, "relaxation_bound", recorded)
    return calls


@pytest.mark.parametrize("nlp_witness", [False, True])
def test_a_milp_stopped_at_its_limit_runs_once_more_from_the_nlp_point(monkeypatch, nlp_witness: bool) -> None:
    from test_milp_time_limit import LIMIT_S, MULTI, STLPY_DI
    from test_milp_time_limit import REGIONS as MULTI_REGIONS

    calls = _recording(monkeypatch)
    if nlp_witness:  # a real witness of the NLP's, so the MILP's second run could add nothing
        controls = NLPOracle().solve(Spec(MULTI, MULTI_REGIONS), STLPY_DI).controls
    else:
        controls = np.zeros((STLPY_DI.T, 2))
    nlp = _FixedNLP(controls, MULTI, MULTI_REGIONS, STLPY_DI)
    assert (nlp.rho > 0) is nlp_witness
    res = certify(Spec(MULTI, MULTI_REGIONS), STLPY_DI, nlp=nlp, best=True, bound=True, relaxation=RelaxationConfig(time_limit_s=LIMIT_S))
    assert nlp.calls >= 1 and not res.nlp_skipped
    first, first_start = calls[0]
    assert first_start is None and first.status is OracleStatus.UNKNOWN  # the MILP first, stopped at its limit
    if nlp_witness:
        assert len(calls) == 1 and res.upper_bound == first.proven_bound  # kept, not solved again
        assert res.certified and res.milp_start is None
    else:
        assert len(calls) == 2 and calls[1][1] is controls  # once more, from the NLP's point
        assert res.milp_start == "nlp"
        second = calls[1][0]
        assert res.relaxation.time_s == pytest.approx(first.solve_time_s + second.solve_time_s)
        assert res.upper_bound is not None and res.upper_bound >= 0.5 - 1e-6  # a bound still: 0.5 is reachable


def test_the_milp_after_the_nlp_starts_from_its_point(monkeypatch) -> None:
    calls = _recording(monkeypatch)
    controls = np.zeros((BOUNDED.T, 2))  # no witness: the MILP must find one from this start
    res = certify(Spec(REACH, REGIONS), BOUNDED, nlp=_FixedNLP(controls, REACH, REGIONS, BOUNDED), bound=True)
    assert len(calls) == 1 and calls[0][1] is controls and res.milp_start == "nlp"
    assert res.certified and res.witness_from == "milp"
    _check_witness(BOUNDED, REACH, res)
    # the unicycle's relaxation takes no start
    calls.clear()
    certify(Spec("F[0,10] in(A)", {"A": (2.0, 3.0, 2.0, 3.0)}), ControlProblem(), bound=True)
    assert calls and all(start is None for _, start in calls)


def test_a_start_gives_highs_the_programs_point_at_those_controls(monkeypatch) -> None:
    import oracle.search as relaxation

    seen = []
    real = relaxation.solve

    def spy(model, root, *args, **kwargs):
        if kwargs.get("start") is not None:
            seen.append((root, kwargs["start"]))
        return real(model, root, *args, **kwargs)

    monkeypatch.setattr(relaxation, "solve", spy)
    controls = np.zeros((BOUNDED.T, 2))
    controls[0], controls[1], controls[2] = (-0.5, -0.3), (1.5, 0.6), (-0.5, -0.3)  # 1.5 is clipped to 1
    controls[5], controls[6] = (0.4, 0.5), (-0.4, -0.5)
    states = rollout(BOUNDED.system, np.clip(controls, -1.0, 1.0))
    assert BOUNDED.admits(states)
    phi = stl.parse("F[0,12] in(A) | G[0,12] x[0] < 8")
    with_start = relaxation_bound(Spec(phi, REGIONS), BOUNDED, start=controls)
    without = relaxation_bound(Spec(phi, REGIONS), BOUNDED)
    assert with_start.upper_bound == pytest.approx(without.upper_bound, abs=1e-6)  # the same optimum
    (root, start), = seen
    value = root.const + sum(c * start[k] for k, c in root.coeffs.items())
    assert value == pytest.approx(stl.robustness(phi, states, REGIONS), abs=1e-6)  # the independent semantics
    # controls whose states leave the bounds (a speed of 1 > 0.6 after one step) give no start
    seen.clear()
    fast = np.zeros((BOUNDED.T, 2))
    fast[0] = (1.0, 0.0)
    assert not BOUNDED.admits(rollout(BOUNDED.system, fast))
    assert relaxation_bound(Spec(phi, REGIONS), BOUNDED, start=fast).upper_bound == pytest.approx(without.upper_bound, abs=1e-6)
    assert not seen


def test_a_start_with_the_wrong_shape_or_on_a_relaxation_is_a_usage_error() -> None:
    with pytest.raises(ValueError, match="start must be finite controls of shape"):
        relaxation_bound(Spec(REACH, REGIONS), BOUNDED, start=np.zeros((BOUNDED.T - 1, 2)))
    with pytest.raises(ValueError, match="start must be finite controls of shape"):
        relaxation_bound(Spec(REACH, REGIONS), BOUNDED, start=np.full((BOUNDED.T, 2), np.nan))
    with pytest.raises(ValueError, match="a start needs an exact program"):
        relaxation_bound(Spec(stl.parse("F[0,10] in(A)"), {"A": (2.0, 3.0, 2.0, 3.0)}), ControlProblem(),
                         start=np.zeros((16, 2)))


def test_the_targeted_search_falls_back_to_the_whole_search_where_its_target_is_out_of_reach(monkeypatch) -> None:
    """Inside both A and B: the boxes' overlap is 0.4 wide, so the optimum is 0.2, below the linear
    relaxation's bound (each box alone allows 0.5): no point reaches the target, and the whole
    search that follows gives the optimum that the search without a target gives."""
    from oracle import search as relaxation

    phi = stl.parse("F[0,4] (in(A) & in(B))")
    regions = {"A": (3.7, 4.7, 1.4, 2.4), "B": (4.3, 5.7, 0.9, 2.1)}
    seen: list[tuple[str, float | None]] = []
    real = relaxation.targeted

    def spy(*args, **kwargs):
        out = real(*args, **kwargs)
        seen.append(out[:2])
        return out

    monkeypatch.setattr(relaxation, "targeted", spy)
    res = relaxation_bound(Spec(phi, regions), DI)
    assert seen == [("", None)]  # the target was not reached
    assert res.status is OracleStatus.FEASIBLE and res.robustness == pytest.approx(0.2, abs=1e-6)
    monkeypatch.setattr(relaxation, "targeted", lambda *args, **kwargs: ("", None, 0.0))  # no target
    plain = relaxation_bound(Spec(phi, regions), DI)
    assert plain.robustness == pytest.approx(res.robustness, abs=1e-6)
    assert plain.upper_bound == pytest.approx(res.upper_bound, abs=1e-6)


def test_a_target_is_reached_only_by_points_at_least_as_good() -> None:
    """HiGHS with a target (objective bound) may hand back a point below it, with an "optimal" status
    and a bound that is no bound: only a point that reaches the target counts."""
    from oracle.milp import solve
    from oracle.stl_milp import check_formula, encode

    phi = stl.parse("F[0,4] (in(A) & in(B))")
    regions = {"A": (3.7, 4.7, 1.4, 2.4), "B": (4.3, 5.7, 0.9, 2.1)}
    lo, hi = np.full((5, 3), -1.0), np.full((5, 3), 6.0)  # free states: the optimum is the overlap's 0.2
    enc = encode(phi, check_formula(Spec(phi, regions)), lo, hi, "monotone")

    def value(sol: list) -> float:
        return enc.root.const + sum(c * sol[0][k] for k, c in enc.root.coeffs.items()) if sol else -np.inf

    above: list = []
    solve(enc.model, enc.root, 10.0, above, at_least=0.25)
    assert value(above) < 0.25  # nothing reaches 0.25, whatever HiGHS's status says
    below: list = []
    solve(enc.model, enc.root, 10.0, below, at_least=0.15)
    assert value(below) >= 0.15
    relaxed = solve(enc.model, enc.root, 10.0, relax=True)
    assert relaxed[0] == "optimal" and relaxed[1] >= 0.2 - 1e-9  # the relaxation bounds the program


def _spy_coarse(monkeypatch) -> list[bool]:
    """Records, per coarse program solved (the one solve given a cut pool), whether it gave a point."""
    from oracle import search as relaxation

    found: list[bool] = []
    real = relaxation.solve

    def spy(*args, **kwargs):
        out = real(*args, **kwargs)
        if "cut_pool" in kwargs:
            found.append(bool(args[3]))
        return out
    monkeypatch.setattr(relaxation, "solve", spy)
    return found


@pytest.mark.parametrize("text", [
    "F[0,12] in(A) & F[0,12] in(B)",
    "G[0,12] !in(C) & F[0,12] (in(A) | in(B))",
    "F[0,8] G[0,3] in(A) & G[0,12] !in(C)",
    "(!in(C)) U[2,12] in(B)",
])
def test_the_coarse_grid_gives_the_optimum_of_the_whole_search(monkeypatch, text: str) -> None:
    """The targeted search tries a coarser time grid first; its answer is the optimum the search
    without a target gives (up to the target's gap), with the same bound."""
    from oracle import search as relaxation

    regions = REGIONS | {"C": (4.5, 5.5, 2.0, 6.5)}
    phi = stl.parse(text)
    monkeypatch.setattr(relaxation, "targeted", lambda *args, **kwargs: ("", None, 0.0))
    plain = relaxation_bound(Spec(phi, regions), DI)
    monkeypatch.undo()
    found = _spy_coarse(monkeypatch)
    res = relaxation_bound(Spec(phi, regions), DI)
    assert found and found[-1] and not any(found[:-1])  # a coarse program answered, and the search stopped there
    assert res.status is plain.status is OracleStatus.FEASIBLE
    assert res.robustness == pytest.approx(plain.robustness, abs=TARGET_GAP + 1e-6)
    assert res.upper_bound >= plain.robustness and res.robustness <= res.upper_bound


def test_where_the_coarse_grid_misses_the_target_the_whole_program_is_searched(monkeypatch) -> None:
    """A is worth 0.5 at step 1 but must be left by step 3, so the coarse grid (step 1's operand
    dropped) has no point at the target; the targeted search on the whole program then finds it."""
    from oracle import search as relaxation

    phi = stl.parse("(F[1,1] in(A) | F[3,3] in(A)) & G[3,3] !in(A)")
    regions = {"A": (-0.5, 0.5, -0.5, 0.5)}
    problem = ControlProblem(system=DoubleIntegrator(), T=3, workspace=(-5.0, 5.0, -5.0, 5.0))
    found = _spy_coarse(monkeypatch)
    res = relaxation_bound(Spec(phi, regions), problem)
    assert found and not any(found)  # every coarse grid missed
    monkeypatch.undo()
    monkeypatch.setattr(relaxation, "targeted", lambda *args, **kwargs: ("", None, 0.0))
    plain = relaxation_bound(Spec(phi, regions), problem)
    assert res.status is plain.status is OracleStatus.FEASIBLE
    assert res.robustness == pytest.approx(plain.robustness, abs=TARGET_GAP + 1e-6)
