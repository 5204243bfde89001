"""How to train (:class:`TrainConfig`, whose fields are ``study train``'s options), when a
checkpoint's training may resume under a config, and the schedules of beta and the learning rate."""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path

from specs import templates

#: ``TrainConfig.hard_specs``: the running failure rate's decay per iteration (about 20 iterations'
#: memory) and the floor added to every variant's rate, so that every variant can be drawn.
HARD_DECAY = 0.95
HARD_FLOOR = 0.01
#: ``TrainConfig.specs``: where the robustness phase draws its specs
SPEC_SOURCES = ("templates", "telograf")


@dataclass(frozen=True)
class TrainConfig:
    """How to train (the fields become ``study train`` options)."""

    objective: str = "paper"
    """paper (Algorithm 1) or oracle (imitation of oracle demonstrations, then paper)"""
    iterations: int = 2000
    """robustness iterations (each one batch of specs_per_variant x 54 specifications)"""
    specs_per_variant: int = 1
    """specifications per template variant in each iteration (the paper: 1)"""
    lr: float = 3e-4
    """Adam learning rate (the paper: 3e-4)"""
    lr_final: float | None = None
    """if set, cosine decay of the learning rate to this value"""
    clip: float = 1.0
    """gradient-norm clipping (0: none)"""
    beta_start: float = 10.0
    """smooth-robustness temperature at the first iteration"""
    beta_end: float = 10.0
    """... and at the last (linear in between)"""
    eval_every: int = 100
    """iterations between evaluations on the held-out set"""
    eval_set: str = "data/dev.parquet"
    """held-out specifications (Parquet or CSV with formula and regions columns)"""
    checkpoint_every: int = 100
    """iterations between checkpoints"""
    seed: int = 0
    """seeds the weights and the training specifications"""
    threads: int = 1
    """torch intra-op threads"""
    device: str = "cpu"
    """cpu or cuda"""
    demonstrations: str | None = None
    """oracle objective: Parquet of certified specs with the oracle's controls and states"""
    imitation_iterations: int = 500
    """oracle objective: imitation steps before the robustness phase"""
    imitation_batch: int = 128
    """oracle objective: demonstrations per imitation step"""
    imitation_lr: float = 1e-3
    """oracle objective: learning rate of the imitation phase"""
    imitation_mode: str = "teacher"
    """oracle objective: teacher (demonstrated states fed to the decoder, controls matched) or
    free (the controller's own rollout, its states matched to the demonstration's)"""
    imitation_weight: float = 0.0
    """oracle objective: weight of the imitation loss kept in the robustness phase (0: none)"""
    rho_cap: float | None = None
    """if set, the robustness loss is -mean(min(rho, rho_cap)): satisfied specs stop pulling"""
    wta_epsilon: float = 0.05
    """multi-hypothesis controllers: relaxed winner-take-all, each spec's best hypothesis gets weight
    1 - eps in the loss and every other eps / (K - 1), so no hypothesis is left without gradient"""
    train_pool: str | None = None
    """robustness phase: draw each variant's specs from the feasible rows of this certified dataset
    (it needs a variant column; e.g. ``study dataset`` with a seed apart from the test sets')
    instead of sampling the templates afresh, so training sees only satisfiable specs"""
    compile: bool = False
    """fast path: torch.compile the encoder, the decoder's rollout and, when beta is fixed, the
    smooth robustness (the same objective to float rounding; the first steps pay the compile time)"""
    prefetch: bool = False
    """fast path: draw and prepare the robustness phase's batches ahead in a forked process (the same
    batches; not with imitation_weight > 0, whose draws share the generator, nor with hard_specs,
    whose draws depend on the last step)"""
    fg_window: str = "table"
    """robustness phase: FG leaves of sampled training specs read F[0,T-tau] G[0,tau] (table, the
    paper's Table III) or F[0,T] G[0,tau] (figure, the form of its Figure 3 caption)"""
    hard_specs: int = 0
    """robustness phase: this many specs more per iteration, their variants drawn in proportion to
    each variant's recent failure rate on the training batches themselves (a running mean, decay
    :data:`HARD_DECAY` per iteration, of the share of its specs whose best rollout has smooth
    robustness < 0, plus :data:`HARD_FLOOR`); 0: none (the paper's uniform batches)"""
    train_disturbance: float = 0.0
    """robustness phase: the problem's disturbance, times this scale, added after each step of every
    training rollout, which the decoder reads back (domain randomisation for the closed loop; its own
    seeded generator); 0: none. Needs a problem with a disturbance"""
    init_from: str | None = None
    """if set, a fresh run starts from this checkpoint's weights instead of a random draw (its model
    settings and problem must be the run's; the optimiser and schedules start afresh), e.g. to go on
    training a finished run with a second robustness phase"""
    specs: str = "templates"
    """robustness phase: what each step's specs are drawn from: templates (the paper's T1-T4
    training templates, one batch per variant) or telograf (the TeLoGraF form's four families,
    :mod:`specs.telograf`, at the problem's horizon and workspace, each spec from its own start
    drawn clear of its circles; a train_pool's rows from their x0)"""

    @property
    def needs_demonstrations(self) -> bool:
        return reads_demonstrations(self.objective, self.imitation_iterations, self.imitation_weight)

    def __post_init__(self) -> None:
        if self.objective not in ("paper", "oracle"):
            raise ValueError(f"objective must be paper or oracle, got {self.objective!r}")
        if self.needs_demonstrations and not self.demonstrations:
            raise ValueError("the oracle objective needs demonstrations (a certified set with controls)")
        if not (isinstance(self.hard_specs, int) and self.hard_specs >= 0):
            raise ValueError(f"hard_specs must be a non-negative integer, got {self.hard_specs!r}")
        for name in ("iterations", "specs_per_variant", "eval_every", "checkpoint_every", "threads",
                     "imitation_iterations", "imitation_batch"):
            if getattr(self, name) < (0 if name in ("iterations", "imitation_iterations") else 1):
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        templates.check_fg_window(self.fg_window)
        if self.specs not in SPEC_SOURCES:
            raise ValueError(f"specs must be one of {', '.join(SPEC_SOURCES)}, got {self.specs!r}")
        if self.imitation_mode not in ("teacher", "free"):
            raise ValueError(f"imitation_mode must be one of teacher, free, got {self.imitation_mode!r}")
        if not (isinstance(self.wta_epsilon, (int, float)) and 0 <= self.wta_epsilon < 1):
            raise ValueError(f"wta_epsilon must be in [0, 1), got {self.wta_epsilon!r}")
        if not (isinstance(self.train_disturbance, (int, float)) and 0 <= self.train_disturbance < math.inf):
            raise ValueError(f"train_disturbance must be a finite scale >= 0, got {self.train_disturbance!r}")
        if not (self.imitation_weight >= 0 and (self.rho_cap is None or self.rho_cap > 0)):
            raise ValueError("imitation_weight must be non-negative and rho_cap positive")
        if not (self.lr > 0 and self.beta_start > 0 and self.beta_end > 0 and self.clip >= 0):
            raise ValueError("lr and beta must be positive and clip non-negative")
        for name in ("lr", "lr_final", "clip", "beta_start", "beta_end", "imitation_lr", "imitation_weight", "rho_cap"):
            value = getattr(self, name)
            if value is not None and not math.isfinite(value):  # inf would train to NaN weights
                raise ValueError(f"{name} must be finite, got {value}")


