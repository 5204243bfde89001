"""neural.fast: the no-grad fast rollout gives model.forward's numbers, for every model and input."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
import torch
from torch import nn

import neural.encoding
import neural.fast as nf
import stl
from control.problem import ControlProblem
from control.systems import DoubleIntegrator, LinearSystem
from neural.encoders.treelstm import relation_rows
from neural.fast import FastRollout, fast_rollout
from neural.model import PAPER_MODELS, ModelConfig, STLController
from specs import sampler

SPECS = sampler.sample_batch(None, np.random.default_rng(3))[:6]
# an until formula, so the Tree-LSTM's until-operand relations are exercised too
UNTIL = (stl.parse("!in(C) U[0,12] in(A) & F[2,9] in(B)"),
         {"A": (3.0, 4.0, 3.0, 4.0), "B": (1.0, 2.0, 0.0, 1.5), "C": (1.5, 2.5, 1.5, 2.5)})
FORMULAS = [s.formula for s in SPECS] + [UNTIL[0]]
REGIONS = [s.regions_dict for s in SPECS] + [UNTIL[1]]
TOL = dict(atol=1e-5, rtol=1e-5)
SMALL = dict(encoder_hidden=32, embed_dim=16)  # the same algebra, cheaper, where the sizes do not matter


def _model(cfg: ModelConfig, seed: int = 0, problem: ControlProblem = ControlProblem()) -> STLController:
    torch.manual_seed(seed)
    return STLController(cfg, problem).eval()


def _check(model: STLController, n: int, hypotheses: int | None = None) -> None:
    """Batch 1: a template spec and the until formula in turn; batch n > 1: the until formula last."""
    for lo, hi in ([(0, 1), (len(FORMULAS) - 1, len(FORMULAS))] if n == 1 else [(len(FORMULAS) - n, len(FORMULAS))]):
        _check_batch(model, FORMULAS[lo:hi], REGIONS[lo:hi], hypotheses)


def _check_batch(model: STLController, fs: list, rs: list, hypotheses: int | None) -> None:
    fast = fast_rollout(model)
    with torch.no_grad():
        ref = model(model.prepare(fs, rs), hypotheses=hypotheses)
    for batch in (fast.prepare(fs, rs), model.prepare(fs, rs)):
        got = fast(batch, hypotheses=hypotheses)
        assert got.controls.shape == ref.controls.shape and got.states.shape == ref.states.shape
        assert got.controls.dtype == torch.float32 and not got.states.requires_grad
        torch.testing.assert_close(got.controls, ref.controls, **TOL)
        torch.testing.assert_close(got.states, ref.states, **TOL)
    arrays = fast(fast.prepare(fs, rs), hypotheses=hypotheses, numpy=True)
    assert isinstance(arrays.states, np.ndarray)
    np.testing.assert_allclose(arrays.states, ref.states.numpy(), **TOL)


@pytest.mark.parametrize("name", list(PAPER_MODELS))
@pytest.mark.parametrize("n", [1, 7])
def test_fast_equals_forward_for_the_paper_models(name: str, n: int) -> None:
    _check(_model(PAPER_MODELS[name]), n)


@pytest.mark.parametrize("n", [1, 7])
@pytest.mark.parametrize("k", [None, 1, 2])
def test_fast_equals_forward_with_hypotheses(n: int, k: int | None) -> None:
    _check(_model(dataclasses.replace(PAPER_MODELS["tree_attn"], hypotheses=3)), n, k)


@pytest.mark.parametrize("cfg", [
    ModelConfig(encoder="gnn", attention=True, time_input=True, decoder_layers=3, hypotheses=2, **SMALL),
    ModelConfig(encoder="seq", attention=False, decoder_layers=1, **SMALL),
])
def test_fast_equals_forward_for_other_configs(cfg: ModelConfig) -> None:
    _check(_model(cfg), 7)


LINEAR = LinearSystem(A=((1.0, 0.0, 0.5), (0.0, 1.0, 0.0), (0.0, 0.0, 0.9)), B=((0.5, 0.0), (0.0, 0.5), (0.1, 0.2)),
                      u_min=(-1.0, -1.0), u_max=(1.0, 1.0), x0=(0.3, 0.6, 0.9))


@pytest.mark.parametrize("system", [DoubleIntegrator(x0=(0.3, 0.6, 0.1, -0.2)), LINEAR],
                         ids=["double_integrator", "linear"])
@pytest.mark.parametrize("cfg", [dataclasses.replace(PAPER_MODELS["tree_attn"], hypotheses=2), PAPER_MODELS["gnn"],
                                 ModelConfig(encoder="seq", attention=True, **SMALL)], ids=["tree_attn_h2", "gnn", "seq"])
def test_fast_equals_forward_on_every_system_kind(monkeypatch: pytest.MonkeyPatch, system: object,
                                                  cfg: ModelConfig) -> None:
    # the system's own feature map and step, in numpy (few rows and many) and torch (many rows)
    problem = ControlProblem(system=system, T=12, workspace=(0.0, 4.0, -1.0, 3.0))
    model = _model(cfg, problem=problem)
    assert fast_rollout(model)._jit is None  # the compiled rollout is the unicycle's alone
    for n in (1, 7):
        _check(model, n)
    monkeypatch.setattr(nf, "NUMPY_ROWS", 0)
    fast_rollout(model)._tw = None
    _check(model, 7)


@pytest.mark.parametrize("system", [None, DoubleIntegrator(), LINEAR], ids=["unicycle", "double_integrator", "linear"])
@pytest.mark.parametrize("rows", ["few", "many"])
def test_each_specs_own_start_equals_forward_from_it(monkeypatch: pytest.MonkeyPatch, system: object, rows: str) -> None:
    """x0 (B, n): the numpy decoder (scalar rows, one row and many) and the torch one start each
    spec's rows from its own start, as model.forward(x0=...) does; the compiled rollout is not used."""
    problem = ControlProblem() if system is None else ControlProblem(system=system, T=12, workspace=(0.0, 4.0, -1.0, 3.0))
    model = _model(dataclasses.replace(PAPER_MODELS["tree_attn"], hypotheses=2), problem=problem)
    n = problem.system.state_dim
    if rows == "many":
        monkeypatch.setattr(nf, "NUMPY_ROWS", 0)
    for lo, hi in ((0, 1), (0, 7)):
        fs, rs = FORMULAS[lo:hi], REGIONS[lo:hi]
        x0 = np.random.default_rng(hi).uniform(-1.0, 2.0, (hi - lo, n))
        for k in (1, None):
            with torch.no_grad():
                ref = model(model.prepare(fs, rs), hypotheses=k, x0=torch.as_tensor(x0, dtype=torch.float32))
            fast = fast_rollout(model)
            fast._tw = None
            got = fast(fast.prepare(fs, rs), hypotheses=k, x0=x0)
            torch.testing.assert_close(got.controls, ref.controls, **TOL)
            torch.testing.assert_close(got.states, ref.states, **TOL)
            assert not torch.allclose(got.states[:, 0], torch.as_tensor(problem.system.x0, dtype=torch.float32))
    with pytest.raises(ValueError, match="x0 has 2 starts for 1 specs"):
        fast_rollout(model)(fast_rollout(model).prepare(FORMULAS[:1], REGIONS[:1]), x0=np.zeros((2, n)))
    with pytest.raises(ValueError, match="finite starts"):
        fast_rollout(model)(fast_rollout(model).prepare(FORMULAS[:1], REGIONS[:1]), x0=np.full((1, n), np.nan))


