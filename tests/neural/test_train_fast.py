"""The training step's fast paths against the default path (neural/train_fast.py)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from neural.checkpoint import load_checkpoint
from neural.losses import prepare_batch, robustness_loss
from neural.model import PAPER_MODELS, ModelConfig, STLController
from neural.train import train
from neural.train_config import TrainConfig
from neural.train_fast import Prefetcher, adam, compile_for_training, flush_denormals, hoisted
from specs import sampler
from stl import parse

DEV = "data/dev.parquet"
MODEL = ModelConfig(encoder="tree", attention=True, encoder_hidden=32, embed_dim=16)


def _cfg(**kw) -> TrainConfig:
    base = dict(iterations=12, eval_every=12, checkpoint_every=4, eval_set=DEV, lr=3e-3, seed=4)
    base.update(kw)
    return TrainConfig(**base)


def _weights(path: str) -> dict[str, torch.Tensor]:
    return load_checkpoint(path)[0].state_dict()


@pytest.fixture(scope="module")
def plain(tmp_path_factory: pytest.TempPathFactory) -> dict[str, torch.Tensor]:
    """The default path's weights after the run."""
    return _weights(train(MODEL, _cfg(), tmp_path_factory.mktemp("plain"), progress=False)["checkpoint"])


def test_prefetched_training_is_the_default_training_bit_for_bit(tmp_path: Path, plain: dict) -> None:
    ahead = _weights(train(MODEL, _cfg(prefetch=True), tmp_path, progress=False)["checkpoint"])
    for k in plain:
        torch.testing.assert_close(ahead[k], plain[k], rtol=0, atol=0)


def test_a_prefetched_run_killed_and_resumed_draws_what_an_uninterrupted_one_does(tmp_path: Path, plain: dict) -> None:
    whole = plain
    part = train(MODEL, _cfg(prefetch=True), tmp_path / "cut", progress=False, stop_after=6)
    assert not part["finished"]  # the process had drawn batches beyond the checkpoint: they are dropped
    rest = train(MODEL, _cfg(prefetch=True), tmp_path / "cut", progress=False)
    assert rest["finished"]
    resumed = _weights(rest["checkpoint"])
    for k in whole:
        torch.testing.assert_close(resumed[k], whole[k], rtol=0, atol=0)


def test_prefetch_returns_batches_in_order_and_reraises_the_processs_error() -> None:
    calls = []

    def make(rng: np.random.Generator):
        calls.append(1)
        if len(calls) == 3:
            raise RuntimeError("boom in the process")
        return float(rng.random())

    want = np.random.default_rng(7)
    p = Prefetcher(make, np.random.default_rng(7).bit_generator.state)  # type: ignore[arg-type]
    try:
        for _ in range(2):
            item = p.next()
            assert item.batch == want.random()
            assert item.rng_state == want.bit_generator.state
        with pytest.raises(RuntimeError, match="boom in the process"):
            p.next()
    finally:
        p.close()
    with pytest.raises(ValueError, match="depth"):
        Prefetcher(make, want.bit_generator.state, depth=0)  # type: ignore[arg-type]


def test_the_prefetch_process_ends_with_close_and_its_death_is_reported() -> None:
    p = Prefetcher(lambda rng: rng.random(), np.random.default_rng(0).bit_generator.state)
    p.next()
    p.close()
    assert not p._proc.is_alive()
    q = Prefetcher(lambda rng: rng.random(), np.random.default_rng(0).bit_generator.state)
    try:
        q.next()
        os.kill(q._proc.pid, signal.SIGKILL)
        q._proc.join(5)
        with pytest.raises(RuntimeError, match="prefetch process stopped"):
            for _ in range(4):  # what it had queued, then the error
                q.next()
    finally:
        q.close()


def test_the_prefetch_process_of_a_killed_trainer_exits() -> None:
    script = (
        "import os, signal, sys, time, numpy as np\n"
        "from neural.train_fast import Prefetcher\n"
        "p = Prefetcher(lambda rng: rng.random(1 << 20), np.random.default_rng(0).bit_generator.state)\n"
        "p.next()\n"
        "time.sleep(0.5)\n"  # its queue full, and 8 MB more waiting for a pipe nobody will read
        "print(p._proc.pid, flush=True)\n"
        "os.kill(os.getpid(), signal.SIGKILL)\n"
    )
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120,
                         env={**os.environ, "PYTHONPATH": os.getcwd()})
    child = int(out.stdout.split()[0])
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and _running(child):
        time.sleep(0.1)
    assert not _running(child), "the prefetch process outlived its trainer"


