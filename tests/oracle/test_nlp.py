"""The NLP oracle: witnesses are real, infeasible specs are never called feasible, failures are contained."""

from __future__ import annotations

import json

import numpy as np
import pytest

ca = pytest.importorskip("casadi")

import stl  # noqa: E402
from control.problem import ControlProblem  # noqa: E402
from control.systems import rollout
from oracle import nlp, nlp_build  # noqa: E402
from oracle.nlp import NLPConfig, NLPOracle, skeleton, structure_key  # noqa: E402
from oracle.result import OracleResult, OracleStatus  # noqa: E402
from specs import sampler, templates
from specs.spec import Spec
from stl import smooth_casadi  # noqa: E402

PROBLEM = ControlProblem()
SYS = PROBLEM.system


@pytest.fixture(scope="module")
def oracle() -> NLPOracle:
    return NLPOracle()


def assert_witness(r: OracleResult, phi, regions) -> None:
    """An independent check: re-simulate the controls and recompute exact robustness."""
    assert r.status is OracleStatus.FEASIBLE, r
    u = np.asarray(r.controls)
    assert u.shape == (PROBLEM.T, 2)
    assert (np.abs(u[:, 0]) <= SYS.v_max + 1e-12).all() and (np.abs(u[:, 1]) <= SYS.omega_max + 1e-12).all()
    states = rollout(SYS, u)
    np.testing.assert_allclose(r.states, states, atol=1e-12)  # states consistent with controls
    rob = stl.robustness(stl.parse(str(phi)), states, regions)
    assert rob == pytest.approx(r.robustness, abs=1e-12)
    assert rob > 0


def test_reachable_region_is_certified(oracle):
    regions = {"A": (2.0, 3.0, 2.0, 3.0)}
    r = oracle.solve(Spec("F[0,16] in(A)", regions))
    assert_witness(r, "F[0,16] in(A)", regions)
    assert r.reason == "" and r.starts >= 1
    assert r.witness_from == "guess" and r.iterations == 0  # the default guess reaches A
    # the robustness of F in(A) cannot exceed half the side
    assert r.robustness <= 0.5 + 1e-9
    full = NLPOracle(NLPConfig(stop_at_witness=False)).solve(Spec("F[0,16] in(A)", regions))
    assert_witness(full, "F[0,16] in(A)", regions)
    assert full.iterations > 0 and full.solver_status == "Solve_Succeeded" and full.witness_from == "solution"
    assert r.robustness <= full.robustness <= 0.5 + 1e-9


def test_sampled_template_specs_mostly_certified(oracle):
    rng = np.random.default_rng(2024)
    vs = templates.variants(templates.TRAIN_TEMPLATES)
    specs = [sampler.sample_spec(vs[int(rng.integers(len(vs)))], rng) for _ in range(20)]
    n_ok = 0
    for spec in specs:
        r = oracle.solve(spec)
        assert r.status is not OracleStatus.INFEASIBLE  # the NLP alone never claims a proof
        if r.certified:
            n_ok += 1
            assert_witness(r, spec.formula, spec.regions_dict)
    print(f"certified {n_ok}/20 sampled T1-T4 specs")
    # With this seed 4 of the 20 are infeasible by reachability alone (e.g. G[0,16] in(C)
    # with x_0 outside C; G[1,14] in(A) with A more than one 1.5-step away; G[3,4] in(C)
    # with C over 4.5 away): all 16 others must be certified (100% of the feasible ones).
    assert n_ok >= 16, n_ok


INFEASIBLE = [
    ("G[0,2] in(A)", {"A": (3.0, 4.0, 3.0, 4.0)}),  # x_0 = origin is outside A
    ("F[0,1] in(A)", {"A": (4.0, 5.0, 4.0, 5.0)}),  # one step of at most 1.5 cannot reach A
    ("F[0,16] (in(A) & in(B))", {"A": (0.5, 1.5, 0.5, 1.5), "B": (3.0, 4.0, 3.0, 4.0)}),  # disjoint
    ("G[0,16] in(A) & F[0,16] in(B)", {"A": (-1.0, 1.0, -1.0, 1.0), "B": (3.5, 5.0, 3.5, 5.0)}),
]


@pytest.mark.parametrize("text,regions", INFEASIBLE)
def test_infeasible_specs_are_never_feasible(oracle, text, regions):
    r = oracle.solve(Spec(text, regions))
    assert r.status is OracleStatus.UNKNOWN
    assert r.reason
    assert r.robustness is not None and r.robustness <= 0
    assert r.starts == 1 + oracle.config.restarts  # every fallback was tried


def test_parametric_reuse_matches_fresh_and_literal_builds():
    rng = np.random.default_rng(7)
    v = templates.variant_by_id("T1/F,G,F/and,or")
    specs = [sampler.sample_spec(v, rng) for _ in range(3)]
    assert len({structure_key(s.formula) for s in specs}) == 1
    shared = NLPOracle()
    for s in specs:
        reused = shared.solve(s, best=True)
        fresh = NLPOracle().solve(s, best=True)
        literal = NLPOracle(NLPConfig(parametric=False)).solve(s, best=True)
        assert reused.status == fresh.status == literal.status
        np.testing.assert_allclose(reused.controls, fresh.controls, atol=1e-12)
        np.testing.assert_allclose(reused.controls, literal.controls, atol=1e-5)
        assert reused.robustness == pytest.approx(literal.robustness, abs=1e-6)
    assert shared.builds == 1