@pytest.mark.parametrize("name", ["tree_attn", "gnn_attn", "seq"])
def test_the_large_batch_paths_equal_forward(monkeypatch: pytest.MonkeyPatch, name: str) -> None:
    # thresholds down: the torch decoder, torch products and index_add_, the sparse GNN, nn.LSTM
    for attr in ("NUMPY_ROWS", "BIG_ROWS", "DENSE_NODES", "SEQ_TORCH_SPECS"):
        monkeypatch.setattr(nf, attr, 0)
    monkeypatch.setattr(nf, "_SMALL_SCATTER", 0)
    _check(_model(dataclasses.replace(PAPER_MODELS[name], hypotheses=2, **SMALL)), 7)


def test_weights_changed_in_place_rebuild_the_cached_fast_path() -> None:
    cfg = ModelConfig(**SMALL)
    model = _model(cfg)
    fast = fast_rollout(model)
    assert fast_rollout(model) is fast
    batch = fast.prepare(FORMULAS, REGIONS)
    before = fast(batch).states
    with torch.no_grad():
        model.out.bias.add_(0.3)  # as an optimizer step would
    with torch.no_grad():
        ref = model(model.prepare(FORMULAS, REGIONS))
    torch.testing.assert_close(fast(batch).states, ref.states, **TOL)
    assert (before - ref.states).abs().max() > 1e-3
    for assign in (False, True):  # copied in place, or new parameter objects
        model.load_state_dict(_model(cfg, seed=2 + assign).state_dict(), assign=assign)
        with torch.no_grad():
            ref = model(model.prepare(FORMULAS, REGIONS))
        torch.testing.assert_close(fast(batch).states, ref.states, **TOL)


