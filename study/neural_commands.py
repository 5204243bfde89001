"""The ``study`` commands that train and run controllers: ``train``, ``evaluate`` and ``control``
(study/cli.py parses their arguments and runs them). Bad input raises UsageError (exit 2, one line)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path
from typing import Any

import stl
from specs.spec import Spec
from study import io, options
from study.commands import emit, labels, problem_arg, regions_arg
from study.options import UsageError


def cmd_train(args: argparse.Namespace) -> int:
    from control.problem import ControlProblem
    from neural.model import model_config_for
    from neural.train import train
    from neural.train_config import TrainConfig, reads_demonstrations

    try:
        base = model_config_for(args.model)
    except ValueError as e:
        raise UsageError(f"study train: --model: {e}") from None
    problem = problem_arg(args) or ControlProblem()
    train_fields, model_fields = options.train_fields()
    train_kw, model_kw = options.given(args, train_fields), options.given(args, model_fields)
    schedule = _schedule(args, train_kw, model_kw)
    if schedule is not None:
        base = dataclasses.replace(base, **dict(schedule.model))
        train_kw.update(schedule.train)
    # the formula encoding's scales follow the problem unless given (the paper's: 16 and 5, the defaults)
    model_kw.setdefault("time_scale", float(problem.T))
    model_kw.setdefault("space_scale", float(problem.workspace[1] - problem.workspace[0]))
    reads = reads_demonstrations(*(train_kw.get(f, getattr(TrainConfig, f))
                                   for f in ("objective", "imitation_iterations", "imitation_weight")))
    generate = reads and train_kw.get("demonstrations") is None
    eval_given = "eval_set" in train_kw
    if not eval_given:  # the repository's held-out set, wherever the command runs
        train_kw["eval_set"] = str(io.repo_path(TrainConfig.eval_set))
    # everything is checked before anything is written (demonstrations, the run directory)
    try:
        cfg = TrainConfig(**{**train_kw, **({"demonstrations": "(generated)"} if generate else {})})
        model_cfg = dataclasses.replace(base, **model_kw)
    except ValueError as e:
        raise UsageError(f"study train: {e}") from None
    if cfg.iterations < 1 and not (cfg.objective == "oracle" and cfg.imitation_iterations > 0):
        raise UsageError(f"study train: --iterations must be >= 1 (0 only after an imitation phase: --objective "
                         f"oracle with --imitation-iterations >= 1), got {cfg.iterations}")
    from neural.train import held_out_specs

    held_out_specs(cfg.eval_set, problem)
    try:
        io.check_dataset_manifest(cfg.eval_set)
    except ValueError as e:
        raise ValueError(f"held-out set (eval_set): {e}") from None
    given_files = {"demonstrations": cfg.demonstrations if reads and not generate else None,
                   "train_pool": cfg.train_pool, "init_from": cfg.init_from}
    for name, path in given_files.items():
        if path is not None and not Path(path).exists():
            raise UsageError(f"study train: --{name.replace('_', '-')} {path} does not exist")
    if generate:
        folder = Path(io.problem_data_path(args.problem, "data/x")).parent
        cfg = dataclasses.replace(cfg, demonstrations=io.demonstrations(args.demo_per_type, args.workers, args.json,
                                                                        problem, folder))
    if problem != ControlProblem() and not eval_given:
        print(f"study train: note: the held-out set is {cfg.eval_set}, made for the paper's problem; pass "
              f"--eval-set with a set made for this one (study dataset --problem)", file=sys.stderr)
    if schedule is not None:
        from neural.schedule import check_schedule, train_schedule

        try:
            check_schedule(schedule, cfg, args.schedule_scale)
        except ValueError as e:
            raise UsageError(f"study train: --schedule: {e}") from None
        out = args.out or f"runs/{schedule.name}_s{cfg.seed}"
        summary = train_schedule(model_cfg, cfg, schedule, out, args.schedule_scale, progress=not args.json,
                                 problem=problem)
    else:
        out = args.out or f"runs/{args.model}_{cfg.objective}_s{cfg.seed}"
        summary = train(model_cfg, cfg, out, progress=not args.json, problem=problem)
    ev = summary.get("last_eval") or {}
    emit(args, summary, f"checkpoint: {summary['checkpoint']}  (iteration {summary['iteration']}, "
          f"{summary['wall_s']:.0f} s; held-out success {ev.get('success_rate', float('nan')):.3f}, "
          f"mean robustness {ev.get('mean_robustness', float('nan')):.3f})")
    return 0


def _schedule(args: argparse.Namespace, train_kw: dict[str, Any], model_kw: dict[str, Any]) -> Any:
    """--schedule's Schedule (None without it); an option that it sets, given too, is a usage error."""
    if args.schedule is None:
        if args.schedule_scale != 1:
            raise UsageError("study train: --schedule-scale needs --schedule")
        return None
    from neural.schedule import load_schedule

    try:
        schedule = load_schedule(args.schedule)
    except ValueError as e:
        raise UsageError(f"study train: --schedule: {e}") from None
    sets = {**dict(schedule.model), **dict(schedule.train), **{k: v for p in schedule.phases for k, v in p.settings}}
    how = {f: train_kw.pop(f) for f in ("compile", "prefetch") if f in train_kw}  # how, not what: the line wins
    schedule = dataclasses.replace(schedule, train=tuple(sorted({**dict(schedule.train), **how}.items())))
    both = sorted(set(sets) & (set(train_kw) | set(model_kw)))
    if both:
        flags = ", ".join("--" + f.replace("_", "-") for f in both)
        raise UsageError(f"study train: {flags}: set by schedule {schedule.name}; leave it out or edit a copy of "
                         f"the schedule file (--compile and --prefetch may be given)")
    return schedule


