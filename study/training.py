"""The study's training runs: which runs a config asks for, and one run as an executor's task.

The paper's six models train with the paper objective and ``oracle_guided`` ones oracle-guided, each
for every seed; ``multi_hypothesis`` models train as multi-hypothesis controllers, by a schedule
(``multi_schedule``, :mod:`neural.schedule`) or as one oracle-guided run with ``hypotheses``.
"""

from __future__ import annotations

import dataclasses
from typing import Any

def training_runs(cfg: Any) -> list[dict[str, Any]]:
    """The sweep: every model with the paper objective and the oracle-guided ones, for each seed."""
    runs = []
    for seed in range(cfg.seed, cfg.seed + cfg.seeds):
        for m in cfg.models:
            runs.append({"name": f"{m}_paper_s{seed}", "model": m, "objective": "paper", "seed": seed})
        for m in cfg.oracle_guided:
            runs.append({"name": f"{m}_oracle_s{seed}", "model": m, "objective": "oracle", "seed": seed})
        for m in cfg.multi_hypothesis:
            if cfg.multi_schedule:
                name = cfg.multi_schedule
                runs.append({"name": f"{m}_{name}_oracle_s{seed}", "model": f"{m}_{name}", "base": m, "schedule": name,
                             "objective": "oracle", "seed": seed})
                continue
            k = cfg.hypotheses
            runs.append({"name": f"{m}_h{k}_oracle_s{seed}", "model": f"{m}_h{k}", "base": m, "hypotheses": k,
                         "objective": "oracle", "seed": seed})
    return runs


def train_one(args: tuple) -> dict[str, Any]:
    """One training run (a task for the executor): ``(run, cfg, run_dir, eval_set[, problem])`` -> its
    summary (without a problem: the paper's)."""
    run, cfg, run_dir, eval_set = args[:4]
    from control.problem import ControlProblem
    from neural.train import train

    problem = args[4] if len(args) > 4 else ControlProblem()
    if "schedule" in run:
        from neural.schedule import train_schedule

        model_cfg, base, schedule = _scheduled(run, cfg, eval_set, problem)
        summary = train_schedule(_for_problem(model_cfg, problem), base, schedule, run_dir,
                                 cfg.multi_schedule_scale, progress=False, problem=problem)
        return {**run, **{k: v for k, v in summary.items() if k != "phases"}}
    model_cfg, tcfg = _single(run, cfg, eval_set)
    summary = train(_for_problem(model_cfg, problem), tcfg, run_dir, progress=False, problem=problem)
    return {**run, **summary}


def run_iterations(run: dict[str, Any], cfg: Any, eval_set: str) -> int:
    """The iterations (imitation and robustness, every phase) that ``run`` trains in all."""
    from control.problem import ControlProblem
    from neural.schedule import check_schedule

    if "schedule" in run:
        _, base, schedule = _scheduled(run, cfg, eval_set, ControlProblem())
        configs = check_schedule(schedule, base, cfg.multi_schedule_scale)
    else:
        configs = [_single(run, cfg, eval_set)[1]]
    return sum(c.iterations + (c.imitation_iterations if c.objective == "oracle" else 0) for c in configs)


def _single(run: dict[str, Any], cfg: Any, eval_set: str) -> tuple[Any, Any]:
    """(ModelConfig, TrainConfig) of a run without a schedule."""
    from neural.model import PAPER_MODELS
    from neural.train_config import TrainConfig

    oracle = run["objective"] == "oracle"
    multi = "hypotheses" in run
    iterations = (cfg.multi_iterations if multi and cfg.multi_iterations else None) or (
        cfg.oracle_iterations if oracle else None) or cfg.iterations
    schedule = ({"iterations": iterations, "lr": cfg.oracle_lr, "lr_final": cfg.oracle_lr_final,
                 "demonstrations": cfg.demonstrations + ".parquet", "imitation_iterations": cfg.imitation_iterations}
                if oracle else {"iterations": iterations})
    every = (cfg.multi_eval_every if multi else None) or cfg.eval_every
    tcfg = TrainConfig(objective=run["objective"], seed=run["seed"], eval_every=every,
                       checkpoint_every=max(every, 50), eval_set=eval_set, **schedule)
    model_cfg = PAPER_MODELS[run.get("base", run["model"])]
    if multi:
        model_cfg = dataclasses.replace(model_cfg, hypotheses=run["hypotheses"])
    return model_cfg, tcfg


def _for_problem(model_cfg: Any, problem: Any) -> Any:
    """The encoding's scales follow the problem (the paper's: the defaults)."""
    from control.problem import ControlProblem

    if problem == ControlProblem():
        return model_cfg
    return dataclasses.replace(model_cfg, time_scale=float(problem.T),
                               space_scale=float(problem.workspace[1] - problem.workspace[0]))


def _scheduled(run: dict[str, Any], cfg: Any, eval_set: str, problem: Any) -> tuple[Any, Any, Any]:
    """(ModelConfig, base TrainConfig, Schedule) of a run by its schedule (``cfg.multi_schedule``). On
    another problem than the paper's, the study's demonstrations stand in for the schedule's files."""
    from control.problem import ControlProblem
    from neural.model import PAPER_MODELS
    from neural.schedule import load_schedule
    from neural.train_config import TrainConfig

    schedule = load_schedule(run["schedule"])
    if problem != ControlProblem():
        own = cfg.demonstrations + ".parquet"

        def swap(pairs: tuple[tuple[str, Any], ...]) -> tuple[tuple[str, Any], ...]:
            return tuple((k, own if k in ("demonstrations", "train_pool") else v) for k, v in pairs)

        schedule = dataclasses.replace(schedule, train=swap(schedule.train),
                                       phases=tuple(dataclasses.replace(p, settings=swap(p.settings))
                                                    for p in schedule.phases))
    every = cfg.multi_eval_every or cfg.eval_every
    demos = dict(schedule.train).get("demonstrations", cfg.demonstrations + ".parquet")
    base = TrainConfig(objective="oracle", seed=run["seed"], eval_every=every, checkpoint_every=max(every, 50),
                       eval_set=eval_set, demonstrations=demos)
    return dataclasses.replace(PAPER_MODELS[run["base"]], **dict(schedule.model)), base, schedule