def test_symbolic_window_equals_int_window():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(17, 3))
    X = ca.SX.sym("X", 17, 3)
    for text in ["F[2,9] in(A)", "G[0,16] in(A)", "F[0,12] G[0,4] in(A)", "F[15,16] G[3,5] in(A)"]:
        phi = stl.parse(text)
        regions = {"A": (0.0, 1.0, -0.5, 0.5)}
        ref = float(smooth_casadi.robustness(phi, x, regions, 7.0))
        skel, bounds = skeleton(phi)
        slots = [(ca.SX.sym(f"a{j}"), ca.SX.sym(f"b{j}")) for j in range(len(bounds))]
        expr = stl.semantics.evaluate_tree(skel, X, nlp_build._SlotOps(7.0, slots), regions)[0, 0]
        syms = [s for ab in slots for s in ab]
        f = ca.Function("f", [X, *syms], [expr])
        got = float(f(x, *[v for ab in bounds for v in ab]))
        assert got == pytest.approx(ref, rel=1e-12, abs=1e-12), text


def test_horizon_beyond_T_raises(oracle):
    with pytest.raises(ValueError, match="horizon"):
        oracle.solve(Spec("F[0,17] in(A)", {"A": (0.0, 1.0, 0.0, 1.0)}))
    with pytest.raises(ValueError, match="unknown region"):
        oracle.solve(Spec("F[0,5] in(B)", {"A": (0.0, 1.0, 0.0, 1.0)}))


def test_zero_iterations_gives_unknown_not_a_crash():
    text, regions = INFEASIBLE[3]
    r = NLPOracle(NLPConfig(max_iter=0, restarts=0, betas=(5.0,))).solve(Spec(text, regions))
    assert r.status is OracleStatus.UNKNOWN
    assert r.solver_status == "Maximum_Iterations_Exceeded" and "Maximum_Iterations_Exceeded" in r.reason
    # a witness is a witness whatever IPOPT says: the default guess already reaches A here
    r = NLPOracle(NLPConfig(max_iter=0, restarts=0)).solve(Spec("F[0,16] in(A)", {"A": (2.0, 3.0, 2.0, 3.0)}))
    if r.certified:
        assert_witness(r, "F[0,16] in(A)", {"A": (2.0, 3.0, 2.0, 3.0)})


def test_solver_raising_gives_unknown_with_reason(monkeypatch):
    def broken(*args, **kwargs):
        raise RuntimeError("IPOPT exploded")

    monkeypatch.setattr(nlp, "_build", broken)
    r = NLPOracle().solve(Spec("F[0,16] in(A)", {"A": (2.0, 3.0, 2.0, 3.0)}))
    assert r.status is OracleStatus.UNKNOWN and "IPOPT exploded" in r.reason
    json.dumps(r.to_json())


def test_nan_solution_gives_unknown(monkeypatch, oracle):
    real = nlp._build

    def nan_solver(phi, problem, config, **kw):
        built = real(phi, problem, config, **kw)

        def solver(**kw):
            out = built.solver(**kw)
            out["x"] = out["x"] * np.nan
            return out

        class Wrapped:
            def __call__(self, **kw):
                return solver(**kw)

            def stats(self):
                return built.solver.stats()

        return nlp._BuiltNLP(Wrapped(), built.parametric, built.n_slots, built.regions, built.lbx, built.ubx,
                             built.n_g, built.build_time_s)

    monkeypatch.setattr(nlp, "_build", nan_solver)
    r = NLPOracle(NLPConfig(restarts=1)).solve(Spec("F[0,16] in(A)", {"A": (2.0, 3.0, 2.0, 3.0)}))
    assert r.status is OracleStatus.UNKNOWN and "NaN" in r.reason and r.controls is None


def test_warm_start_and_json(oracle):
    regions = {"A": (1.0, 2.5, 1.0, 2.5)}
    first = oracle.solve(Spec("G[10,16] in(A)", regions))
    assert_witness(first, "G[10,16] in(A)", regions)
    again = oracle.solve(Spec("G[10,16] in(A)", regions), init_controls=first.controls)
    assert_witness(again, "G[10,16] in(A)", regions)
    with pytest.raises(ValueError, match="init_controls"):
        oracle.solve(Spec("G[10,16] in(A)", regions), init_controls=np.zeros((3, 2)))
    obj = json.loads(json.dumps(first.to_json()))
    assert obj["status"] == "feasible" and obj["robustness"] == pytest.approx(first.robustness)
    assert np.array(obj["controls"]).shape == (16, 2) and np.array(obj["states"]).shape == (17, 3)
    assert set(obj) >= {"status", "robustness", "solve_time_s", "controls", "states"}


def test_restarts_are_seeded():
    text, regions = "G[0,16] in(A) & F[0,16] in(B)", {"A": (-1.0, 1.0, -1.0, 1.0), "B": (3.5, 5.0, 3.5, 5.0)}
    r1 = NLPOracle(NLPConfig(restarts=2, seed=3)).solve(Spec(text, regions))
    r2 = NLPOracle(NLPConfig(restarts=2, seed=3)).solve(Spec(text, regions))
    np.testing.assert_array_equal(r1.controls, r2.controls)
