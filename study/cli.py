"""The ``study`` command line. Bad input exits 2 with one line on stderr."""

from __future__ import annotations

import argparse
import contextlib
import sys
import warnings
from typing import Any, Iterator, Sequence

from study import options
from study.commands import (
    DATASET_SETS,
    LONG_BUILD_T,  # noqa: F401  (importable from here, as before the commands moved)
    cmd_ablation,
    cmd_check,
    cmd_dataset,
    cmd_plot_learning_curves,
    cmd_run,
    cmd_solve,
)
from study.neural_commands import cmd_control, cmd_evaluate, cmd_train
from study.options import UsageError


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2, no usage dump
        raise UsageError(f"{self.prog}: {message}")


# --------------------------------------------------------------- parser ----


def _add_train(sub: Any) -> None:
    """study train: every TrainConfig field an option, and the ModelConfig fields --model leaves open."""
    p = sub.add_parser("train", help="train one controller", description="Train one encoder-decoder controller (the paper's Algorithm 1, or oracle-guided imitation first) and write a checkpoint. A rerun with the same options resumes.")
    p.add_argument("--model", default="tree_attn", metavar="NAME", help="an encoder of neural.encoders.ENCODERS, with _attn for attention: the paper's seq, seq_attn, gnn, gnn_attn, tree or tree_attn (default tree_attn)")
    train_fields, model_fields = options.train_fields()
    options.add_options(p, train_fields, choices=options.TRAIN_CHOICES, notes=options.TRAIN_NOTES)
    options.add_options(p.add_argument_group("the model (ModelConfig; --model sets its encoder and attention)"),
                        model_fields)
    p.add_argument("--schedule", metavar="NAME|FILE", default=None, help="train in phases, each from the last one's weights, as one run that resumes where it stopped: a named schedule (recipe: the 16-hypothesis controller; wide: the same with a 64-unit decoder, the best one) or a schedule file (JSON; neural/schedule.py). Its settings override the defaults; an option it sets may not be given")
    p.add_argument("--schedule-scale", type=int, default=1, metavar="N", help="divide every iteration count of the schedule by N, rounded up (a trial of it; default 1)")
    p.add_argument("--demo-per-type", type=int, default=40, metavar="N", help="oracle objective: demonstrations per type when generated (default 40)")
    p.add_argument("--workers", type=int, default=None, metavar="N", help="oracle workers when generating demonstrations")
    p.add_argument("--out", metavar="DIR", default=None, help="run directory (default runs/MODEL_OBJECTIVE_sSEED)")
    options.problem_option(p, "the checkpoint stores it; the formula encoding's --time-scale and --space-scale "
                              "default to its T and workspace width")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(func=cmd_train)


def _add_plot(sub: Any) -> None:
    plot = sub.add_parser("plot", help="figures from saved results", description="Figures from saved results.")
    kinds = plot.add_subparsers(dest="figure", required=True, parser_class=_Parser)
    p = kinds.add_parser("learning-curves", help="held-out success and robustness against wall-clock minutes",
                         description="Held-out success rate and mean exact robustness of training runs against "
                                     "wall-clock minutes, from their log.csv (results/learning_curves/).")
    p.add_argument("--log", nargs=2, action="append", required=True, metavar=("FILE", "LABEL"),
                   help="a training log.csv and its legend label (repeat for each curve)")
    p.add_argument("--out", required=True, metavar="FILE", help="figure file to write: .png, .pdf or .svg (the suffix picks the format)")
    p.add_argument("--title", default="", help="figure title")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(func=cmd_plot_learning_curves)


