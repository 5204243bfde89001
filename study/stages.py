"""The stages of ``study run``, in the order they run (see :mod:`study.registry`).

1. ``train``    - the paper's six models with the paper objective, plus the oracle-guided
   variant of ``tree_attn``, for each seed; ``parallel`` trainings at once, one thread each;
2. ``evaluate`` - exact robustness of every run's rollouts on the T1-T4 and T'1-T'3 sets;
3. ``refine``   - every run's controls refined by a few batched gradient steps
   (:mod:`neural.refine`), and the same refinement from zero controls (no network);
4. ``runtime``  - the oracle's time per spec against the network's, with and without refinement;
5. ``extras``   - the neural warm start of the NLP, adaptation against training from
   scratch (:mod:`study.extras`);
6. ``closed_loop`` - the best model's feedback and per-step re-selection against the oracle's
   replayed plan and its MPC, on the same disturbance draws, at disturbance levels where the
   replayed plan loses 0.1, 0.3 and 0.5 (:mod:`study.closed_loop`).

A new stage is one more function here: decorate it with :func:`study.registry.stage`,
naming the config fields it reads and the stages it follows.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from infra.provenance import atomic_write, stdout_to_stderr
from study.progress import RunTarget, TrainingProgress
from study.registry import DATASET, StageContext, stage
from study.tables import NO_NETWORK
from study.training import run_iterations, train_one


# ----------------------------------------------------------------- train ----


@stage("train", after=(DATASET,),
       fields=("seed", "seeds", "models", "oracle_guided", "iterations", "imitation_iterations", "eval_every",
               "oracle_iterations", "oracle_lr", "oracle_lr_final", "demonstrations", "demo_per_group",
               "test_main", "eval_per_group", "multi_hypothesis", "hypotheses", "multi_iterations",
               "multi_eval_every", "multi_schedule", "multi_schedule_scale"))
def train_all(ctx: StageContext) -> dict[str, Any]:
    """Every training run; each writes its checkpoint and log under ``runs/NAME``."""
    ctx.log(f"  training {len(ctx.runs)} runs, {ctx.parallel} at once")
    targets = [RunTarget(Path(r["run_dir"]), run_iterations(r, ctx.cfg, ctx.sets["main"])) for r in ctx.runs]
    tasks = [(r, ctx.cfg, r["run_dir"], ctx.sets["main"], ctx.problem) for r in ctx.runs]
    if ctx.quiet:
        results = ctx.map(train_one, tasks)
    else:
        with TrainingProgress(targets):
            results = ctx.map(train_one, tasks)
    for res in results:
        ctx.log(f"    {res['name']}: {res['wall_s']:.0f} s")
    return {"runs": [r["name"] for r in ctx.runs]}


# -------------------------------------------------------------- evaluate ----


@stage("evaluate", fields=("test_main", "test_extra", "eval_per_group"), after=("train",),
       outputs=("evaluations.parquet",))
def evaluate_all(ctx: StageContext) -> dict[str, Any]:
    """``evaluations.parquet``: one row per run x spec of both sets, with the oracle's robustness."""
    from neural.checkpoint import load_checkpoint
    from neural.data import load_specs
    from neural.evaluation import evaluate

    frames = []
    for set_name, path in ctx.sets.items():
        specs = load_specs(path)
        for r in ctx.runs:
            model, _ = load_checkpoint(Path(r["run_dir"]) / "checkpoint.pt")
            frame = evaluate(model, specs, with_states=True)
            frames.append(frame.assign(  # the set's own robustness column is the oracle's
                set=set_name, run=r["name"], model=r["model"], objective=r["objective"], seed=r["seed"],
                oracle_robustness=specs.frame["robustness"].to_numpy()))
    evals = pd.concat(frames, ignore_index=True)
    evals = evals.drop(columns=[c for c in ("controls", "states") if c in evals])
    atomic_write(ctx.out / "evaluations.parquet", lambda p: evals.to_parquet(p, index=False))
    return {"rows": int(len(evals))}


# ---------------------------------------------------------------- refine ----


