"""The ``study`` commands: one ``cmd_*`` function per command (study/cli.py parses their arguments
and runs them). Bad input raises UsageError (exit 2, one line)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, Sequence

import stl
from infra.provenance import stdout_to_stderr
from specs.spec import Spec
from study import io
from study.options import UsageError


def emit(args: argparse.Namespace, payload: dict[str, Any], text: str) -> None:
    if args.json:  # one rule for every command: NaN and +-inf become null
        print(io.json_line(payload))
    else:
        print(text)


def regions_arg(args: argparse.Namespace) -> dict[str, Any]:
    return io.read_regions(args.regions) if args.regions else {}


def problem_arg(args: argparse.Namespace) -> Any:
    """--problem FILE as a ControlProblem, or None when not given (the paper's, or the checkpoint's)."""
    return io.read_problem(args.problem) if getattr(args, "problem", None) is not None else None


def labels(names: Sequence[str]) -> str:
    return "[" + ", ".join(names) + "]"


# ------------------------------------------------------------- commands ----


def cmd_check(args: argparse.Namespace) -> int:
    phi = stl.parse(args.formula)
    regions = regions_arg(args)
    states = io.read_trajectory(args.trajectory)
    rho = stl.robustness(phi, states, regions)
    verdict = "satisfied" if rho > 0 else "violated"
    emit(args, {"robustness": rho}, f"robustness: {rho + 0.0:.6g} ({verdict})")  # + 0.0: -0 prints as 0
    return 0


#: study solve says it is building above this horizon (control.files.MAX_T caps it)
LONG_BUILD_T = 100


def cmd_solve(args: argparse.Namespace) -> int:
    from control.problem import ControlProblem

    problem = problem_arg(args) or ControlProblem()
    phi = stl.parse(args.formula)
    regions = regions_arg(args)
    if problem.T > LONG_BUILD_T:  # the build is silent and grows with T squared: say so first
        print(f"study solve: building the oracle's programs for T = {problem.T} (their size grows with T "
              f"squared; seconds at T = 100, minutes at T = 300)...", file=sys.stderr, flush=True)
    with stdout_to_stderr():
        from oracle.certify import certify
        from oracle.relaxation import RelaxationConfig

        try:
            relaxation = RelaxationConfig(time_limit_s=args.milp_time_limit)
        except ValueError as e:
            raise UsageError(f"study solve: --milp-time-limit: {e}") from None
        result = certify(Spec(phi, regions), problem, best=args.best, relaxation=relaxation)
    payload = result.to_json()
    rho = payload["robustness"]
    lines = [f"status: {payload['status']}",
             f"robustness: {rho:.6g}" if rho is not None else "robustness: none",
             f"upper bound ({result.bound_from or 'relaxation'}): {result.upper_bound:.6g}"
             if result.upper_bound is not None else "upper bound: none",
             f"solve time: {result.solve_time_s:.3f} s"]
    if result.reason:
        lines.append(f"reason: {result.reason}")
    if result.controls is not None:
        lines.append(f"controls {labels(problem.system.control_labels)}: " + json.dumps(payload["controls"]))
    emit(args, payload, "\n".join(lines))
    return 0


DATASET_SETS = {
    # name: (groups, certified per group, default output)
    "main": ("main", 200, "data/test_main"),
    "extra": ("extra", 200, "data/test_extra"),
    "dev": ("all", 5, "data/dev"),
    "telograf": ("telograf", 200, "data/telograf"),  # with --problem benchmarks/problems/telograf_*.json
}


def cmd_dataset(args: argparse.Namespace) -> int:
    from control.problem import ControlProblem

    groups, per_group, default_out = DATASET_SETS[args.set]
    if args.per_group is not None:
        per_group = args.per_group
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"study dataset: --workers must be >= 1, got {args.workers}")
    problem = problem_arg(args) or ControlProblem()
    out = args.out or io.problem_data_path(args.problem, default_out)
    with stdout_to_stderr():
        from oracle.dataset import DatasetConfig, generate

        cfg = DatasetConfig(groups=groups, per_group=per_group, seed=args.seed)
        if args.executor == "local" and not args.address:
            manifest = generate(cfg, out, workers=args.workers, progress=not args.json, problem=problem)
        else:
            from study.executor import executor_width, make_executor

            with make_executor(args.executor, args.workers, args.address) as ex:
                manifest = generate(cfg, out, workers=executor_width(ex, args.workers or 1),
                                    progress=not args.json, executor=ex, problem=problem)
    counts = manifest["counts"]
    rates = {g: v["feasibility_rate"] for g, v in manifest["groups"].items()}
    text = (f"{manifest['name']}: {counts['certified']} certified of {counts['attempts']} attempts "
            f"in {counts['groups']} groups; {'complete' if manifest['complete'] else 'INCOMPLETE'}; "
            f"{manifest['generation']['wall_time_s']:.1f} s on {manifest['generation']['workers']} worker(s)")
    emit(args, {"manifest": manifest, "feasibility_rates": rates}, text)
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    from study.pipeline import run_study

    if args.seeds is not None and args.seeds < 1:
        raise UsageError(f"study run: --seeds must be >= 1, got {args.seeds}")
    run_study(preset=args.preset, out=args.out, seed=args.seed, json_output=args.json, force=args.force,
              seeds=args.seeds, executor=args.executor, address=args.address, problem=problem_arg(args),
              problem_name=Path(args.problem).stem if args.problem else None, refine_starts=args.refine_starts)
    return 0


def cmd_plot_learning_curves(args: argparse.Namespace) -> int:
    from study.plots import figure_format, plot_learning_curves, read_training_logs

    figure_format(args.out)
    logs = read_training_logs(args.log)
    plot_learning_curves(logs, args.out, args.title)
    emit(args, {"out": args.out, "curves": len(logs)}, f"wrote {args.out} ({len(logs)} curves)")
    return 0


def cmd_ablation(args: argparse.Namespace) -> int:
    """study ablation STEP: the reproduction ablation's steps, in study/ablation.py."""
    from study import ablation

    return ablation.run(args)
