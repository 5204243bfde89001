"""Training the controller: the paper's Algorithm 1, and oracle-guided imitation first.

``paper``: every iteration samples one specification of every template variant (54),
rolls the controller out from x0 through the torch dynamics and minimises the negative
mean smooth robustness (Adam, back-propagation through time).

``oracle``: first imitate the oracle's controls on certified training specifications
(teacher forcing: the decoder reads the oracle's states; loss = mean squared error of the
controls scaled to [-1, 1]), then continue exactly as ``paper``.

The run is a sequence of explicit :class:`Phase` s (imitation, then robustness); each phase
starts its own Adam, so the imitation's moment estimates do not carry into the robustness
phase. A multi-hypothesis controller (``ModelConfig.hypotheses = K``) is trained with a
relaxed winner-take-all over its K rollouts in both phases (``wta_epsilon``): in the
robustness phase the hypothesis of highest smooth robustness wins each spec, in imitation
the one nearest to the demonstration.

Our choices where the paper is silent: gradient-norm clipping at ``clip`` (default
1.0) and beta annealed linearly from ``beta_start`` to ``beta_end`` over the robustness
iterations (default 10 -> 10, i.e. fixed). Every ``eval_every`` iterations the held-out
set is scored with *exact* robustness and a row is appended to ``log.csv``. A
checkpoint (weights, both configs, optimiser and RNG states) is written atomically every
``checkpoint_every`` iterations and at the end; a rerun with the same configs resumes.
``compile`` and ``prefetch`` switch on the step's fast paths (:mod:`neural.train_fast`).

A problem with a start distribution (``ControlProblem.start``) trains on pairs (x0, phi), as the
paper's Algorithm 1 states it: every robustness step draws each spec's x0 from the box, from a
generator of its own (``SeedSequence(seed, spawn_key=(START_STREAM,))``, saved in the checkpoint
beside the specs' one), and rolls out from it; imitation starts each demonstration's rollout at
its own first state (where the oracle's trajectory starts). Without one, nothing of this runs:
the same draws in the same order as before.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

from control.problem import ControlProblem
from infra.lock import output_lock
from infra.provenance import atomic_write, git_revision, remove_stale_temps
from infra.signals import deferred_interrupts
from neural.checkpoint import append_log_row, check_transferable, load_checkpoint, save_checkpoint, trim_log
from neural.data import check_starts, load_demonstrations, load_specs, pool_by_variant
from neural.evaluation import evaluate, summarize
from neural.losses import EncodedBatch, PreparedBatch, encode_batch, finish_batch, imitation_loss, robustness_terms
from neural.model import ModelConfig, STLController
from neural.propose import win_shares
from neural.train_config import (
    HARD_DECAY, HARD_FLOOR, TrainConfig, beta_at, lr_at, same_training, train_config_from_json,
)
from neural.train_fast import Prefetcher, adam, compile_for_training, flush_denormals
from specs import sampler, telograf, templates
from specs.sampler import sampler_for
from specs.spec import starts_of

#: a hypothesis counts as live when it wins at least this share of the held-out specs
LIVE_SHARE = 0.05
#: the spawn key of the start draws' generator (the specs' generator is the seed's own)
START_STREAM = 1
#: ... and the training disturbance's (``TrainConfig.train_disturbance``)
NOISE_STREAM = 2


class HardVariants:
    """``TrainConfig.hard_specs``: each variant's running failure rate on the training batches
    (the share of its specs whose best rollout has smooth robustness < 0), and the variants of the
    extra specs, drawn in proportion to it plus :data:`HARD_FLOOR`."""

    def __init__(self, n: int, rate: list[float] | None = None) -> None:
        self.rate = np.zeros(n) if rate is None else np.asarray(rate, dtype=np.float64)
        if self.rate.shape != (n,):
            raise ValueError(f"a failure rate per variant ({n}) was expected, got {self.rate.shape}")

    def draw(self, count: int, rng: np.random.Generator) -> np.ndarray:
        """``count`` variant indices (count,)."""
        p = self.rate + HARD_FLOOR
        return rng.choice(len(p), size=count, p=p / p.sum())

    def observe(self, variant: np.ndarray, best: np.ndarray) -> None:
        """One batch: each spec's variant index (B,) and best smooth robustness (B,)."""
        n = len(self.rate)
        seen = np.bincount(variant, minlength=n)
        failed = np.bincount(variant, weights=(best < 0).astype(np.float64), minlength=n)
        hit = seen > 0
        self.rate[hit] = HARD_DECAY * self.rate[hit] + (1 - HARD_DECAY) * failed[hit] / seen[hit]


