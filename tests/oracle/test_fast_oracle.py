"""The fast oracle (stop at the first verified witness; the relaxation before restarts) against
the path before it: the same statuses, witnesses that re-simulate, the same near-optimal solves."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

ca = pytest.importorskip("casadi")

import stl  # noqa: E402
from control.problem import ControlProblem  # noqa: E402
from control.systems import rollout
from oracle import certify as certify_module  # noqa: E402
from oracle import nlp  # noqa: E402
from oracle.certify import CertifyStrategy, certify  # noqa: E402
from oracle.nlp import NLPConfig, NLPOracle, skeleton  # noqa: E402
from oracle.relaxation import relaxation_bound  # noqa: E402
from oracle.result import OracleResult, OracleStatus  # noqa: E402
from specs import sampler, templates  # noqa: E402
from specs.spec import Spec
from stl.measures import region_names  # noqa: E402

PROBLEM = ControlProblem()
SYS = PROBLEM.system

FEASIBLE = [
    ("F[0,16] in(A)", {"A": (2.0, 3.0, 2.0, 3.0)}),  # the default guess is a witness already
    ("G[10,16] in(A)", {"A": (1.0, 2.5, 1.0, 2.5)}),
    ("F[0,8] in(A) & F[9,16] in(B)", {"A": (1.0, 2.5, 1.0, 2.5), "B": (3.0, 4.5, 0.0, 1.5)}),
    ("!in(C) U[0,12] in(A)", {"A": (3.0, 4.0, 0.5, 1.5), "C": (1.0, 2.0, -0.5, 0.5)}),
]
INFEASIBLE = [
    ("G[0,2] in(A)", {"A": (3.0, 4.0, 3.0, 4.0)}),  # x_0 = origin is outside A
    ("F[0,16] (in(A) & in(B))", {"A": (1.0, 2.0, 1.0, 2.0), "B": (2.5, 3.5, 1.0, 2.0)}),  # disjoint
    ("G[0,16] in(A) & F[0,16] in(B)", {"A": (-1.0, 1.0, -1.0, 1.0), "B": (4.0, 5.0, 4.0, 5.0)}),
]


def _sampled(n: int, seed: int) -> list[tuple[str, dict]]:
    rng = np.random.default_rng(seed)
    vs = templates.variants(templates.TEMPLATE_NAMES)
    specs = [sampler.sample_spec(vs[int(rng.integers(len(vs)))], rng) for _ in range(n)]
    return [(str(s.formula), s.regions_dict) for s in specs]


SPECS = FEASIBLE + INFEASIBLE + _sampled(4, 20260)


@pytest.fixture(scope="module")
def fast() -> NLPOracle:
    return NLPOracle()


@pytest.fixture(scope="module")
def full() -> NLPOracle:
    return NLPOracle(NLPConfig(stop_at_witness=False))


def assert_witness(r: OracleResult, text: str, regions: dict) -> None:
    """Independent of the oracle: re-simulate the controls and recompute exact robustness."""
    assert r.status is OracleStatus.FEASIBLE, r
    u = np.asarray(r.controls)
    assert u.shape == (PROBLEM.T, 2)
    assert (np.abs(u[:, 0]) <= SYS.v_max + 1e-12).all() and (np.abs(u[:, 1]) <= SYS.omega_max + 1e-12).all()
    states = rollout(SYS, u)
    np.testing.assert_allclose(r.states, states, atol=1e-12)
    rob = stl.robustness(stl.parse(text), states, regions)
    assert rob == pytest.approx(r.robustness, abs=1e-12) and rob > 0


def test_defaults_are_the_fast_paths() -> None:
    import inspect

    assert NLPConfig().stop_at_witness is True
    assert inspect.signature(certify).parameters["strategy"].default is CertifyStrategy.PROVE_FIRST


@pytest.mark.parametrize("text,regions", SPECS)
def test_both_paths_agree_and_fast_witnesses_verify(fast, full, text, regions):
    quick = certify(Spec(text, regions), nlp=fast, bound=False)
    slow = certify(Spec(text, regions), nlp=full, bound=False, strategy=CertifyStrategy.RESTARTS_FIRST)
    assert quick.status == slow.status, (quick, slow)
    if quick.certified:
        assert_witness(quick, text, regions)
        assert_witness(slow, text, regions)
        assert quick.witness_from in ("guess", "iterate", "solution")
        assert quick.iterations <= slow.iterations
    if (text, regions) in FEASIBLE:
        assert quick.certified
    if (text, regions) in INFEASIBLE:
        assert quick.status is OracleStatus.INFEASIBLE
        assert quick.starts == 1 < slow.starts  # proved after the first start: no restarts


def test_stops_at_an_iterate(fast, full):
    text, regions = FEASIBLE[1]
    quick, slow = fast.solve(Spec(text, regions)), full.solve(Spec(text, regions))
    assert_witness(quick, text, regions)
    assert quick.witness_from == "iterate" and quick.solver_status == "User_Requested_Stop"
    assert 0 < quick.iterations < slow.iterations
    assert slow.solver_status == "Solve_Succeeded" and quick.robustness <= slow.robustness + 1e-9


def test_best_mode_is_unchanged(fast, full):
    # the callback is there but idle: IPOPT takes the same steps to the same solution
    for text, regions in FEASIBLE[1:3]:
        a = fast.solve(Spec(text, regions), best=True, starts=1)
        b = full.solve(Spec(text, regions), best=True, starts=1)
        assert a.iterations == b.iterations and a.solver_status == b.solver_status
        np.testing.assert_array_equal(a.controls, b.controls)


def test_a_lying_screen_cannot_certify(monkeypatch):
    """The screen only decides where a solve stops: one that calls every iterate a witness stops
    every solve at once, and the numpy check still refuses all of them."""
    monkeypatch.setattr(nlp, "_build_screen", lambda phi, problem, parametric, circles=frozenset(): lambda u, p: 1.0)
    text, regions = INFEASIBLE[2]
    r = NLPOracle(NLPConfig(restarts=1)).solve(Spec(text, regions))
    assert r.status is OracleStatus.UNKNOWN and r.robustness is not None and r.robustness <= 0
    assert r.solver_status == "User_Requested_Stop"


def test_a_raising_screen_only_loses_the_early_stop(monkeypatch):
    def broken(u, p):
        raise RuntimeError("screen exploded")

    monkeypatch.setattr(nlp, "_build_screen", lambda phi, problem, parametric, circles=frozenset(): broken)
    text, regions = FEASIBLE[1]
    r = NLPOracle().solve(Spec(text, regions))
    assert_witness(r, text, regions)
    assert r.solver_status == "Solve_Succeeded" and r.witness_from == "solution"


@pytest.mark.parametrize("text", [
    "F[2,9] in(A)", "G[0,16] in(A) | F[3,5] in(B)", "F[0,12] G[0,4] in(A)", "!in(B) U[0,10] in(A)",
    "G[10,12] (in(A) -> F[0,3] in(B))", "x[2] <= 1.2 & F[0,16] in(B)", "F[14,16] G[0,5] in(A)",
    "F[0,16] G[3,5] in(A)", "G[0,3] true & F[0,16] (in(A) | false)",
])
def test_screen_equals_exact_robustness(text):
    """The screen (CasADi, symbolic windows) against stl.robustness of the numpy rollout."""
    phi = stl.parse(text)
    regions = {"A": (1.0, 2.5, 0.0, 1.5), "B": (0.5, 3.0, -1.0, 2.0)}
    screen = nlp._build_screen(phi, PROBLEM, parametric=True)
    _, bounds = skeleton(phi)
    names = region_names(phi)
    p = np.array([5.0, *[v for ab in bounds for v in ab], *[v for k in names for v in regions[k]]])
    rng = np.random.default_rng(3)
    for _ in range(20):
        u = rng.uniform(SYS.u_min, SYS.u_max, size=(PROBLEM.T, 2))
        ref = float(stl.robustness(phi, rollout(SYS, u), regions))
        got = float(screen(u, p))
        if np.isfinite(ref):
            assert got == pytest.approx(ref, abs=1e-9), text
        else:
            assert np.sign(got) == np.sign(ref), text


def test_restarts_are_the_same_starts_when_no_proof(monkeypatch):
    """Without a proof the fast certify runs the starts the single call would have run, in order."""
    def no_proof(spec, problem, **kwargs):
        return replace(relaxation_bound(spec, problem, **kwargs), status=OracleStatus.UNKNOWN)

    monkeypatch.setattr(certify_module, "relaxation_bound", no_proof)
    text, regions = INFEASIBLE[2]
    cfg = NLPConfig(restarts=2, seed=5)
    split = certify(Spec(text, regions), nlp=NLPOracle(cfg), bound=False)
    whole = certify(Spec(text, regions), nlp=NLPOracle(cfg), bound=False, strategy=CertifyStrategy.RESTARTS_FIRST)
    assert split.status is whole.status is OracleStatus.UNKNOWN
    assert split.starts == whole.starts == 3 and split.iterations == whole.iterations
    np.testing.assert_array_equal(split.controls, whole.controls)
    assert split.robustness == whole.robustness and split.best_start == whole.best_start