@pytest.mark.parametrize("encoder", ["tree", "gnn", "seq"])
def test_every_weight_array_starts_on_a_cache_line(encoder: str) -> None:
    from neural.fast.kernels import ALIGN, aligned, packed
    shapes = ((3, 5), (129, 7), (0, 4), (2, 3, 5), (7,))
    samples = [np.random.default_rng(0).normal(size=shape) for shape in shapes]
    for a in samples:
        b = aligned(a)
        assert (b.size == 0 or b.ctypes.data % ALIGN == 0) and b.flags.c_contiguous and b.dtype == np.float32
        np.testing.assert_array_equal(b, a.astype(np.float32))
    buf, table, views = packed(samples)  # one buffer: the compiled rollout's weights
    for a, v, row in zip(samples, views, table):
        assert (v.size == 0 or np.shares_memory(v, buf) and v.ctypes.data % ALIGN == 0) and v.flags.c_contiguous
        np.testing.assert_array_equal(v, a.astype(np.float32))
        assert buf[row[0]:row[0] + a.size].tolist() == v.ravel().tolist() and tuple(row[1:1 + a.ndim]) == a.shape
    model = _model(ModelConfig(encoder=encoder, attention=True, **SMALL))
    fast = fast_rollout(model)
    fast(fast.prepare(FORMULAS, REGIONS))  # builds the compiled path's arguments too
    def matrices(values: object) -> list[np.ndarray]:
        if isinstance(values, np.ndarray):
            return [values] if values.ndim >= 2 and values.size else []
        if isinstance(values, (list, tuple)):
            return [a for v in values for a in matrices(v)]
        return []
    arrays = matrices(list(vars(fast._w).values()))
    if fast._jit is not None:
        arrays += matrices(fast._jit.arrays)
    assert len(arrays) >= 4
    assert [a.shape for a in arrays if a.ctypes.data % ALIGN] == []


def test_training_mode_gives_the_same_numbers() -> None:
    # no layer of the controller depends on the mode (a module that does is refused below)
    model = _model(ModelConfig(encoder="gnn", **SMALL)).train()
    _check(model, 7)


def test_bad_inputs_and_unknown_models_are_refused() -> None:
    single = _model(PAPER_MODELS["tree_attn"])
    multi = _model(dataclasses.replace(PAPER_MODELS["tree_attn"], hypotheses=3))
    fs, rs = FORMULAS[:2], REGIONS[:2]
    with pytest.raises(ValueError, match="single hypothesis"):
        fast_rollout(single)(fast_rollout(single).prepare(fs, rs), hypotheses=2)
    batch = fast_rollout(multi).prepare(fs, rs)
    for bad in (0, 4, True, 1.0):
        with pytest.raises(ValueError, match="hypotheses"):
            fast_rollout(multi)(batch, hypotheses=bad)
    gnn = _model(PAPER_MODELS["gnn"])
    for wrong in (gnn.prepare(fs, rs), fast_rollout(gnn).prepare(fs, rs), fs):
        with pytest.raises(ValueError, match="tree model takes"):
            fast_rollout(single)(wrong)
    odd = _model(PAPER_MODELS["tree"])
    odd.encoder.dropout = nn.Dropout(0.1)
    with pytest.raises(ValueError, match="does not know module"):
        FastRollout(odd)
    with pytest.raises(ValueError, match="STLController"):
        FastRollout(nn.Linear(2, 2))  # type: ignore[arg-type]


needs_numba = pytest.mark.skipif(not nf.jit.AVAILABLE, reason="numba is not installed")


