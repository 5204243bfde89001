"""Runtime: the oracle's time per spec (from the set's generation) against neural inference and
refinement on this machine, one torch thread."""

from __future__ import annotations

import dataclasses
import platform
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pandas as pd

COLUMNS = ["what", "seconds_per_spec", "speedup_vs_oracle"]


def machine() -> str:
    """The label the report gives the machine the timings ran on."""
    return f"{platform.machine()} {platform.processor()}".strip() + ", 1 torch thread, 1 BLAS thread"


def _timed(fn: Callable[[], Any], n: int) -> float:
    """Seconds per call of ``fn`` over ``n`` calls, after one warm-up call."""
    fn()
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n


def measure_runtime(cfg: Any, ckpt: str, main_set: str, refined: pd.DataFrame | None = None,
                    compare: dict[str, str] | None = None) -> pd.DataFrame:
    """One row per way of answering a spec: seconds per spec and speed-up over the oracle, with
    one torch thread and numpy's BLAS on one thread (the fast path's products would take both cores).

    The network's time is one forward pass plus the exact check that picks its best hypothesis
    (:func:`neural.propose.propose`). ``cfg``: the refinement settings (``refine_steps``,
    ``refine_lr``); ``refined``: the refine stage's frame, whose batched time per spec the
    network + refinement row uses; ``compare``: more controllers (label -> checkpoint) timed
    the same way in the same process, e.g. single- against multi-hypothesis.
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        return _measure(cfg, ckpt, main_set, refined, compare)


def _measure(cfg: Any, ckpt: str, main_set: str, refined: pd.DataFrame | None,
             compare: dict[str, str] | None) -> pd.DataFrame:
    """:func:`measure_runtime`'s rows, under whatever thread limits the caller set."""
    import torch

    from neural.checkpoint import load_checkpoint
    from neural.data import load_specs

    df = pd.read_parquet(main_set)
    full = load_specs(main_set)
    specs = full.take(range(min(500, len(full))))
    torch.set_num_threads(1)
    oracle = float(df.solve_time_s.median())
    rows = [("oracle: certify + near-optimal robustness + relaxation bound (median, from dataset generation)",
             oracle, 1.0)]
    model = None
    for label, path in {"": ckpt, **(compare or {})}.items():
        m, _ = load_checkpoint(path)
        m.eval()
        one, many = _network_times(m, specs)
        name = f"neural{f' {label}' if label else ''} ({m.cfg.hypotheses} hypothes{'is' if m.cfg.hypotheses == 1 else 'es'})"
        rows += [(f"{name}: one spec (batch 1)", one, oracle / one),
                 (f"{name}: per spec at batch {len(specs)}", many, oracle / many)]
        if model is None:
            model, many_best = m, many
    if refined is not None:
        rows += _refine_rows(cfg, model, full, specs, refined, Path(ckpt).parent.name, many_best, oracle)
    return pd.DataFrame(rows, columns=COLUMNS)


def _network_times(model: Any, specs: Any) -> tuple[float, float]:
    """(seconds for one spec, seconds per spec in one batch) of propose: forward + exact check."""
    from neural.propose import propose

    batch = specs.specs  # each row from its own x0 where the set has them
    one = _timed(lambda: propose(model, batch[:1]), 30)
    many = _timed(lambda: propose(model, batch), 3) / len(batch)
    return one, many


def _refine_rows(cfg: Any, model: Any, full: Any, specs: Any, refined: pd.DataFrame, run: str, many: float,
                 oracle: float) -> list[tuple[str, float, float]]:
    """Network + refinement: batch 1 timed here, batched from the refine stage, and refinement until
    robustness >= 0.05 one spec at a time on specs spread over the groups."""
    from neural.refine import refine
    from study.presets import refine_config

    rcfg = refine_config(cfg)
    n1 = min(5, len(specs))
    some, every = specs.specs, full.specs
    refine(model, some[:1], rcfg)  # warm up, as _timed() does
    t0 = time.perf_counter()
    for i in range(n1):
        refine(model, some[i:i + 1], rcfg)
    ref_one = (time.perf_counter() - t0) / n1
    spread = full.frame.groupby("group", sort=False).head(2).index if "group" in full.frame else range(len(full))
    until = dataclasses.replace(rcfg, until=0.05)
    t0 = time.perf_counter()
    fast = [refine(model, every[i:i + 1], until) for i in spread]
    fast_one = (time.perf_counter() - t0) / len(fast)
    reached = float(np.mean([f.robustness[0] >= 0.05 for f in fast]))
    median_steps = float(np.median([f.steps for f in fast]))
    mine = refined[(refined.run == run) & (refined.set == "main")]
    ref_many = float(mine.seconds_per_spec.iloc[0]) + many
    return [(f"neural + {cfg.refine_steps} refinement steps: one spec (batch 1)", ref_one, oracle / ref_one),
            (f"neural + {cfg.refine_steps} refinement steps: per spec at batch {min(len(mine), 1024)} "
             "(refine stage, two at once)", ref_many, oracle / ref_many),
            (f"neural + refinement until robustness >= 0.05 (at most {cfg.refine_steps} steps): one spec "
             f"(batch 1; {len(fast)} specs over the groups, {reached:.0%} reached, median {median_steps:g} steps)",
             fast_one, oracle / fast_one)]