def cmd_evaluate(args: argparse.Namespace) -> int:
    from neural.checkpoint import load_checkpoint
    from neural.data import load_specs
    from neural.evaluation import evaluate, summarize

    if args.closed_loop:
        return _evaluate_closed_loop(args)
    rcfg = options.refine_config(args, "evaluate")
    model, _ = load_checkpoint(args.model, problem=problem_arg(args))
    model, k = options.checked_hypotheses(args, model, "evaluate")
    early = options.checked_early(args, "evaluate", model.cfg.hypotheses, k)
    io.check_dataset_problem(args.dataset, model.problem)
    io.check_dataset_manifest(args.dataset)
    specs = load_specs(args.dataset, state_dim=model.problem.system.state_dim)
    io.check_specs_fit(specs, model.problem, args.dataset)
    frame = evaluate(model, specs, refine=rcfg, hypotheses=k, early=early,
                     progress=not args.json and sys.stderr.isatty())  # a bar for the refinement's steps
    res = summarize(frame)
    lines = [f"success rate {res['success_rate']:.3f}, mean robustness {res['mean_robustness']:.3f}, n = {res['n']}"]
    if model.cfg.hypotheses > 1:
        res.update(hypotheses=k, samples=args.samples)
        if early is not None and early < k:
            res["early"] = early
        top = sorted(res["hypothesis_shares"].items(), key=lambda kv: -kv[1])
        lines[0] += " (hypothesis 0 alone)" if k == 1 else (
            f" (best of {k} hypotheses" + (f", {args.samples} of them sampled" if args.samples else "")
            + (f", all {k} only where the first {early} fail" if "early" in res else "") + "; chosen: "
            + ", ".join(f"#{h} {share:.0%}" for h, share in top[:8]) + (", ..." if len(top) > 8 else "") + ")")
    if rcfg is not None:
        res.update(refine_steps=rcfg.steps, network_success_rate=float(frame.network_success.mean()))
        lines[0] += f" (after {rcfg.steps} refinement steps; the network alone: {res['network_success_rate']:.3f})"
    lines += [f"  {k}: {v['success_rate']:.3f} ({v['n']})" for k, v in res["per_template"].items()]
    emit(args, res, "\n".join(lines))
    return 0


