"""Command-line options generated from a config dataclass: one option per field, its docstring the help.

The fields are read from the dataclass's source (:mod:`ast`), so building the parser imports
neither the module nor torch; the string literal under a field is its docstring, its
annotation gives the conversion (``int``, ``float``, ``str``, ``bool`` and ``X | None``,
where ``none`` means None). Options are left out of the namespace unless given, so the
dataclass keeps its own defaults and its ``__post_init__`` checks every value.
"""

from __future__ import annotations

import argparse
import ast
import functools
import importlib.util
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

_SCALARS: dict[str, Callable[[str], Any]] = {"int": int, "float": float, "str": str}
_METAVARS = {"int": "N", "float": "X"}
NO_DEFAULT = object()


class UsageError(Exception):
    """Bad command-line input (exit code 2)."""


@dataclass(frozen=True)
class FieldDoc:
    """One dataclass field as its source states it."""

    name: str
    annotation: str
    default: Any
    """the literal default, or NO_DEFAULT"""
    doc: str


@functools.lru_cache(maxsize=None)
def field_docs(module: str, cls: str) -> tuple[FieldDoc, ...]:
    """The fields of dataclass ``cls`` in ``module``, in order, read from the module's source."""
    spec = importlib.util.find_spec(module)
    if spec is None or spec.origin is None:
        raise ImportError(f"no source for module {module}")
    tree = ast.parse(Path(spec.origin).read_text(encoding="utf-8"))
    node = next((n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == cls), None)
    if node is None:
        raise ImportError(f"{module} defines no class {cls}")
    fields = []
    for i, item in enumerate(node.body):
        if not (isinstance(item, ast.AnnAssign) and isinstance(item.target, ast.Name)):
            continue
        annotation = ast.unparse(item.annotation)
        if annotation.startswith(("ClassVar", "typing.ClassVar")):  # not a field
            continue
        after = node.body[i + 1] if i + 1 < len(node.body) else None
        doc = (after.value.value if isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant)
               and isinstance(after.value.value, str) else "")
        fields.append(FieldDoc(item.target.id, annotation, _literal(item.value), " ".join(doc.split())))
    return tuple(fields)


def _literal(value: ast.expr | None) -> Any:
    if value is None:
        return NO_DEFAULT
    try:
        return ast.literal_eval(value)
    except ValueError:  # field(default_factory=...) and the like: the dataclass knows
        return NO_DEFAULT


def converter(f: FieldDoc) -> Callable[[str], Any] | None:
    """Text -> value for the field's annotation; None for a bool (a flag)."""
    parts = [p.strip() for p in f.annotation.split("|")]
    optional = "None" in parts
    rest = [p for p in parts if p != "None"]
    if rest == ["bool"] and not optional:
        return None
    if len(rest) != 1 or rest[0] not in _SCALARS:
        raise TypeError(f"field {f.name}: no command-line conversion for {f.annotation!r}")
    base = _SCALARS[rest[0]]
    if not optional:
        return base

    def convert(text: str) -> Any:
        return None if text.strip().lower() == "none" else base(text)

    convert.__name__ = base.__name__  # argparse names it in "invalid float value"
    return convert


_ROLE = re.compile(r":[a-z]+:`~?([^`]+)`")  # :class:`X`, :data:`~m.X` -> X
_LITERAL = re.compile(r"``([^`]+)``")  # ``x`` -> x


def plain_text(doc: str) -> str:
    """A docstring's reST markup (roles, double backticks) stripped, for ``--help``."""
    return _LITERAL.sub(r"\1", _ROLE.sub(r"\1", doc))


def _show(value: Any) -> str:
    return "none" if value is None else ("on" if value else "off") if isinstance(value, bool) else str(value)