# ---------------------------------------------------------------- the trainer ----


@dataclass(frozen=True)
class Phase:
    """One stage of a run: its name (as logged), its length and its loss."""

    name: str
    steps: int
    loss: Callable[[int], torch.Tensor]
    """iteration -> scalar loss; also sets the learning rate of that iteration"""


class Trainer:
    """One training run in ``out_dir``: builds or resumes the model, then runs its phases."""

    def __init__(self, model_cfg: ModelConfig, cfg: TrainConfig, out_dir: str | Path, progress: bool,
                 problem: ControlProblem, eval_specs: Any = None) -> None:
        self.cfg, self.out = cfg, Path(out_dir)
        if cfg.device == "cuda" and not torch.cuda.is_available():
            raise ValueError("device cuda was asked for but torch sees no CUDA device")
        # refused before anything is written (``eval_specs``: already read and checked)
        self.eval_specs = held_out_specs(cfg.eval_set, problem) if eval_specs is None else eval_specs
        self.out.mkdir(parents=True, exist_ok=True)
        torch.set_num_threads(cfg.threads)
        self.ckpt_path, self.log_path = self.out / "checkpoint.pt", self.out / "log.csv"
        for path in (self.ckpt_path, self.log_path, self.out / "config.json"):  # left by a killed run
            remove_stale_temps(path)
        torch.manual_seed(cfg.seed)
        self.model = STLController(model_cfg, problem).to(cfg.device)
        self.rng = np.random.default_rng(cfg.seed)
        self.start_rng = (np.random.default_rng(np.random.SeedSequence(cfg.seed, spawn_key=(START_STREAM,)))
                          if problem.start is not None else None)  # a resumed run restores its state
        self.noise_rng = (np.random.default_rng(np.random.SeedSequence(cfg.seed, spawn_key=(NOISE_STREAM,)))
                          if cfg.train_disturbance > 0 else None)
        self.variants: list[Any] = (templates.variants(templates.TRAIN_TEMPLATES) if cfg.specs == "templates"
                                    else [telograf.Family(f) for f in telograf.FAMILIES])
        self.form = telograf.FormConfig(T=problem.T, workspace=problem.workspace) if cfg.specs == "telograf" else None
        self.hard = HardVariants(len(self.variants)) if cfg.hard_specs else None  # a resumed run restores its rates
        self.phase, self.it, self.elapsed, opt_state = self._resume(model_cfg, problem)
        if cfg.init_from and opt_state is None:
            self._start_from(cfg.init_from, model_cfg, problem)
        if not self.ckpt_path.exists() or not (self.out / "config.json").exists():  # a resumed run keeps its revision
            blob = {"model": dataclasses.asdict(model_cfg), "train": dataclasses.asdict(cfg), "revision": git_revision()}
            atomic_write(self.out / "config.json", lambda p: p.write_text(json.dumps(blob, indent=2) + "\n"))
        self.smooth = compile_for_training(self.model) if cfg.compile else None
        self.prefetcher: Prefetcher | None = None
        self.opt = adam(self.model.parameters(), cfg)
        if opt_state is not None:
            self.opt.load_state_dict(opt_state)
        # the templates at the problem's horizon and workspace
        self.sampler = dataclasses.replace(sampler_for(self.model.problem), fg_window=cfg.fg_window)
        self.pool = pool_by_variant(cfg.train_pool, self.variants) if cfg.train_pool else None
        self._batch_variants = np.empty(0, dtype=np.int64)
        need_demo = self.phase == "imitation" or (cfg.objective == "oracle" and cfg.imitation_weight > 0)
        self.demo = load_demonstrations(cfg.demonstrations, cfg.device, self.model.problem) if need_demo else None  # type: ignore[arg-type]
        self.bar = _bar(progress, cfg, self.phase, self.it)
        self.interrupted: Callable[[], bool] = lambda: False
        """polled between iterations: True stops the run there, as stop_after does (see train())"""
        self.t_start = time.perf_counter() - self.elapsed

    def _resume(self, model_cfg: ModelConfig, problem: ControlProblem) -> tuple[str, int, float, dict[str, Any] | None]:
        """(phase, iteration, elapsed seconds, optimizer state) of the checkpoint, or a fresh start."""
        cfg = self.cfg
        first = "imitation" if cfg.objective == "oracle" and cfg.imitation_iterations > 0 else "robustness"
        if not self.ckpt_path.exists():  # a run killed before its first checkpoint starts over, log included
            self.log_path.unlink(missing_ok=True)
            return first, 0, 0.0, None
        resumed, payload = load_checkpoint(self.ckpt_path, cfg.device, problem)
        if not same_training(train_config_from_json(payload["train_config"]), cfg) or resumed.cfg != model_cfg:
            raise ValueError(f"{self.ckpt_path} was trained with other settings; use another --out to start afresh")
        self.model = resumed
        st = payload["state"]
        self.rng.bit_generator.state = json.loads(st["numpy_rng"])
        torch.set_rng_state(st["torch_rng"])
        if self.start_rng is not None and "start_rng" in st:
            self.start_rng.bit_generator.state = json.loads(st["start_rng"])
        if self.noise_rng is not None and "noise_rng" in st:
            self.noise_rng.bit_generator.state = json.loads(st["noise_rng"])
        if self.hard is not None and "hard_rate" in st:
            self.hard = HardVariants(len(self.variants), json.loads(st["hard_rate"]))
        trim_log(self.log_path, _PHASES, st["phase"], int(st["iteration"]))
        return st["phase"], int(st["iteration"]), float(st["elapsed_s"]), st["optimizer"]

    def _start_from(self, path: str, model_cfg: ModelConfig, problem: ControlProblem) -> None:
        """Load the weights of the checkpoint at ``path`` (a run directory or its checkpoint.pt), trained
        on this problem or on one with the same system kind and horizon (:func:`check_transferable`)."""
        p = Path(path)
        if p.is_dir():
            p = p / "checkpoint.pt"
        start, _ = load_checkpoint(p, self.cfg.device, None)
        check_transferable(p, start.problem, problem)
        if start.cfg != model_cfg:
            raise ValueError(f"init_from {p} has other model settings than this run's; train with its settings")
        self.model.load_state_dict(start.state_dict())

    # ---- the phases ----
    def phases(self) -> list[Phase]:
        cfg, model = self.cfg, self.model
        out = []
        if cfg.objective == "oracle" and cfg.imitation_iterations > 0:
            def imitate(it: int) -> torch.Tensor:
                self._set_lr(cfg.imitation_lr)
                return imitation_loss(model, self.demo, self.rng, cfg)  # type: ignore[arg-type]
            out.append(Phase("imitation", cfg.imitation_iterations, imitate))

        def robust(it: int) -> torch.Tensor:
            batch = self._next_batch()
            self._set_lr(lr_at(cfg, it))
            if self.start_rng is None and self.noise_rng is None:  # the paper's fixed x0
                loss, best = robustness_terms(model, batch, beta_at(cfg, it), cfg, self.smooth)
            else:
                x0 = self._starts(batch) if self.start_rng is not None else None
                loss, best = robustness_terms(model, batch, beta_at(cfg, it), cfg, self.smooth, x0=x0,
                                              noise=self._noise(batch))
            if self.hard is not None:
                self.hard.observe(self._batch_variants, best.cpu().numpy())
            if self.demo is not None and cfg.imitation_weight > 0:
                loss = loss + cfg.imitation_weight * imitation_loss(model, self.demo, self.rng, cfg)
            return loss
        out.append(Phase("robustness", cfg.iterations, robust))
        return out

    def _starts(self, batch: list[sampler.Specification] | PreparedBatch) -> torch.Tensor:
        """(B, n) one start per spec of the batch: drawn from the problem's start distribution, or
        with ``specs = telograf`` each spec's own (drawn with it, clear of its circles)."""
        size = batch.size if isinstance(batch, PreparedBatch) else len(batch)
        if self.form is None:
            x0 = self.model.problem.start.sample(self.start_rng, size)  # type: ignore[union-attr]
        else:
            x0 = batch.starts if isinstance(batch, PreparedBatch) else starts_of(batch)
            if x0 is None or np.shape(x0) != (size, self.model.problem.system.state_dim):
                raise ValueError("specs = telograf: every spec of a batch needs its own start (x0)")
        return torch.as_tensor(x0, dtype=self.model.x0.dtype, device=self.model.x0.device)

    def _noise(self, batch: list[sampler.Specification] | PreparedBatch) -> torch.Tensor | None:
        """(B, T, n) the problem's disturbance times ``train_disturbance`` per spec, or None without it."""
        if self.noise_rng is None:
            return None
        size = batch.size if isinstance(batch, PreparedBatch) else len(batch)
        problem = self.model.problem
        w = problem.disturbance.sample(self.noise_rng, (size, problem.T), self.cfg.train_disturbance)  # type: ignore[union-attr]
        return torch.as_tensor(w, dtype=self.model.x0.dtype, device=self.model.x0.device)

    def _draw(self, v: templates.Variant | telograf.Family, rng: np.random.Generator | None = None) -> sampler.Specification:
        """One training spec of variant (or family) ``v``: sampled afresh, or drawn from the certified pool."""
        rng = self.rng if rng is None else rng
        if self.pool is None:
            if isinstance(v, telograf.Family):
                return telograf.sample(v.id, rng, self.form, self.model.problem.system.state_dim)  # type: ignore[arg-type]
            return sampler.sample_spec(v, rng, self.sampler)
        rows = self.pool[v.id]
        return rows[int(rng.integers(len(rows)))]

    def _next_batch(self) -> list[sampler.Specification] | PreparedBatch:
        """The robustness step's specs (one per variant, specs_per_variant times, then the
        ``hard_specs``), drawn here or taken from the prefetch process, whose generator state the
        trainer then adopts. Hard specs depend on the last step, so they are never drawn ahead."""
        cfg = self.cfg
        if self.hard is not None:
            index = np.concatenate([np.repeat(np.arange(len(self.variants)), cfg.specs_per_variant),
                                    self.hard.draw(cfg.hard_specs, self.rng)])
            self._batch_variants = index
            return [self._draw(self.variants[i]) for i in index]
        if not cfg.prefetch or (self.demo is not None and cfg.imitation_weight > 0):
            return [self._draw(v) for v in self.variants for _ in range(cfg.specs_per_variant)]
        if self.prefetcher is None:
            def make(rng: np.random.Generator) -> EncodedBatch:  # in the prefetch process
                return encode_batch(self.model, [self._draw(v, rng) for v in self.variants
                                                 for _ in range(cfg.specs_per_variant)])
            self.prefetcher = Prefetcher(make, self.rng.bit_generator.state,
                                         finish=lambda b: finish_batch(self.model, b, on_device=self.smooth is not None))
        item = self.prefetcher.next()
        self.rng.bit_generator.state = item.rng_state
        return item.batch

    def _set_lr(self, lr: float) -> None:
        for g in self.opt.param_groups:
            g["lr"] = lr

    def run(self, stop_after: int | None = None) -> dict[str, Any]:
        """Run the remaining phases (or ``stop_after`` iterations of them); a summary."""
        names = [p.name for p in self.phases()]
        done_now, last_row = 0, {}
        try:
            for phase in self.phases()[names.index(self.phase):]:
                if phase.name != self.phase:  # a new phase: its own optimizer, from iteration 0
                    self.phase, self.it = phase.name, 0
                    self.opt = adam(self.model.parameters(), self.cfg)
                while self.it < phase.steps and (stop_after is None or done_now < stop_after) and not self.interrupted():
                    loss_val = self._step(phase)
                    done_now += 1
                    if self.it % self.cfg.eval_every == 0 or self.it == phase.steps:
                        last_row = self._log_eval(loss_val)
                    if self.it % self.cfg.checkpoint_every == 0 or self.it == phase.steps:
                        self._save()
                if self.it < phase.steps:
                    break
        finally:
            if self.prefetcher is not None:
                self.prefetcher.close()
                self.prefetcher = None
            if self.bar is not None:
                self.bar.close()
        if done_now or not self.ckpt_path.exists():  # a finished run, resumed, is left as it was
            self._save()
        finished = self.phase == "robustness" and self.it >= self.cfg.iterations
        return {"checkpoint": str(self.ckpt_path), "log": str(self.log_path), "finished": finished,
                "phase": self.phase, "iteration": self.it, "steps_run": done_now, "wall_s": round(time.perf_counter() - self.t_start, 2),
                "last_eval": last_row}

    def _step(self, phase: Phase) -> float:
        with flush_denormals(self.cfg.compile):  # the fast path only: the default path stays bit for bit
            loss = phase.loss(self.it)
            self.opt.zero_grad(set_to_none=True)
            loss.backward()
            if self.cfg.clip > 0:
                torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.cfg.clip)
            self.opt.step()
        self.it += 1
        if self.bar is not None:
            self.bar.update(1)
        return float(loss.detach())

    # ---- bookkeeping ----
    def _state(self) -> dict[str, Any]:
        return {"optimizer": self.opt.state_dict(), "numpy_rng": json.dumps(self.rng.bit_generator.state),
                "torch_rng": torch.get_rng_state(), "phase": self.phase, "iteration": self.it,
                "elapsed_s": time.perf_counter() - self.t_start,
                **({"hard_rate": json.dumps(self.hard.rate.tolist())} if self.hard is not None else {}),
                **({"start_rng": json.dumps(self.start_rng.bit_generator.state)} if self.start_rng is not None else {}),
                **({"noise_rng": json.dumps(self.noise_rng.bit_generator.state)} if self.noise_rng is not None else {})}

    def _save(self) -> None:
        save_checkpoint(self.ckpt_path, self.model, self.cfg, self._state())

    def _log_eval(self, loss: float) -> dict[str, Any]:
        frame = evaluate(self.model, self.eval_specs)
        res = summarize(frame)
        row = {"phase": self.phase, "iteration": self.it, "wall_s": round(time.perf_counter() - self.t_start, 3),
               "loss": loss, "beta": beta_at(self.cfg, self.it) if self.phase == "robustness" else float("nan"),
               "success_rate": res["success_rate"], "mean_robustness": res["mean_robustness"]}
        k = self.model.cfg.hypotheses
        if k > 1:  # a column only multi-hypothesis logs have: the paper's logs keep their shape
            row["live_hypotheses"] = int((win_shares(frame["hypothesis"].to_numpy(), k) >= LIVE_SHARE).sum())
        append_log_row(self.log_path, row)
        if self.bar is not None:
            self.bar.set_postfix(success=f"{res['success_rate']:.3f}", rho=f"{res['mean_robustness']:.3f}",
                                 phase=self.phase)
        return row


