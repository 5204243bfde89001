"""The study's budgets: :class:`StudyConfig` and the named presets of ``study run --preset``."""

from __future__ import annotations

import dataclasses
from typing import Any
from dataclasses import dataclass


@dataclass(frozen=True)
class StudyConfig:
    """Budgets of one study run."""

    preset: str
    iterations: int
    """robustness iterations per training run"""
    imitation_iterations: int
    """imitation steps of the oracle-guided run"""
    eval_every: int
    """iterations between held-out evaluations during training (training curves)"""
    seeds: int = 1
    """training repetitions per model (mean and 95% interval reported)"""
    oracle_iterations: int | None = None
    """robustness iterations of the oracle-guided run, after imitation (None: ``iterations``)"""
    oracle_lr: float = 3e-4
    """its learning rate in the robustness phase ..."""
    oracle_lr_final: float | None = None
    """... cosine-decayed to this (None: constant)"""
    eval_per_group: int | None = None
    """evaluate on the first N specs of each group of the test sets (None: all)"""
    models: tuple[str, ...] = ("seq", "seq_attn", "gnn", "gnn_attn", "tree", "tree_attn")
    oracle_guided: tuple[str, ...] = ("tree_attn",)
    multi_hypothesis: tuple[str, ...] = ()
    """models also trained oracle-guided as multi-hypothesis controllers (our extension; reported
    as MODEL_hK beside the paper's single-hypothesis controllers, which stay as they are)"""
    hypotheses: int = 4
    """... with this many hypotheses (ModelConfig.hypotheses)"""
    multi_iterations: int | None = None
    """... robustness iterations after imitation (None: the oracle-guided runs')"""
    multi_eval_every: int | None = None
    """... iterations between their held-out evaluations (None: ``eval_every``)"""
    multi_schedule: str | None = None
    """... trained by this schedule instead (neural/schedules/NAME.json, which sets their hypotheses,
    decoder and phases; reported as MODEL_NAME); the paper's problem reads the schedule's own files,
    another problem the study's demonstrations"""
    multi_schedule_scale: int = 1
    """... with its iteration counts divided by this (rounded up)"""
    parallel: int = 2
    """trainings at once (one torch thread each)"""
    warm_start_specs: int = 40
    """test specifications for the neural-warm-start comparison"""
    adaptation_specs: int = 10
    """failed specifications for adaptation vs training from scratch"""
    adaptation_steps: int = 150
    """step limit of both (adaptation target c = 0.05)"""
    test_main: str = "data/test_main"
    test_extra: str = "data/test_extra"
    demonstrations: str = "data/train_demos_150"
    """oracle demonstrations (seed 1, apart from the test sets' seed 0), generated if missing ..."""
    demo_per_group: int = 150
    """... with this many certified specifications per type"""
    refine_steps: int = 50
    """test-time refinement: Adam steps on each spec's controls (neural.refine)"""
    refine_lr: float = 0.05
    """... and their learning rate"""
    refine_starts: int = 1
    """... from each spec's this many best proposals, side by side (RefineConfig.starts; a
    single-hypothesis controller has one)"""
    closed_loop_pairs: int = 40
    """closed loop (study.closed_loop): certified T1-T4 pairs, spread over the types"""
    closed_loop_episodes: int = 2
    """... disturbance draws per pair (the same for every controller)"""
    closed_loop_drops: tuple[float, ...] = (0.1, 0.3, 0.5)
    """... the disturbance levels: where the oracle's replayed plans lose about this much success"""
    seed: int = 0


PRESETS = {
    "tiny": StudyConfig("tiny", iterations=3, imitation_iterations=2, eval_every=3, eval_per_group=2,
                        models=("seq_attn", "tree"), multi_hypothesis=("tree",), multi_schedule="small",
                        multi_schedule_scale=100, parallel=1,
                        warm_start_specs=2, adaptation_specs=1, adaptation_steps=3, refine_steps=3,
                        closed_loop_pairs=3, closed_loop_episodes=1),
    "quick": StudyConfig("quick", iterations=600, imitation_iterations=200, eval_every=150, eval_per_group=50,
                         multi_hypothesis=("tree_attn",), multi_schedule="small"),
    # the oracle-guided budget comes from results/learning_curves (README there): 3000 imitation
    # steps on 150 demonstrations per type, then 8000 robustness steps with lr 1e-3 cosine to 1e-4;
    # the multi-hypothesis tree_attn is the project's best controller: the wide schedule (16
    # hypotheses, 64-unit decoder, seven phases; results/hypotheses/wide_scratch), evaluated every 500
    "paper": StudyConfig("paper", iterations=8000, imitation_iterations=3000, eval_every=250, seeds=3,
                         oracle_iterations=8000, oracle_lr=1e-3, oracle_lr_final=1e-4,
                         multi_hypothesis=("tree_attn",), multi_schedule="wide", multi_eval_every=500,
                         closed_loop_pairs=95, closed_loop_episodes=3),
}


def preset_config(preset: str, seed: int = 0, seeds: int | None = None, refine_starts: int | None = None) -> StudyConfig:
    """A preset with the run's base seed and, if given, its number of seeds and refinement starts."""
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose from {', '.join(PRESETS)}")
    cfg = dataclasses.replace(PRESETS[preset], seed=seed, **({"seeds": seeds} if seeds else {}),
                              **({"refine_starts": refine_starts} if refine_starts is not None else {}))
    if cfg.seeds < 1:
        raise ValueError(f"seeds must be >= 1, got {cfg.seeds}")
    refine_config(cfg)  # its checks: starts in 1..64
    return cfg


def refine_config(cfg: StudyConfig, starts: bool = True) -> Any:
    """The study's test-time refinement as a :class:`neural.refine.RefineConfig` (``starts=False``:
    from one start, as refining zero controls is)."""
    from neural.refine import RefineConfig

    return RefineConfig(steps=cfg.refine_steps, lr=cfg.refine_lr, starts=cfg.refine_starts if starts else 1)