def add_options(parser: argparse.ArgumentParser, fields: Sequence[FieldDoc], *,
                choices: Mapping[str, Sequence[str]] | None = None, notes: Mapping[str, str] | None = None) -> None:
    """One ``--field-name`` option per field (bools: ``--name/--no-name``), absent unless given.

    ``choices``: allowed values per field; ``notes``: help text per field in place of its default.
    """
    choices, notes = choices or {}, notes or {}
    for f in fields:
        convert = converter(f)
        doc = plain_text(f.doc)
        if f.name in notes:
            help_text = f"{doc} ({notes[f.name]})"
        else:
            help_text = doc + ("" if f.default is NO_DEFAULT else f" (default {_show(f.default)})")
        kwargs: dict[str, Any] = {"dest": f.name, "default": argparse.SUPPRESS, "help": help_text.replace("%", "%%")}
        if convert is None:
            kwargs["action"] = argparse.BooleanOptionalAction
        else:
            kwargs.update(type=convert, metavar=_METAVARS.get(convert.__name__))
            if f.name in choices:
                kwargs.update(choices=choices[f.name], metavar=None)
        parser.add_argument("--" + f.name.replace("_", "-"), **kwargs)


def given(args: argparse.Namespace, fields: Sequence[FieldDoc]) -> dict[str, Any]:
    """The fields' values the command line gave (the keyword arguments for the dataclass)."""
    return {f.name: getattr(args, f.name) for f in fields if hasattr(args, f.name)}


# ---- options several commands share ----


def refine_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--refine", type=int, default=0, metavar="STEPS",
                   help="refine the network's controls by this many batched gradient steps on the robustness (default 0: none)")
    p.add_argument("--refine-lr", type=float, default=0.05, metavar="LR", help="refinement learning rate (default 0.05)")
    p.add_argument("--refine-until", type=float, default=None, metavar="C",
                   help="stop refining once every spec (of a batch) has robustness >= C (default: all STEPS)")
    p.add_argument("--refine-starts", type=int, default=1, metavar="N",
                   help="a multi-hypothesis controller: refine each spec's N best proposals side by side and "
                        "keep the best (default 1: the chosen proposal only)")


def refine_config(args: argparse.Namespace, command: str) -> Any:
    """--refine STEPS [--refine-lr LR --refine-until C --refine-starts N] -> a RefineConfig, or None."""
    if args.refine is None or args.refine == 0:
        if args.refine_starts != 1:
            raise UsageError(f"study {command}: --refine-starts needs --refine STEPS")
        return None
    from neural.refine import RefineConfig

    try:
        return RefineConfig(steps=args.refine, lr=args.refine_lr, until=args.refine_until, starts=args.refine_starts)
    except ValueError as e:
        raise UsageError(f"study {command}: {e}") from None


def hypotheses_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--hypotheses", type=int, default=None, metavar="K",
                   help="a multi-hypothesis controller: use its first K hypotheses, the best kept by exact "
                        "robustness (default: all; 1: hypothesis 0 alone)")
    p.add_argument("--samples", type=int, default=0, metavar="S",
                   help="a multi-hypothesis controller: also roll out S hypotheses drawn around its learned "
                        "ones (neural.propose.with_sampled_hypotheses; default 0)")
    p.add_argument("--early", type=int, default=None, metavar="E",
                   help="a multi-hypothesis controller: roll out its first E hypotheses, and all of them only "
                        "where none of those E succeeds (the same successes, at the cost of E rollouts where one "
                        "of them succeeds; neural.propose.propose's early; not with --refine)")


def executor_options(p: argparse.ArgumentParser | argparse._ArgumentGroup, what: str) -> None:
    p.add_argument("--executor", choices=["local", "ray"], default="local",
                   help=f"where {what} run: local processes (default) or Ray")
    p.add_argument("--address", metavar="ADDR", default=None,
                   help="with --executor ray: a running Ray cluster (HOST:PORT or auto); default: start one here")