def _evaluate_closed_loop(args: argparse.Namespace) -> int:
    """study evaluate --closed-loop: the four controllers on the same disturbance draws."""
    import dataclasses as dc

    from neural.checkpoint import load_checkpoint
    from neural.data import load_specs
    from study.closed_loop import ClosedLoopConfig, evaluate_closed_loop, plans_of

    if args.episodes < 1 or not (math.isfinite(args.disturbance_scale) and args.disturbance_scale >= 0) or args.workers < 1:
        raise UsageError(f"study evaluate: --episodes and --workers must be >= 1 and --disturbance-scale a finite "
                         f"number >= 0, got {args.episodes}, {args.workers} and {args.disturbance_scale}")
    if args.refine:
        raise UsageError("study evaluate: --refine does not apply to --closed-loop")
    try:
        cfg = ClosedLoopConfig(episodes=args.episodes, scale=args.disturbance_scale, seed=args.closed_loop_seed,
                               controllers=tuple(c.strip() for c in args.controllers.split(",") if c.strip()),
                               keep=args.reselect_keep, hybrid_margin=args.hybrid_margin)
    except ValueError as e:
        raise UsageError(f"study evaluate: {e}") from None
    model, _ = load_checkpoint(args.model)
    plant = problem_arg(args) or model.problem
    nominal = dc.replace(plant, start=None, disturbance=None)
    if nominal != dc.replace(model.problem, start=None, disturbance=None):
        raise UsageError(f"study evaluate: --problem {args.problem} differs from the checkpoint's problem in more than "
                         f"its start and disturbance")
    model, k = options.checked_hypotheses(args, model, "evaluate")
    cfg = dc.replace(cfg, hypotheses=k)
    io.check_dataset_problem(args.dataset, model.problem)
    specs = load_specs(args.dataset, state_dim=plant.system.state_dim)
    if specs.x0 is not None and model.problem.start is None and not args.json:  # measured, not refused
        print(f"study evaluate: note: the controller trained from x0 = {list(model.problem.system.x0)} only; the "
              f"pairs start from their own x0", file=sys.stderr)
    plans = plans_of(specs.frame) if {"open_loop", "mpc"} & set(cfg.controllers) else None
    executor = None
    if (args.workers > 1 or args.executor != "local" or args.address) and "mpc" in cfg.controllers:
        from study.executor import make_executor

        executor = make_executor(args.executor, args.workers, args.address)
    try:
        out = evaluate_closed_loop(model, specs, plant, cfg, x0=specs.x0,
                                   plans=plans, mapper=None if executor is None else
                                   lambda fn, tasks: list(executor.map(fn, tasks)),
                                   progress=None if args.json else lambda m: print(m, file=sys.stderr))
    finally:
        if executor is not None:
            executor.shutdown()
    lines = [f"closed loop, {len(specs)} pairs x {cfg.episodes} episodes, disturbance scale {cfg.scale:g}:"]
    lines += [f"  {name:9s} success {v['success_rate']:.3f}, mean robustness {v['mean_robustness']:.3f}, "
              f"per step {v['step_ms_median']:.3g} ms median, {v['step_ms_p99']:.3g} ms p99" for name, v in out.items()]
    emit(args, out, "\n".join(lines))
    return 0