def refine_one(args: tuple) -> dict[str, Any]:
    """Refine one run's controls (or zero controls when ``ckpt`` is None) on one set (an executor task):
    ``(ckpt, set, cfg[, problem])``, the problem that of the zero-controls baseline (default the paper's)."""
    ckpt, path, cfg = args[:3]
    import torch

    from neural.checkpoint import load_checkpoint
    from neural.data import load_specs
    from neural.refine import refine, refine_controls
    from study.presets import refine_config

    torch.set_num_threads(1)
    specs = load_specs(path)
    rcfg = refine_config(cfg, starts=ckpt is not None)
    if ckpt is None:
        from control.problem import ControlProblem

        problem = args[3] if len(args) > 3 else ControlProblem()
        zeros = np.zeros((len(specs), problem.T, problem.system.control_dim))
        res = refine_controls(problem, specs.specs, zeros, rcfg)
    else:
        model, _ = load_checkpoint(ckpt)
        res = refine(model, specs.specs, rcfg)
    return {"robustness": res.robustness, "initial": res.initial_robustness, "seconds": res.seconds,
            "curve": [{"step": k, "success": float((r > 0).mean()), "mean_robustness": float(r.mean())}
                      for k, r in zip(res.trace_steps, res.trace)]}


def _refine_jobs(ctx: StageContext) -> list[tuple[pd.DataFrame, tuple[str | None, str, Any]]]:
    """Per set: each run's evaluation rows and task, then the zero-controls baseline's."""
    evals = ctx.evals
    keep = [c for c in ("set", "run", "model", "objective", "seed", "type", "template", "group", "formula",
                        "oracle_robustness", "upper_bound") if c in evals]
    jobs = []
    for set_name, spec_path in ctx.sets.items():
        for r in ctx.runs:
            rows = evals[(evals.set == set_name) & (evals.run == r["name"])]
            jobs.append((rows[keep], (str(Path(r["run_dir"]) / "checkpoint.pt"), spec_path, ctx.cfg)))
        rows = evals[(evals.set == set_name) & (evals.run == ctx.runs[0]["name"])][keep]
        rows = rows.assign(run="zero_controls", model=NO_NETWORK, objective="none", seed=0)
        jobs.append((rows, (None, spec_path, ctx.cfg, ctx.problem)))
    return jobs


@stage("refine", fields=("refine_steps", "refine_lr", "refine_starts"), after=("evaluate",),
       outputs=("refined.parquet", "refine_curves.csv"))
def refine_all(ctx: StageContext) -> dict[str, Any]:
    """``refined.parquet`` (per run, set and spec: robustness before and after) and ``refine_curves.csv``."""
    jobs = _refine_jobs(ctx)
    starts = f" from {ctx.cfg.refine_starts} starts" if ctx.cfg.refine_starts > 1 else ""
    ctx.log(f"  refining {len(jobs)} (run, set) pairs, {ctx.cfg.refine_steps} steps each{starts}")
    results = ctx.map(refine_one, [task for _, task in jobs])
    frames = []
    for (rows, _), res in zip(jobs, results):
        if len(rows) != len(res["robustness"]):  # evaluations.parquet and the set disagree
            raise ValueError(f"refinement of {rows.run.iloc[0]}: {len(res['robustness'])} specs, "
                             f"{len(rows)} evaluation rows; rerun with --force")
        frames.append(rows.assign(proposal_robustness=res["initial"], robustness=res["robustness"],
                                  success=res["robustness"] > 0, seconds_per_spec=res["seconds"] / len(rows)))
    refined = pd.concat(frames, ignore_index=True)
    curves = pd.DataFrame([{"set": rows.set.iloc[0], "run": rows.run.iloc[0], "model": rows.model.iloc[0],
                            "objective": rows.objective.iloc[0], "seed": rows.seed.iloc[0], **point}
                           for (rows, _), res in zip(jobs, results) for point in res["curve"]])
    atomic_write(ctx.out / "refine_curves.csv", lambda p: curves.to_csv(p, index=False))
    atomic_write(ctx.out / "refined.parquet", lambda p: refined.to_parquet(p, index=False))
    return {"rows": int(len(refined))}


# --------------------------------------------------------------- runtime ----