@needs_numba
@pytest.mark.parametrize("cfg", [
    PAPER_MODELS["tree_attn"],
    PAPER_MODELS["tree"],
    dataclasses.replace(PAPER_MODELS["tree_attn"], hypotheses=3, time_input=True, **SMALL),
    dataclasses.replace(PAPER_MODELS["tree"], hypotheses=2, **SMALL),
])
@pytest.mark.parametrize("small", [True, False])  # the few-row kernels or BLAS for every product
def test_the_compiled_tree_rollout_equals_forward_and_the_numpy_path(monkeypatch: pytest.MonkeyPatch,
                                                                     cfg: ModelConfig, small: bool) -> None:
    monkeypatch.setattr(nf, "SMALL_PRODUCTS", small)
    model = _model(cfg)
    fast = fast_rollout(model)
    assert fast._jit
    calls = []
    real = nf.jit.rollout_tree
    monkeypatch.setattr(nf.jit, "rollout_tree", lambda *a: calls.append(a[2]) or real(*a))
    _check(model, 1)
    _check(model, 7)
    assert calls  # the compiled path ran (and gave forward's numbers above)
    batch = fast.prepare(FORMULAS, REGIONS)
    n = len(calls)
    compiled = fast(batch, numpy=True)
    assert len(calls) == n + 1  # 7 specs, every row compiled (no limit by default)
    monkeypatch.setattr(nf, "JIT_ROWS", 0)  # the switch: the numpy path
    n = len(calls)
    plain = fast(batch, numpy=True)
    assert len(calls) == n
    np.testing.assert_allclose(compiled.states, plain.states, **TOL)
    np.testing.assert_allclose(compiled.controls, plain.controls, **TOL)
    monkeypatch.setattr(nf, "JIT_ROWS", 6)  # a limit: 7 specs' rows above it take the numpy path
    fast(batch, numpy=True)
    assert len(calls) == n


@needs_numba
def test_the_compiled_rollout_of_many_specs_equals_forward(monkeypatch: pytest.MonkeyPatch) -> None:
    # more specs than jit.SMALL_DOT: their spec vectors come from one product, not row by row
    specs = [s for seed in (5, 6) for s in sampler.sample_batch(None, np.random.default_rng(seed))]
    assert len(specs) > nf.jit.SMALL_DOT
    model = _model(PAPER_MODELS["tree_attn"])
    calls = []
    real = nf.jit.rollout_tree
    monkeypatch.setattr(nf.jit, "rollout_tree", lambda *a: calls.append(a[2]) or real(*a))
    _check_batch(model, [s.formula for s in specs], [s.regions_dict for s in specs], None)
    assert calls


@needs_numba
def test_the_compiled_rollout_reuses_its_workspace_whatever_it_holds(monkeypatch: pytest.MonkeyPatch) -> None:
    model = _model(PAPER_MODELS["tree_attn"])
    fast = fast_rollout(model)
    big = [s for seed in (5, 6) for s in sampler.sample_batch(None, np.random.default_rng(seed))]
    monkeypatch.setattr(nf.jit, "_WORK", threading.local())  # this thread's: none yet
    small_batch, big_batch = fast.prepare(FORMULAS, REGIONS), fast.prepare(big)
    fresh = fast(small_batch, numpy=True)  # from an empty workspace
    kept = nf.jit._WORK.buf
    assert kept.dtype == np.float32
    fast(big_batch)  # a larger batch needs a larger one: kept in its place
    assert nf.jit._WORK.buf.size > kept.size
    kept = nf.jit._WORK.buf
    kept[:] = np.nan  # whatever a call leaves there, the next reads none of it before writing it
    again = fast(small_batch, numpy=True)
    assert nf.jit._WORK.buf is kept  # reused, not grown
    np.testing.assert_array_equal(again.states, fresh.states)
    np.testing.assert_array_equal(again.controls, fresh.controls)
    odd = np.full(kept.size + 1, np.nan, np.float32)[1:]  # 4 bytes past where numpy put it
    nf.jit._WORK.buf = odd  # the arrays taken from it start on a cache line all the same
    np.testing.assert_array_equal(fast(small_batch, numpy=True).states, fresh.states)
    assert nf.jit._WORK.buf is odd
    monkeypatch.setattr(nf.jit, "_WORK", threading.local())
    monkeypatch.setattr(nf.jit, "KEEP_WORDS", 10)  # too large to keep: a fresh one on every call
    np.testing.assert_array_equal(fast(small_batch, numpy=True).states, fresh.states)
    assert not hasattr(nf.jit._WORK, "buf")


@needs_numba
def test_threads_rolling_out_at_once_each_have_their_own_workspace() -> None:
    model = _model(PAPER_MODELS["tree_attn"])
    fast = fast_rollout(model)
    batches = [fast.prepare(FORMULAS[i:] + FORMULAS[:i], REGIONS[i:] + REGIONS[:i]) for i in range(4)]
    want = [fast(b, numpy=True).states for b in batches]
    with ThreadPoolExecutor(4) as pool:  # the compiled rollout releases the GIL: the calls overlap
        got = list(pool.map(lambda i: [fast(batches[i], numpy=True).states for _ in range(30)], range(4)))
    for i in range(4):
        for states in got[i]:
            np.testing.assert_array_equal(states, want[i])