def cmd_control(args: argparse.Namespace) -> int:
    from neural.adapt import adapt
    from neural.checkpoint import load_checkpoint
    from neural.propose import propose

    if not math.isfinite(args.c) or args.max_steps < 0:
        raise UsageError(f"study control: --c must be finite and --max-steps >= 0, got {args.c} and {args.max_steps}")
    if args.plot:  # before any work: the suffix picks the format
        from study.plots import figure_format

        figure_format(args.plot)
    problem = problem_arg(args)
    phi = stl.parse(args.formula)
    regions = regions_arg(args)
    spec = Spec(phi, regions)
    model, _ = load_checkpoint(args.model, problem=problem)
    model.problem.check_horizon(phi)
    system = model.problem.system
    if stl.measures.max_state_index(phi) >= system.state_dim:
        raise ValueError(f"the formula reads state component {stl.measures.max_state_index(phi)}; the "
                         f"controller's {system.kind} has components 0..{system.state_dim - 1} only")
    model, k = options.checked_hypotheses(args, model, "control")
    rcfg = options.refine_config(args, "control")
    early = options.checked_early(args, "control", model.cfg.hypotheses, k)
    spec = dataclasses.replace(spec, x0=_start(args, model.problem))
    steps, refine_steps = 0, 0
    if args.adapt:
        steps, _ = adapt(model, spec, c=args.c, max_steps=args.max_steps)
    prop = propose(model, [spec], k, top=1 if rcfg is None else rcfg.starts, early=early)
    chosen = refined_from = int(prop.chosen[0])
    controls, states = prop.controls[0], prop.states[0]
    if rcfg is not None:
        from neural.refine import refine_proposal

        res = refine_proposal(model.problem, [spec], prop, rcfg)
        controls, states, refine_steps, refined_from = res.controls[0], res.states[0], res.steps, int(res.hypothesis[0])
    rho = float(stl.robustness(phi, states, regions))
    if args.plot:
        from study.plots import plot_trajectory

        plot_trajectory(states, regions, args.plot, title=f"{phi}  (rho = {rho:.3f})")
    within = model.problem.admits(states)
    payload = {"robustness": rho, "satisfied": rho > 0 and within, "controls": controls.tolist(),
               "states": states.tolist(), "adaptation_steps": steps, "refine_steps": refine_steps}
    if model.problem.has_state_bounds:
        payload["within_bounds"] = within
    if args.plot:
        payload["plot"] = str(args.plot)
    if model.cfg.hypotheses > 1:
        scores = [None if math.isnan(r) else r for r in prop.all_robustness[0].tolist()]  # None: not rolled out
        payload.update(hypothesis=chosen, hypotheses=k, hypothesis_robustness=scores,
                       **({} if rcfg is None else {"refined_hypothesis": refined_from}))
    emit(args, payload, f"robustness: {rho:.6g} ({'satisfied' if payload['satisfied'] else 'violated'})"
          + (f", hypothesis {chosen} of {k}" if model.cfg.hypotheses > 1 else "")
          + (f", after {steps} adaptation steps" if args.adapt else "")
          + (f", after {refine_steps} refinement steps" if rcfg is not None else "")
          + ("" if within else ", leaves the state bounds")
          + f"\ncontrols {labels(system.control_labels)}: " + json.dumps(controls.round(4).tolist())
          + f"\nstates {labels(_STATE_TEXT.get(system.kind, system.state_labels))}: "
          + json.dumps(states.round(4).tolist())
          + (f"\nplot: {args.plot}" if args.plot else ""))
    return 0


def _start(args: argparse.Namespace, problem: Any) -> list[float] | None:
    """study control's --x0 (a JSON list, one number per state component), checked against the
    controller's problem: within its state bounds; a controller trained without a start
    distribution only from its own x0 (the rule ``study evaluate`` applies to a set's x0 column)."""
    if getattr(args, "x0", None) is None:
        return None
    n = problem.system.state_dim
    try:
        x0 = json.loads(args.x0)
    except json.JSONDecodeError as e:
        raise UsageError(f"study control: --x0 must be a JSON list of {n} numbers: {e}") from None
    if not (isinstance(x0, list) and len(x0) == n
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in x0)):
        raise UsageError(f"study control: --x0 must be a JSON list of {n} finite numbers (one per state "
                         f"component), got {args.x0}")
    x0 = [float(v) for v in x0]
    lo, hi = problem.state_bounds()
    outside = [i for i in range(n) if not lo[i] <= x0[i] <= hi[i]]
    if outside:
        i = outside[0]
        raise UsageError(f"study control: --x0[{i}] = {x0[i]:g} lies outside the state bounds [{lo[i]:g}, {hi[i]:g}]")
    if problem.start is None and tuple(x0) != tuple(problem.system.x0):
        raise UsageError(f"study control: --x0: the controller's problem has no start distribution: it was trained "
                         f"from x0 = {list(problem.system.x0)} only")
    return x0


#: the unicycle's state labels as study control has always printed them
_STATE_TEXT = {"unicycle": ("qx", "qy", "theta")}