def _add_ablation(sub: Any) -> None:
    """study ablation STEP: the reproduction ablation (study/ablation.py). A factor's name is checked
    when the step runs, so that parsing never imports the ablation (and pandas)."""
    p = sub.add_parser("ablation", help="the reproduction ablation (results/ablation/)",
                       description="The reproduction ablation (issue #12): one factor at a time from the paper "
                                   "preset; runs in results/ablation/runs/NAME (study/ablation.py).")
    steps = p.add_subparsers(dest="ablation_step", required=True, parser_class=_Parser)
    steps.add_parser("list", help="the factors")
    t = steps.add_parser("train", help="train factors (resumes)")
    t.add_argument("names", nargs="+", metavar="NAME", help="a factor (study ablation list names them)")
    t.add_argument("--no-progress", action="store_true")
    t.add_argument("--fast", action="store_true", help="the training fast paths (torch.compile, prefetch)")
    steps.add_parser("evaluate", help="per_type.csv, summary.csv, hard_rows.png")
    steps.add_parser("feasibility", help="re-certify the test subset under each |omega| bound")
    d = steps.add_parser("diagnose", help="smooth objective vs the oracle's witness, per type")
    d.add_argument("--model", required=True, help="a paper-objective checkpoint")
    d.add_argument("--steps", type=int, default=200)
    for s in steps.choices.values():
        s.add_argument("--per-type", type=int, default=50, help="specs per type of each test set (default 50)")
    p.set_defaults(func=cmd_ablation)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="study", description="Neural STL controllers measured against an optimization oracle.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("check", help="exact robustness of a trajectory", description="Exact robustness of a trajectory (CSV: one row per time step, columns = state components; header optional).")
    p.add_argument("formula", help="STL formula text, e.g. 'F[0,5] in(A) & G[3,8] in(B)'")
    p.add_argument("--trajectory", required=True, metavar="FILE", help="CSV trajectory file")
    p.add_argument("--regions", metavar="FILE", help='JSON regions file {"A": [x0, x1, y0, y1], "C": {"circle": [cx, cy, r]}, ...}')
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(func=cmd_check)

    p = sub.add_parser("solve", help="the oracle on one specification", description="Certify one specification: an NLP looks for a witness (exact robustness > 0), a MILP relaxation for an infeasibility proof and an upper bound. The formula's horizon must be at most the problem's T (study check, by contrast, cuts windows at the trajectory's end). Exit 0 for every completed solve, feasible, infeasible or unknown alike.")
    p.add_argument("formula", help="STL formula text, regions by name")
    p.add_argument("--regions", metavar="FILE", help='JSON regions file {"A": [x0, x1, y0, y1], "C": {"circle": [cx, cy, r]}, ...}')
    p.add_argument("--best", action="store_true", help="run the full beta continuation for near-optimal robustness")
    p.add_argument("--milp-time-limit", type=float, default=60.0, metavar="S", help="HiGHS's time limit per MILP solve, seconds (default 60); a MILP stopped by it still gives its bound")
    options.problem_option(p)
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(func=cmd_solve)

    p = sub.add_parser("dataset", help="generate a certified test set",
                       description="Sample specifications per group (the 19 types of T1-T4, or T'1-T'3), certify them with the oracle, and write Parquet plus a JSON manifest. Resumable: rerun the same command after an interruption.")
    p.add_argument("--set", choices=sorted(DATASET_SETS), default="dev", help="main (19 types x 200), extra (T'1-T'3 x 200), dev (all 22 groups x 5) or telograf (the TeLoGraF form's four families x 200, circles and a start per pair; with --problem benchmarks/problems/telograf_linear.json or telograf_dubins.json); default dev")
    p.add_argument("--per-group", type=int, default=None, metavar="N", help="certified specifications per group (overrides the set's)")
    p.add_argument("--out", metavar="PATH", default=None, help="output path without suffix (default data/test_main, data/test_extra or data/dev)")
    p.add_argument("--workers", type=int, default=None, metavar="N", help="worker processes (default: all cores)")
    p.add_argument("--seed", type=int, default=0, help="base seed (default 0)")
    options.problem_option(p, "its sets go under data/STEM/ unless --out says otherwise")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    options.executor_options(p, "the oracle's attempts")
    p.set_defaults(func=cmd_dataset)

    _add_train(sub)

    p = sub.add_parser("evaluate", help="score a controller on a dataset", description="Exact robustness of a controller's rollouts on every specification of a dataset (Parquet or CSV with formula and regions columns).")
    p.add_argument("--model", required=True, metavar="CKPT", help="checkpoint file")
    p.add_argument("--dataset", required=True, metavar="FILE", help="Parquet or CSV dataset")
    options.problem_option(p, "the checkpoint's own problem is used; a different one is refused")
    options.hypotheses_option(p)
    options.refine_options(p)
    options.closed_loop_options(p)
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("control", help="run a controller on one specification", description="Run a trained controller on one specification; optionally adapt its decoder first (Algorithm 1) and plot the trajectory.")
    p.add_argument("formula", help="STL formula text, regions by name")
    p.add_argument("--model", required=True, metavar="CKPT", help="checkpoint file")
    p.add_argument("--regions", metavar="FILE", help='JSON regions file {"A": [x0, x1, y0, y1], "C": {"circle": [cx, cy, r]}, ...}')
    p.add_argument("--adapt", action="store_true", help="fine-tune the decoder until robustness >= c")
    p.add_argument("--c", type=float, default=0.05, help="adaptation target robustness (default 0.05)")
    p.add_argument("--max-steps", type=int, default=200, help="adaptation step limit (default 200)")
    options.problem_option(p, "the checkpoint's own problem is used; a different one is refused")
    options.hypotheses_option(p)
    options.refine_options(p)
    p.add_argument("--plot", metavar="FILE", help="write a figure of the trajectory over the regions: .png, .pdf or .svg (the suffix picks the format)")
    p.add_argument("--x0", metavar="JSON", default=None,
                   help='the start, a JSON list such as "[0.5, 0.5, 0]" (default the problem\'s x0; one that '
                        'differs needs a controller trained with a start distribution)')
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(func=cmd_control)

    p = sub.add_parser("run", help="the whole study", description="Run the study: dataset, training, evaluation, report.")
    p.add_argument("--preset", choices=["tiny", "quick", "paper"], default="quick", help="budget preset: tiny (smoke test), quick (<= 15 min, default) or paper")
    p.add_argument("--seeds", type=int, default=None, help="training repetitions per model (default: the preset's)")
    p.add_argument("--refine-starts", type=int, default=None, metavar="N",
                   help="the refine stage: refine each spec's N best proposals side by side and keep the best "
                        "(a multi-hypothesis controller; default 1)")
    p.add_argument("--force", action="store_true", help="redo every stage even when its artifacts match")
    p.add_argument("--out", metavar="DIR", default=None, help="output directory (default: results/PRESET)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    options.problem_option(p, "its certified sets are generated under OUT/data/")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    options.executor_options(p, "the dataset's attempts and the training runs")
    p.set_defaults(func=cmd_run)
    _add_plot(sub)
    _add_ablation(sub)
    return parser


@contextlib.contextmanager
def _quiet_numerics() -> Iterator[None]:
    """No numpy floating-point warning (with its source line) reaches the terminal: the commands
    report bad numbers themselves. Only the reporting changes, never a value."""
    import numpy as np

    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        yield


def _prog(args: argparse.Namespace) -> str:
    """The command as its messages name it: ``study check``, ``study plot learning-curves``."""
    words = (args.command, getattr(args, "figure", None), getattr(args, "ablation_step", None))
    return " ".join(["study", *(w for w in words if w)])


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command. Every error message is one line that starts with ``study COMMAND: ``
    (``study: `` before a command). Exit status: 0 done; 2 bad input, an output that cannot be
    written or is in use by another study process; 130 interrupted by SIGINT, 143 by SIGTERM
    (128 + the signal, as a shell reports it), after which the same command resumes."""
    from infra.signals import Terminated, terminate_as_interrupt

    parser = build_parser()
    prog = "study"
    try:
        with terminate_as_interrupt():  # SIGTERM unwinds like Ctrl-C: checkpoints, journals, pools
            args = parser.parse_args(argv)
            prog = _prog(args)
            with _quiet_numerics():
                code = args.func(args)
    except UsageError as e:
        print(str(e), file=sys.stderr)
        return 2
    except (ValueError, OSError) as e:  # ParseError is a ValueError
        msg = " ".join(str(e).split())
        print(f"{prog}: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:
        print(f"{prog}: {'terminated' if isinstance(e, Terminated) else 'interrupted'}; "
              f"run the same command again to resume", file=sys.stderr)
        return 143 if isinstance(e, Terminated) else 130
    return int(code or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