def _running(pid: int) -> bool:
    """Whether ``pid`` is a live process (a zombie, exited but not reaped, is not)."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.slow
@pytest.mark.parametrize("config", [MODEL, PAPER_MODELS["tree_attn"]], ids=["small", "paper_tree_attn"])
def test_the_compiled_objective_and_gradients_match_the_default_path(config: ModelConfig) -> None:
    torch.manual_seed(0)
    eager = STLController(config)
    fast = STLController(config)
    fast.load_state_dict(eager.state_dict())
    smooth = compile_for_training(fast)
    rng = np.random.default_rng(0)
    # the second batch reuses the compiled graphs (new numbers, same shapes); the next ones anneal
    # beta, as beta_start != beta_end does: the objective is compiled once more, for beta as a symbol
    for beta in (10.0, 10.0, 4.5, 27.25, 80.0):
        specs = sampler.sample_batch(None, rng)
        losses = []
        for model, fn in ((eager, None), (fast, smooth)):
            model.zero_grad()
            with flush_denormals(fn is not None):  # as the trainer's fast path steps
                loss = robustness_loss(model, prepare_batch(model, specs, on_device=fn is not None), beta, TrainConfig(), fn)
            loss.backward()
            losses.append(loss.detach())
        torch.testing.assert_close(losses[1], losses[0], rtol=1e-5, atol=1e-6)
        for (name, p), q in zip(eager.named_parameters(), fast.parameters()):
            torch.testing.assert_close(q.grad, p.grad, rtol=1e-4, atol=1e-6, msg=name)


def test_flush_denormals_flushes_within_and_restores_after() -> None:
    tiny = torch.tensor([1e-39])  # subnormal in float32
    assert float(tiny * 1.0) > 0
    with flush_denormals():
        assert float(tiny * 1.0) == 0.0
        assert float(torch.tensor([1e-30]) * 1.0) > 0  # normal floats untouched
    assert float(tiny * 1.0) > 0
    with pytest.raises(RuntimeError), flush_denormals():
        raise RuntimeError("an error inside")
    assert float(tiny * 1.0) > 0  # restored on the way out of an error too
    with flush_denormals(False):
        assert float(tiny * 1.0) > 0


def test_the_fast_paths_adam_is_fused_and_makes_the_default_update() -> None:
    torch.manual_seed(0)
    a, b = STLController(MODEL), STLController(MODEL)
    b.load_state_dict(a.state_dict())
    fast, plain = adam(a.parameters(), _cfg(compile=True)), adam(b.parameters(), _cfg())
    assert fast.defaults["fused"] and not plain.defaults["fused"]
    for step in range(5):
        for m, opt in ((a, fast), (b, plain)):
            torch.manual_seed(step)
            opt.zero_grad()
            (m(m.prepare(sampler.sample_batch(None, np.random.default_rng(step))[:6])).states ** 2).mean().backward()
            opt.step()
    for (name, p), q in zip(a.named_parameters(), b.parameters()):
        torch.testing.assert_close(p, q, atol=1e-5, rtol=1e-4, msg=name)
    fast.load_state_dict(plain.state_dict())  # the same state: a run resumes across the switch


def test_the_fused_adams_steps_reach_the_inference_fast_path() -> None:
    """The fused kernel does not bump the parameters' version counters by itself; the trainer's
    evaluations go through neural.fast, whose weight snapshot must see every step."""
    from neural.fast import fast_rollout

    torch.manual_seed(0)
    model = STLController(MODEL)
    specs = sampler.sample_batch(None, np.random.default_rng(0))[:3]
    fast = fast_rollout(model)
    before = fast(fast.prepare(specs)).controls.clone()
    opt = adam(model.parameters(), _cfg(compile=True))
    opt.zero_grad()
    (model(model.prepare(specs)).controls ** 2).mean().backward()
    opt.step()
    after = fast(fast.prepare(specs)).controls
    with torch.no_grad():
        expected = model(model.prepare(specs)).controls
    assert not torch.allclose(before, after)
    torch.testing.assert_close(after, expected, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("cfg", [
    PAPER_MODELS["tree_attn"], PAPER_MODELS["seq"], PAPER_MODELS["gnn_attn"],
    ModelConfig(encoder="tree", attention=True, encoder_hidden=32, embed_dim=16, hypotheses=4, time_input=True),
    ModelConfig(encoder="tree", attention=True, encoder_hidden=32, embed_dim=16, relative_attention=True, steer=True),
], ids=["tree_attn", "seq", "gnn_attn", "K4_time", "relative_steer"])
def test_the_hoisted_decoder_and_tree_encoder_compute_the_default_functions(cfg: ModelConfig) -> None:
    """The hoisted forms (what compile_for_training compiles) reorder sums, so outputs and
    gradients agree with the default forms to float rounding, not bit for bit."""
    torch.manual_seed(3)
    model = STLController(cfg)
    decode, forward = hoisted(model)
    until = [parse("!in(1, 2, 1, 2) U[0,4] in(3, 4, 3, 4)"), parse("F[0,10] (in(0,1,0,1) U[2,6] (in(2,3,2,3) & !in(1,2,3,4)))")]
    batch = model.prepare(sampler.sample_batch(None, np.random.default_rng(5))[:12] + until)  # every relation
    results = []
    for hoist in (False, True):
        if hoist:
            model.decode, model.encoder.forward = decode, forward  # type: ignore[method-assign]
        model.zero_grad()
        enc, roll = model.encoder(batch), model(batch)
        (roll.states.square().mean() + roll.controls.sin().mean() + enc.memory.square().mean()).backward()
        results.append((enc, roll.controls, roll.states, roll.attention,
                        {n: p.grad.clone() for n, p in model.named_parameters() if p.grad is not None}))
    (enc0, u0, x0, w0, g0), (enc1, u1, x1, w1, g1) = results
    for a, b in zip(enc0, enc1):
        torch.testing.assert_close(b, a, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(u1, u0, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(x1, x0, rtol=1e-5, atol=1e-5)
    if w0 is not None:
        torch.testing.assert_close(w1, w0, rtol=1e-5, atol=1e-6)
    assert g0.keys() == g1.keys()
    for name in g0:
        torch.testing.assert_close(g1[name], g0[name], rtol=1e-4, atol=1e-6, msg=name)
    assert not all(torch.equal(g1[n], g0[n]) for n in g0)  # the hoisted forms did run: rounding differs
