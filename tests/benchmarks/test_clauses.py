"""benchmarks/bench_clauses.py: a formula's DNF clauses are its disjunction, robustness included."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

import stl
from specs import sampler, templates

_spec = importlib.util.spec_from_file_location("bench_clauses", Path(__file__).parents[2] / "benchmarks" / "bench_clauses.py")
bench_clauses = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench_clauses)  # type: ignore[union-attr]


def test_the_best_clause_has_the_formulas_robustness_on_every_template() -> None:
    rng = np.random.default_rng(5)
    for v in templates.variants(templates.TRAIN_TEMPLATES):
        spec = sampler.sample_spec(v, rng)
        clauses = bench_clauses.dnf_clauses(spec.formula)
        assert 1 <= len(clauses) <= 3 and all("|" not in str(c) for c in clauses)
        assert (len(clauses) > 1) == ("|" in str(spec.formula))
        states = rng.uniform(-0.5, 5.5, size=(8, 17, 3))
        want = stl.robustness(spec.formula, states, spec.regions_dict)
        got = np.max([stl.robustness(c, states, spec.regions_dict) for c in clauses], axis=0)
        np.testing.assert_allclose(got, want, rtol=0, atol=0)


def test_negations_and_temporal_operators_are_atoms() -> None:
    phi = stl.parse("!(F[0,3] (in(A) | in(B))) & (G[0,2] in(C) | F[1,4] in(A))")
    assert [str(c) for c in bench_clauses.dnf_clauses(phi)] == [
        str(stl.parse("!(F[0,3] (in(A) | in(B))) & G[0,2] in(C)")),
        str(stl.parse("!(F[0,3] (in(A) | in(B))) & F[1,4] in(A)")),
    ]