def closed_loop_options(p: argparse.ArgumentParser) -> None:
    """--closed-loop and its settings (study.closed_loop.ClosedLoopConfig)."""
    g = p.add_argument_group("closed loop (the controllers on the plant x' = f(x, u) + w)")
    g.add_argument("--closed-loop", action="store_true",
                   help="run feedback, reselect, open_loop and mpc on the same disturbance draws; one JSON object per controller")
    g.add_argument("--episodes", type=int, default=3, metavar="N", help="episodes per pair (default 3)")
    g.add_argument("--disturbance-scale", type=float, default=1.0, metavar="S",
                   help="w = S times the problem's disturbance (default 1; 0: the nominal model)")
    g.add_argument("--closed-loop-seed", type=int, default=0, metavar="SEED", help="seed of the disturbance draws (default 0)")
    g.add_argument("--controllers", default=",".join(("feedback", "reselect", "open_loop", "mpc")), metavar="LIST",
                   help="comma-separated subset of feedback,reselect,open_loop,mpc (default all four), "
                        "and hybrid (reselect with the MPC as its fallback)")
    g.add_argument("--hybrid-margin", type=float, default=0.1, metavar="R",
                   help="hybrid (name it in --controllers): the MPC re-plans a step where reselect's best predicted "
                        "robustness is below R (default 0.1)")
    g.add_argument("--reselect-keep", type=int, default=None, metavar="K",
                   help="reselect: only the best K hypotheses at step 0 stay candidates (less compute per step; default all)")
    g.add_argument("--workers", type=int, default=1, metavar="N", help="processes for the MPC's episodes (default 1)")
    executor_options(g, "the MPC's episodes")


def problem_option(p: argparse.ArgumentParser, note: str = "") -> None:
    p.add_argument("--problem", metavar="FILE", default=None,
                   help="a problem file (JSON: system, T, x0 (a vector or a start box), workspace, optional x_min/x_max and "
                        "disturbance; README, Problems); default: the paper's unicycle problem" + (f"; {note}" if note else ""))


#: study train's options: every TrainConfig field, and every ModelConfig field but the two --model sets
TRAIN_FIELDS = ("neural.train_config", "TrainConfig")
MODEL_FIELDS = ("neural.model_config", "ModelConfig")
MODEL_FROM_NAME = ("encoder", "attention")
TRAIN_CHOICES = {"objective": ("paper", "oracle"), "imitation_mode": ("teacher", "free"), "device": ("cpu", "cuda"),
                 "specs": ("templates", "telograf")}
TRAIN_NOTES = {"demonstrations": "default: generate data/train_demos_N, N = --demo-per-type"}


def train_fields() -> tuple[list[FieldDoc], list[FieldDoc]]:
    model = [f for f in field_docs(*MODEL_FIELDS) if f.name not in MODEL_FROM_NAME]
    return list(field_docs(*TRAIN_FIELDS)), model


def checked_early(args: argparse.Namespace, command: str, trained: int, k: int) -> int | None:
    """--early E: a positive integer below the ``k`` hypotheses in use of a controller trained with
    ``trained`` > 1, for the network alone (not with --refine); None without it."""
    early = getattr(args, "early", None)
    if early is None:
        return None
    if early < 1:
        raise UsageError(f"study {command}: --early must be a positive integer, got {early}")
    if getattr(args, "refine", 0):
        raise UsageError(f"study {command}: --early applies to the network alone, not with --refine")
    if trained < 2:
        raise UsageError(f"study {command}: --early needs a multi-hypothesis controller; this one has one hypothesis")
    if early >= k:
        raise UsageError(f"study {command}: --early must be below the {k} hypotheses in use (it rolls out the "
                         f"first E, then all {k} where they fail), got {early}")
    return early


def checked_hypotheses(args: argparse.Namespace, model: Any, command: str) -> tuple[Any, int]:
    """--hypotheses K and --samples S, checked against the checkpoint's own number of hypotheses:
    (the controller, widened by S sampled hypotheses when S > 0, and how many rows to roll out)."""
    from neural.propose import with_sampled_hypotheses

    trained = model.cfg.hypotheses
    k = trained if args.hypotheses is None else args.hypotheses
    if not 1 <= k <= trained:
        raise UsageError(f"study {command}: --hypotheses must be an integer in 1..{trained} for this "
                         f"controller (trained with {trained}), got {k}")
    samples = args.samples
    if samples == 0:
        return model, k
    if trained < 2 or k != trained:
        raise UsageError(f"study {command}: --samples needs a multi-hypothesis controller and all its "
                         f"hypotheses (this one has {trained}, --hypotheses {k})")
    try:
        wide = with_sampled_hypotheses(model, samples)
    except ValueError as e:
        raise UsageError(f"study {command}: --{e}") from None
    return wide, trained + samples