def held_out_specs(path: str, problem: ControlProblem) -> Any:
    """The held-out set (a SpecSet), every spec within the problem's horizon; ValueError otherwise."""
    try:
        specs = load_specs(path)
    except ValueError as e:
        raise ValueError(f"held-out set (eval_set): {e}") from None
    try:
        check_starts(specs, problem, f"held-out set {path}")
        for f in specs.formulas:
            problem.check_horizon(f)
    except ValueError as e:
        raise ValueError(f"held-out set {path} does not fit the problem: {e}; pass an eval set "
                         f"made for it (study dataset --problem)") from None
    return specs


def train(model_cfg: ModelConfig, cfg: TrainConfig, out_dir: str | Path, progress: bool = True,
          problem: ControlProblem = ControlProblem(), stop_after: int | None = None) -> dict[str, Any]:
    """Train (or resume) into ``out_dir``: checkpoint.pt, log.csv, config.json. Returns a summary.

    ``stop_after``: stop once this many iterations of the run are done (tests use it to
    simulate a kill); the checkpoint then resumes the run. SIGINT or SIGTERM stops it the same
    way (a checkpoint at the iteration reached), then takes its usual effect. Another process
    training into ``out_dir`` meanwhile is refused (:class:`infra.lock.OutputInUse`).
    """
    # one process per run directory; a signal stops the run at an iteration's end, checkpointed
    eval_specs = held_out_specs(cfg.eval_set, problem)  # a refused run writes nothing, not even its lock
    if cfg.train_disturbance > 0 and problem.disturbance is None:
        raise ValueError("train_disturbance needs a problem with a disturbance (a problem file's disturbance)")
    with output_lock(out_dir), deferred_interrupts() as interrupted:
        trainer = Trainer(model_cfg, cfg, out_dir, progress, problem, eval_specs)
        trainer.interrupted = interrupted
        return trainer.run(stop_after)


_PHASES = ("imitation", "robustness")


def _bar(enabled: bool, cfg: TrainConfig, phase: str, it: int) -> Any:
    if not enabled:
        return None
    from tqdm import tqdm

    total = cfg.iterations + (cfg.imitation_iterations if cfg.objective == "oracle" else 0)
    done = it + (cfg.imitation_iterations if phase == "robustness" and cfg.objective == "oracle" else 0)
    return tqdm(total=total, initial=done, unit="it", desc="training", file=sys.stderr, dynamic_ncols=True)