def reads_demonstrations(objective: str, imitation_iterations: int, imitation_weight: float) -> bool:
    """Whether a run reads its demonstrations: an oracle-objective run that imitates (an imitation
    phase, or the imitation loss kept in the robustness phase)."""
    return objective == "oracle" and (imitation_iterations > 0 or imitation_weight > 0)


_IMITATION_FIELDS = ("demonstrations", "imitation_iterations", "imitation_batch", "imitation_lr",
                     "imitation_mode", "imitation_weight")


def same_training(a: TrainConfig | None, b: TrainConfig) -> bool:
    """Whether a checkpoint trained with ``a`` resumes under ``b``: equal in every field that
    affects the paper objective's training (imitation settings count only for the oracle's)."""
    if a is None:
        return False
    if a.objective == b.objective == "paper":
        blank = {f: getattr(TrainConfig, f) for f in _IMITATION_FIELDS}
        a, b = dataclasses.replace(a, **blank), dataclasses.replace(b, **blank)
    how = {"compile": False, "prefetch": False}  # how, not what: a run may resume with or without them
    a, b = dataclasses.replace(a, **how, **_resolved(a)), dataclasses.replace(b, **how, **_resolved(b))
    return a == b


#: fields that name files: the same file under two spellings is the same setting
_PATH_FIELDS = ("eval_set", "demonstrations", "train_pool", "init_from")


def _resolved(cfg: TrainConfig) -> dict[str, str]:
    """The path fields made absolute (a run recorded data/dev.parquet; study train now passes the
    repository's absolute path: from the repository's root, the same file)."""
    return {f: str(Path(getattr(cfg, f)).resolve()) for f in _PATH_FIELDS if getattr(cfg, f) is not None}


def train_config_from_json(text: str) -> TrainConfig | None:
    """The TrainConfig a checkpoint was trained with (fields added since get their defaults)."""
    if not text:
        return None
    try:
        d = json.loads(text)
    except json.JSONDecodeError:
        d = None
    if not isinstance(d, dict):
        raise ValueError("checkpoint training config is not a JSON object")
    unknown = sorted(set(d) - {f.name for f in dataclasses.fields(TrainConfig)})
    if unknown:
        raise ValueError(f"checkpoint training config has unknown fields {unknown}")
    return TrainConfig(**d)


def beta_at(cfg: TrainConfig, it: int) -> float:
    """The smooth-robustness temperature at robustness iteration ``it`` (linear, start to end)."""
    if cfg.iterations <= 1:
        return cfg.beta_end
    return cfg.beta_start + (cfg.beta_end - cfg.beta_start) * it / (cfg.iterations - 1)


def lr_at(cfg: TrainConfig, it: int) -> float:
    """The robustness phase's learning rate at iteration ``it`` (cosine to ``lr_final`` when set)."""
    if cfg.lr_final is None or cfg.iterations <= 1:
        return cfg.lr
    return cfg.lr_final + 0.5 * (cfg.lr - cfg.lr_final) * (1 + math.cos(math.pi * it / (cfg.iterations - 1)))
