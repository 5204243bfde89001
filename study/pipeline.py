"""``study run``: check the certified sets, run the stages, write the report.

The stages (:mod:`study.stages`: train, evaluate, refine, runtime, extras) write their
artifacts under the output directory and a ``STAGE.done.json`` holding their key, the hash
of the config fields they declare and of the keys of the stages they follow; a stage whose
marker matches is skipped (``--force`` redoes everything; see :mod:`study.registry`).
Before them the certified sets are checked against their manifests (hashes), or generated
with the oracle when missing; after them ``report.md`` is written with pandas tables (CSV
beside it) and PNG figures (:mod:`study.report`).
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

import pandas as pd

from control.files import problem_to_dict
from control.problem import ControlProblem
from infra.lock import output_lock
from infra.provenance import atomic_write, git_revision, stdout_to_stderr, write_json
from study import stages  # noqa: F401 (importing it registers the stages)
from study.presets import StudyConfig, preset_config
from study.registry import Context, digest, run_stages
from study.training import training_runs


def run_study(preset: str = "quick", out: str | Path | None = None, seed: int = 0, json_output: bool = False,
              force: bool = False, seeds: int | None = None, executor: str = "local",
              address: str | None = None, problem: ControlProblem | None = None,
              problem_name: str | None = None, refine_starts: int | None = None) -> dict[str, Any]:
    """Run (or resume) every stage; returns a summary (printed as JSON with ``--json``).

    ``executor``: local (process pools) or ray (``address``: a running cluster; default a
    private instance), for dataset generation, the training sweep and refinement. Results do
    not depend on it, so it is not part of any stage's key. ``problem``: the synthesis problem
    (default the paper's); any other gets its own certified sets under ``OUT/data/`` and its own
    output directory by default (``results/PRESET_NAME``, ``problem_name`` its file's stem).
    ``refine_starts``: the refine stage's starts (default the preset's, 1).
    """
    cfg = preset_config(preset, seed, seeds, refine_starts)
    problem = problem if problem is not None else ControlProblem()
    if problem != ControlProblem():  # its own sets, only as large as the evaluation reads
        if out is None:
            out = Path("results") / f"{preset}_{problem_name or 'problem'}"
        data = Path(out) / "data"
        demos = min(cfg.demo_per_group, cfg.eval_per_group or cfg.demo_per_group)
        cfg = dataclasses.replace(cfg, test_main=str(data / "test_main"), test_extra=str(data / "test_extra"),
                                  demonstrations=str(data / f"train_demos_{demos}"), demo_per_group=demos)
    from study.executor import make_executor

    # the local default keeps the stages' own process pools; make_executor checks the choice
    out_dir = Path(out) if out is not None else Path("results") / preset
    with output_lock(out_dir):  # one study process per output directory (infra.lock)
        ray_pool = None if executor == "local" and not address else make_executor(executor, cfg.parallel, address)
        try:
            return _run(cfg, preset, out_dir, json_output, force, ray_pool, problem)
        finally:
            if ray_pool is not None:
                ray_pool.shutdown()


def _pool_args(pool: Any) -> dict[str, Any]:
    """generate()'s executor arguments: a Ray pool's width, or the default local pool."""
    if pool is None:
        return {}
    from study.executor import executor_width

    return {"executor": pool, "workers": executor_width(pool, 1)}


def _subset(path: str, per_group: int | None, out: Path) -> str:
    """A per-group head of a certified set (for quick runs), written beside the results."""
    df = pd.read_parquet(path + ".parquet")
    if per_group is not None:
        df = df.groupby("group", sort=False).head(per_group)
    target = out / f"{Path(path).name}_eval.parquet"
    atomic_write(target, lambda p: df.to_parquet(p, index=False))
    return str(target)


def _datasets(ctx: Context) -> tuple[str, dict[str, str]]:
    """Check (or generate) the test sets and the demonstrations: the key of their files, and the
    evaluation sets (the test sets' heads of ``eval_per_group`` per group)."""
    from oracle.dataset import DatasetConfig, generate, load_manifest

    cfg, progress, problem = ctx.cfg, not ctx.quiet, ctx.problem
    paper = problem == ControlProblem()
    size = {} if paper else {"per_group": cfg.eval_per_group or DatasetConfig.per_group}
    manifests = {}
    for name, path, groups in (("main", cfg.test_main, "main"), ("extra", cfg.test_extra, "extra")):
        try:
            if not paper:  # generate() returns a finished set of this problem as it is, else makes it
                raise ValueError("another problem")
            manifests[name] = load_manifest(path)
        except ValueError:
            ctx.log(f"  dataset {path}: missing or changed, generating it with the oracle")
            manifests[name] = generate(DatasetConfig(groups=groups, **size), path, progress=progress,
                                       problem=problem, **_pool_args(ctx.pool))
    if any(r["objective"] == "oracle" for r in ctx.runs):
        try:
            if not paper:
                raise ValueError("another problem")
            load_manifest(cfg.demonstrations)
        except ValueError:
            generate(DatasetConfig(groups="main", per_group=cfg.demo_per_group, seed=1), cfg.demonstrations,
                     progress=progress, problem=problem, **_pool_args(ctx.pool))
    sets = {"main": _subset(cfg.test_main, cfg.eval_per_group, ctx.out),
            "extra": _subset(cfg.test_extra, cfg.eval_per_group, ctx.out)}
    files = {k: m["files"] for k, m in manifests.items()}
    return digest(files if paper else {"files": files, "problem": problem_to_dict(problem)}), sets


def _run(cfg: StudyConfig, preset: str, out: str | Path | None, json_output: bool, force: bool,
         ray_pool: Any, problem: ControlProblem) -> dict[str, Any]:
    out_dir = Path(out) if out is not None else Path("results") / preset
    out_dir.mkdir(parents=True, exist_ok=True)
    for tmp in out_dir.glob(".*.tmp"):  # half-written by a killed run (see infra.provenance.atomic_write)
        tmp.unlink(missing_ok=True)
    started = time.perf_counter()
    runs = [{**r, "run_dir": str(out_dir / "runs" / r["name"])} for r in training_runs(cfg)]
    ctx = Context(cfg, out_dir, runs=runs, pool=ray_pool, quiet=json_output, force=force)
    ctx.problem = problem
    ctx.log(f"study run: preset {preset}, writing {out_dir}/")
    blob = {"config": dataclasses.asdict(cfg), "revision": git_revision()}
    if problem != ControlProblem():  # the paper's run writes config.json as it always has
        blob["problem"] = problem_to_dict(problem)
    write_json(out_dir / "config.json", blob)
    with stdout_to_stderr():  # the oracle's solver banners (its worker processes inherit fd 1)
        ctx.data_key, ctx.sets = _datasets(ctx)
    ran, skipped = run_stages(ctx)
    return _report(ctx, started, ran, skipped, json_output)


def _report(ctx: Context, started: float, ran: list[str], skipped: list[str], json_output: bool) -> dict[str, Any]:
    """Tables, figures and report.md from the stages' files; the run's summary."""
    from study.report import attention_figure, figures, write_report
    from study.tables import NO_NETWORK, refined_tables

    tables = {**ctx.tables, **refined_tables(ctx.refined)}
    figs = figures(ctx.out, ctx.runs, ctx.evals, ctx.best_run) + attention_figure(ctx.out, ctx.runs, ctx.sets["main"])
    extras = {"warm_start": _summarize_warm_start(ctx.out), "adaptation": pd.read_csv(ctx.out / "adaptation.csv"),
              "closed_loop": pd.read_csv(ctx.out / "closed_loop.csv")}
    figs.append("closed_loop.png")
    seconds = time.perf_counter() - started
    runtime = pd.read_csv(ctx.out / "runtime.csv")
    write_report(ctx.out, ctx.cfg, tables, runtime, ctx.markers.info("runtime").get("machine", "?"), figs,
                 seconds, extras)
    summary = {"out": str(ctx.out), "runs": len(ctx.runs), "skipped": skipped, "ran": ran, "best": ctx.best_run,
               "best_success": float(ctx.best.success), "seconds": round(seconds, 1)}
    tr = tables["refined"][tables["refined"].model != NO_NETWORK].sort_values("success", ascending=False)
    if len(tr):
        summary.update(best_refined=f"{tr.iloc[0].model}_{tr.iloc[0].objective}",
                       best_refined_success=float(tr.iloc[0].success))
    ctx.log(f"  report: {ctx.out / 'report.md'} ({seconds:.0f} s)")
    if json_output:
        from study.io import json_line

        print(json_line(summary))
    return summary


def _summarize_warm_start(out: Path) -> pd.DataFrame:
    from study.extras import summarize_warm_start

    return summarize_warm_start(pd.read_csv(out / "warm_start_runs.csv"))