@stage("runtime", fields=("refine_steps", "refine_lr", "refine_starts"), after=("evaluate", "refine"), outputs=("runtime.csv",),
       listed=False)  # a measurement of this machine, not a result: the run summary does not list it
def time_runtime(ctx: StageContext) -> dict[str, Any]:
    """``runtime.csv``: the oracle against the best model, alone and with refinement."""
    from study.runtime import machine, measure_runtime

    first = min(r["seed"] for r in ctx.runs)
    compare = {r["name"]: str(Path(r["run_dir"]) / "checkpoint.pt") for r in ctx.runs
               if r["objective"] == "oracle" and r["seed"] == first and r["name"] != ctx.best_run}
    table = measure_runtime(ctx.cfg, ctx.best_ckpt, ctx.sets["main"], ctx.refined, compare)
    atomic_write(ctx.out / "runtime.csv", lambda p: table.to_csv(p, index=False))
    return {"machine": machine()}


# ---------------------------------------------------------------- extras ----


@stage("extras", fields=("warm_start_specs", "adaptation_specs", "adaptation_steps"), after=("evaluate",),
       outputs=("warm_start_runs.csv", "adaptation.csv"))
def compare_extras(ctx: StageContext) -> dict[str, Any]:
    """The best model's controls as the NLP's warm start, and adaptation against training from scratch."""
    from neural.checkpoint import load_checkpoint
    from neural.data import load_specs
    from study.extras import adaptation, warm_start

    specs = load_specs(ctx.sets["main"])
    model, _ = load_checkpoint(ctx.best_ckpt)
    # spread the warm-start specs over the groups
    order = specs.frame.reset_index().groupby("group", sort=False).cumcount().sort_values(kind="stable").index
    with stdout_to_stderr():
        ws = warm_start(model, specs.take(order), ctx.cfg.warm_start_specs)
    atomic_write(ctx.out / "warm_start_runs.csv", lambda p: ws.to_csv(p, index=False))
    mine = ctx.evals[(ctx.evals.run == ctx.best_run) & (ctx.evals.set == "main")].reset_index(drop=True)
    ad = adaptation(ctx.best_ckpt, load_checkpoint, specs, ~mine.success.to_numpy(), ctx.cfg.adaptation_specs,
                    c=0.05, max_steps=ctx.cfg.adaptation_steps)
    atomic_write(ctx.out / "adaptation.csv", lambda p: ad.to_csv(p, index=False))
    return {}


# ----------------------------------------------------------- closed loop ----


@stage("closed_loop", fields=("closed_loop_pairs", "closed_loop_episodes", "closed_loop_drops", "seed"),
       after=("evaluate",),
       outputs=("closed_loop.csv", "closed_loop.png"))
def compare_closed_loop(ctx: StageContext) -> dict[str, Any]:
    """``closed_loop.csv`` (per disturbance scale and controller) and its figure."""
    from neural.checkpoint import load_checkpoint
    from neural.data import load_specs
    from study.closed_loop import ClosedLoopConfig, closed_loop_table, plans_of
    from study.plots import plot_closed_loop

    specs = load_specs(ctx.sets["main"], state_dim=ctx.problem.system.state_dim)
    order = specs.frame.reset_index().groupby("group", sort=False).cumcount().sort_values(kind="stable").index
    specs = specs.take(order[:ctx.cfg.closed_loop_pairs])
    model, _ = load_checkpoint(ctx.best_ckpt)
    cfg = ClosedLoopConfig(episodes=ctx.cfg.closed_loop_episodes, seed=ctx.cfg.seed)
    ctx.log(f"  closed loop: {ctx.best_run} on {len(specs)} pairs x {cfg.episodes} episodes")
    with stdout_to_stderr():
        table = closed_loop_table(model, specs, ctx.problem, cfg, ctx.cfg.closed_loop_drops,
                                  x0=specs.x0, plans=plans_of(specs.frame),
                                  mapper=ctx.map, progress=ctx.log)
    table.insert(0, "model", ctx.best_run)
    atomic_write(ctx.out / "closed_loop.csv", lambda p: table.to_csv(p, index=False))
    plot_closed_loop(table, ctx.out / "closed_loop.png", f"{ctx.best_run}: success under disturbance")
    return {"scales": sorted(set(table.scale))}
