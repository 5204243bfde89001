"""The ``study`` command line. Bad input exits 2 with one line on stderr."""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
from typing import Any, Sequence

import stl
from study import io


class UsageError(Exception):
    """Bad command-line input (exit code 2)."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2, no usage dump
        raise UsageError(f"{self.prog}: {message}")


def _emit(args: argparse.Namespace, payload: dict[str, Any], text: str) -> None:
    if args.json:
        print(json.dumps(payload))
    else:
        print(text)


def _regions(args: argparse.Namespace) -> dict[str, Any]:
    return io.read_regions(args.regions) if args.regions else {}


@contextlib.contextmanager
def _chatter_to_stderr():
    """Send solver banners (C/C++ writes to fd 1) to stderr, keeping stdout for our output."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        os.dup2(2, 1)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


# ------------------------------------------------------------- commands ----


def cmd_check(args: argparse.Namespace) -> int:
    phi = stl.parse(args.formula)
    regions = _regions(args)
    states = io.read_trajectory(args.trajectory)
    rho = stl.robustness(phi, states, regions)
    verdict = "satisfied" if rho > 0 else "violated"
    _emit(args, {"robustness": rho}, f"robustness: {rho:.6g} ({verdict})")
    return 0


def cmd_solve(args: argparse.Namespace) -> int:
    phi = stl.parse(args.formula)
    regions = _regions(args)
    with _chatter_to_stderr():
        from oracle.certify import certify

        result = certify(phi, regions, best=args.best)
    payload = result.to_json()
    rho = payload["robustness"]
    lines = [f"status: {payload['status']}",
             f"robustness: {rho:.6g}" if rho is not None else "robustness: none",
             f"upper bound (relaxation): {result.upper_bound:.6g}" if result.upper_bound is not None else "upper bound: none",
             f"solve time: {result.solve_time_s:.3f} s"]
    if result.reason:
        lines.append(f"reason: {result.reason}")
    if result.controls is not None:
        lines.append("controls [v, omega]: " + json.dumps(payload["controls"]))
    _emit(args, payload, "\n".join(lines))
    return 0


DATASET_SETS = {
    # name: (groups, certified per group, default output)
    "main": ("main", 200, "data/test_main"),
    "extra": ("extra", 200, "data/test_extra"),
    "dev": ("all", 5, "data/dev"),
}


def cmd_dataset(args: argparse.Namespace) -> int:
    groups, per_group, default_out = DATASET_SETS[args.set]
    if args.per_group is not None:
        per_group = args.per_group
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"study dataset: --workers must be >= 1, got {args.workers}")
    with _chatter_to_stderr():
        from oracle.dataset import DatasetConfig, generate

        cfg = DatasetConfig(groups=groups, per_group=per_group, seed=args.seed)
        manifest = generate(cfg, args.out or default_out, workers=args.workers, progress=not args.json)
    counts = manifest["counts"]
    rates = {g: v["feasibility_rate"] for g, v in manifest["groups"].items()}
    text = (f"{manifest['name']}: {counts['certified']} certified of {counts['attempts']} attempts "
            f"in {counts['groups']} groups; {'complete' if manifest['complete'] else 'INCOMPLETE'}; "
            f"{manifest['generation']['wall_time_s']:.1f} s on {manifest['generation']['workers']} worker(s)")
    _emit(args, {"manifest": manifest, "feasibility_rates": rates}, text)
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    from study.pipeline import run_study

    run_study(preset=args.preset, out=args.out, seed=args.seed, json_output=args.json)
    return 0


# --------------------------------------------------------------- parser ----


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="study", description="Neural STL controllers measured against an optimization oracle.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("check", help="exact robustness of a trajectory", description="Exact robustness of a trajectory (CSV: one row per time step, columns = state components; header optional).")
    p.add_argument("formula", help="STL formula text, e.g. 'F[0,5] in(A) & G[3,8] in(B)'")
    p.add_argument("--trajectory", required=True, metavar="FILE", help="CSV trajectory file")
    p.add_argument("--regions", metavar="FILE", help='JSON regions file {"A": [x0, x1, y0, y1], ...}')
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(func=cmd_check)

    p = sub.add_parser("solve", help="the oracle on one specification", description="Certify one specification: an NLP looks for a witness (exact robustness > 0), a MILP relaxation for an infeasibility proof and an upper bound.")
    p.add_argument("formula", help="STL formula text, regions by name")
    p.add_argument("--regions", metavar="FILE", help='JSON regions file {"A": [x0, x1, y0, y1], ...}')
    p.add_argument("--best", action="store_true", help="run the full beta continuation for near-optimal robustness")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(func=cmd_solve)

    p = sub.add_parser("dataset", help="generate a certified test set",
                       description="Sample specifications per group (the 19 types of T1-T4, or T'1-T'3), certify them with the oracle, and write Parquet plus a JSON manifest. Resumable: rerun the same command after an interruption.")
    p.add_argument("--set", choices=sorted(DATASET_SETS), default="dev", help="main (19 types x 200), extra (T'1-T'3 x 200) or dev (all 22 groups x 5); default dev")
    p.add_argument("--per-group", type=int, default=None, metavar="N", help="certified specifications per group (overrides the set's)")
    p.add_argument("--out", metavar="PATH", default=None, help="output path without suffix (default data/test_main, data/test_extra or data/dev)")
    p.add_argument("--workers", type=int, default=None, metavar="N", help="worker processes (default: all cores)")
    p.add_argument("--seed", type=int, default=0, help="base seed (default 0)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(func=cmd_dataset)

    p = sub.add_parser("run", help="the whole study", description="Run the study: dataset, training, evaluation, report.")
    p.add_argument("--preset", choices=["quick", "paper"], default="quick", help="budget preset (default: quick)")
    p.add_argument("--out", metavar="DIR", default=None, help="output directory (default: results/PRESET)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(func=cmd_run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        code = args.func(args)
    except UsageError as e:
        print(str(e), file=sys.stderr)
        return 2
    except (ValueError, OSError) as e:  # ParseError is a ValueError
        msg = " ".join(str(e).split())
        print(f"study: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("study: interrupted", file=sys.stderr)
        return 130
    return int(code or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