@needs_numba
def test_the_compiled_rollout_with_a_shifted_softmax(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(nf, "NO_SHIFT_BOUND", 0.0)  # every score bound above it: the max-shifted softmax
    model = _model(PAPER_MODELS["tree_attn"])
    assert fast_rollout(model)._w.shift and fast_rollout(model)._jit
    _check(model, 7)


def test_other_trees_and_a_missing_numba_take_the_numpy_path(monkeypatch: pytest.MonkeyPatch) -> None:
    deep = _model(dataclasses.replace(PAPER_MODELS["tree_attn"], decoder_layers=3, **SMALL))
    assert not fast_rollout(deep)._jit  # the compiled rollout is written for two decoder layers
    _check(deep, 7)
    monkeypatch.setattr(nf.jit, "AVAILABLE", False)
    plain = _model(PAPER_MODELS["tree_attn"])
    assert not FastRollout(plain)._jit
    _check(plain, 7)


@needs_numba
def test_the_compiled_float32_tanh_is_within_five_units() -> None:
    x = np.concatenate([np.linspace(-12, 12, 200001), [0.0, 1e-30, -1e-8, 1e9, -1e9]]).astype(np.float32)
    got = x.copy()
    nf.jit._tanh_all(got)
    assert got.dtype == np.float32
    assert np.abs(got.astype(np.float64) - np.tanh(x.astype(np.float64))).max() < 3.5e-7


@needs_numba
@pytest.mark.parametrize("rows", [1, 2, 3, 4, 5, 7, 16, nf.jit.SMALL_DOT, nf.jit.SMALL_DOT + 1])
@pytest.mark.parametrize("shape", [(37, 128), (128, 33), (5, 1)])
@pytest.mark.parametrize("small", [True, False])
def test_the_compiled_small_product_is_the_matrix_product(rows: int, shape: tuple[int, int], small: bool) -> None:
    rng = np.random.default_rng(rows)
    x = rng.normal(size=(rows + 3, shape[0])).astype(np.float32)  # rows beyond nr stay untouched
    w = rng.normal(size=shape).astype(np.float32)
    out = np.full((rows + 3, shape[1]), 7.0, np.float32)
    nf.jit._product_all(x, rows, w, np.ascontiguousarray(w.T), out, small)
    np.testing.assert_allclose(out[:rows], x[:rows].astype(np.float64) @ w, rtol=1e-5, atol=1e-5)
    assert (out[rows:] == 7.0).all()


@needs_numba
def test_the_hosts_product_kernels_follow_its_blas_core_never_a_timing(monkeypatch: pytest.MonkeyPatch) -> None:
    for core, small in (("SkylakeX", False), ("Cooperlake", False), ("Haswell", True), ("Zen", True), ("unknown", True)):
        monkeypatch.setattr(nf.kernels, "_SMALL", [])
        monkeypatch.setattr(nf.kernels, "blas_core", lambda core=core: core)
        monkeypatch.setattr(nf.kernels, "_product_all", None)  # nothing is timed
        assert nf.kernels.product_choice() == (small, nf.kernels._SMALL[0][1]) and core in nf.kernels._SMALL[0][1]
        assert nf.kernels.small_products() is small
    monkeypatch.undo()
    # a fresh process on this host makes the same choice
    code = "from neural.fast import kernels; print(kernels.product_choice())"
    other = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert other.stdout.strip() == str(nf.kernels.product_choice())


@needs_numba
def test_the_compiled_rollout_refuses_a_relation_the_tree_lstm_has_no_row_for() -> None:
    model = _model(PAPER_MODELS["tree_attn"])
    fast = fast_rollout(model)
    batch = fast.prepare(FORMULAS, REGIONS)
    assert fast._jit and batch.relation.size
    fast(batch)  # the batch as encoded rolls out
    odd = dataclasses.replace(batch, relation=np.where(np.arange(batch.relation.size) == 2, neural.encoding.REL_INTERVAL,
                                                       batch.relation))
    with pytest.raises(ValueError, match="tree relations must be in"):
        fast(odd)
    for code in (-1, 99):  # outside the table, negative (numpy would wrap it) or past its end
        wrong = dataclasses.replace(batch, relation=np.where(np.arange(batch.relation.size) == 2, code, batch.relation))
        with pytest.raises(ValueError, match="tree relations must be in"):
            fast(wrong)
        with pytest.raises(ValueError, match="tree relations must be in"):
            relation_rows(wrong.relation)  # the model's own encoder refuses it alike
