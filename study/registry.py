"""Stages of ``study run``: each one function that declares what it reads, cached on disk.

A stage is registered with :func:`stage`::

    @stage("refine", fields=("refine_steps", "refine_lr"), after=("evaluate",),
           outputs=("refined.parquet", "refine_curves.csv"))
    def refine(ctx: StageContext) -> dict: ...

``fields`` are the :class:`~study.presets.StudyConfig` fields its results depend on, and
the only ones ``ctx.cfg`` lets it read; ``after`` the stages whose outputs it reads
(``"dataset"``: the certified sets, checked before any stage runs), and the only ones whose
outputs ``ctx`` hands it. Its key is the hash of those fields' values and of the keys of
the stages it follows. After it runs, ``STAGE.done.json`` holds the key (and what the
function returned); it is skipped while the key matches, every file of ``outputs`` exists
and no stage it follows ran in this invocation (``--force`` reruns every stage). Stages
run in the order they are registered; they pass results through files under ``ctx.out``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import sys
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Callable, Iterable

from infra.provenance import write_json
from specs import paper_tables
from study.presets import StudyConfig

DATASET = "dataset"
"""The pseudo-stage a stage follows to read the certified sets (its key: their file hashes)."""


@dataclass(frozen=True)
class Stage:
    """One stage: its function and what it declares (see the module docstring)."""

    name: str
    run: Callable[["StageContext"], dict[str, Any] | None]
    """writes the stage's files under ``ctx.out``; returns what its marker records beside the key"""
    fields: tuple[str, ...] = ()
    """the StudyConfig fields its results depend on"""
    after: tuple[str, ...] = ()
    """the stages whose outputs it reads"""
    outputs: tuple[str, ...] = ()
    """files under the output directory that must exist for it to be skipped"""
    listed: bool = True
    """whether the run summary lists it among the stages that ran or were skipped"""


#: Every stage of ``study run``, in the order they run (study.stages registers them).
STAGES: list[Stage] = []


def register(new: Stage, registry: list[Stage] | None = None) -> Stage:
    """Add a stage, after checking its declarations against the config and the earlier stages."""
    registry = STAGES if registry is None else registry
    known = {f.name for f in dataclasses.fields(StudyConfig)}
    if unknown := [f for f in new.fields if f not in known]:
        raise ValueError(f"stage {new.name!r} declares unknown StudyConfig fields {unknown}")
    earlier = {s.name for s in registry} | {DATASET}
    if new.name in earlier:
        raise ValueError(f"stage {new.name!r} is registered twice")
    if missing := [a for a in new.after if a not in earlier]:
        raise ValueError(f"stage {new.name!r} follows {missing}, which are not registered before it")
    registry.append(new)
    return new


def stage(name: str, *, fields: Iterable[str] = (), after: Iterable[str] = (), outputs: Iterable[str] = (),
          listed: bool = True, registry: list[Stage] | None = None) -> Callable[[Callable], Callable]:
    """Decorator: register the function as stage ``name`` (see the module docstring)."""
    def decorate(fn: Callable[["StageContext"], dict[str, Any] | None]) -> Callable:
        register(Stage(name, fn, tuple(fields), tuple(after), tuple(outputs), listed), registry)
        return fn
    return decorate


def digest(obj: Any) -> str:
    """A short, stable hash of a JSON-like value."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


#: StudyConfig fields added after studies had been run with the stages that declare them: in a
#: stage's key only when set away from their default, so those studies' finished stages stay done
LATE_FIELDS = ("refine_starts",)


def stage_key(st: Stage, cfg: StudyConfig, keys: dict[str, str]) -> str:
    """The hash of the stage's declared fields and of the keys of the stages it follows."""
    fields = {f: getattr(cfg, f) for f in st.fields
              if f not in LATE_FIELDS or getattr(cfg, f) != getattr(StudyConfig, f)}
    return digest({"fields": fields, "after": {a: keys[a] for a in st.after}})


class Markers:
    """The ``STAGE.done.json`` files: a stage is done when its marker holds its key."""

    def __init__(self, out: Path, force: bool) -> None:
        self.out, self.force = out, force

    def done(self, st: Stage, key: str) -> bool:
        marker = self.out / f"{st.name}.done.json"
        if self.force or not marker.exists() or not all((self.out / f).exists() for f in st.outputs):
            return False
        try:
            return json.loads(marker.read_text()).get("key") == key
        except (OSError, json.JSONDecodeError):
            return False

    def mark(self, st: Stage, key: str, info: dict[str, Any]) -> None:
        write_json(self.out / f"{st.name}.done.json", {"key": key, **info})

    def info(self, name: str) -> dict[str, Any]:
        """What a finished stage's marker records."""
        return json.loads((self.out / f"{name}.done.json").read_text())


class Context:
    """One study run: its config, output directory and executor, and the stages' outputs.

    ``runs`` (the training runs, with their directories) are known from the config; ``sets``
    (the evaluation sets) and ``data_key`` (the hash of the certified sets' files) are set by
    the dataset check before any stage runs; the rest is read from the stages' files when
    first used.
    """

    def __init__(self, cfg: StudyConfig, out: Path, *, runs: list[dict[str, Any]], pool: Any = None,
                 quiet: bool = False, force: bool = False) -> None:
        self.cfg, self.out, self.runs, self.pool, self.quiet = cfg, out, runs, pool, quiet
        from control.problem import ControlProblem

        self.problem = ControlProblem()
        """the synthesis problem (``study run --problem``); part of ``data_key`` when not the paper's"""
        self.sets: dict[str, str] = {}
        self.data_key = ""
        self.markers = Markers(out, force)

    def log(self, msg: str) -> None:
        if not self.quiet:
            print(msg, file=sys.stderr, flush=True)

    def map(self, fn: Callable[[Any], Any], tasks: list[Any]) -> list[Any]:
        """``fn`` over ``tasks`` on the run's executor (Ray), ``cfg.parallel`` spawned processes, or here."""
        if self.pool is not None:
            return list(self.pool.map(fn, tasks))
        if self.cfg.parallel > 1:
            from study.executor import make_executor

            with make_executor("local", self.cfg.parallel) as pool:
                return list(pool.map(fn, tasks))
        return [fn(t) for t in tasks]

    @cached_property
    def evals(self) -> Any:
        """The evaluate stage's per-spec frame, with each main-set row's Table VII label."""
        import pandas as pd


        evals = pd.read_parquet(self.out / "evaluations.parquet")
        main_rows = evals.set == "main"
        evals.loc[main_rows, "row_label"] = evals.loc[main_rows, "type"].map(lambda k: paper_tables.paper_type(k).label)
        return evals

    @cached_property
    def refined(self) -> Any:
        import pandas as pd

        return pd.read_parquet(self.out / "refined.parquet")

    @cached_property
    def tables(self) -> dict[str, Any]:
        from study.tables import build_tables

        return build_tables(self.evals)

    @cached_property
    def best(self) -> Any:
        """Table II's row of the model with the highest success."""
        return self.tables["table_ii"].sort_values("success", ascending=False).iloc[0]

    @property
    def best_run(self) -> str:
        return f"{self.best.model}_{self.best.objective}_s{self.cfg.seed}"

    @property
    def best_ckpt(self) -> str:
        return str(self.out / "runs" / self.best_run / "checkpoint.pt")


class DeclaredConfig(SimpleNamespace):
    """The config fields one stage declared; reading any other is an error."""

    def __getattr__(self, name: str) -> Any:
        if name.startswith("_"):
            raise AttributeError(name)
        raise AttributeError(f"this stage reads StudyConfig.{name} without declaring it in its fields")


class StageContext:
    """What one stage sees of the run: its declared fields, and the outputs of the stages it follows."""

    _NEEDS = {"sets": DATASET, "problem": DATASET, "runs": "train", "evals": "evaluate", "tables": "evaluate", "best": "evaluate",
              "best_run": "evaluate", "best_ckpt": "evaluate", "refined": "refine"}

    def __init__(self, ctx: Context, st: Stage, follows: set[str]) -> None:
        self._ctx, self._stage, self._follows = ctx, st, follows
        self.cfg = DeclaredConfig(**{f: getattr(ctx.cfg, f) for f in st.fields})
        self.out, self.log, self.map, self.parallel = ctx.out, ctx.log, ctx.map, ctx.cfg.parallel
        self.quiet = ctx.quiet  # whether the stage may print progress

    def __getattr__(self, name: str) -> Any:
        need = self._NEEDS.get(name)
        if need is None:
            raise AttributeError(name)
        if need not in self._follows:
            raise AttributeError(f"stage {self._stage.name!r} reads {name} but does not follow {need!r}")
        return getattr(self._ctx, name)


def stage_keys(cfg: StudyConfig, data_key: str, registry: list[Stage] | None = None) -> dict[str, str]:
    """Every stage's key (and the dataset's), in order."""
    keys = {DATASET: data_key}
    for st in STAGES if registry is None else registry:
        keys[st.name] = stage_key(st, cfg, keys)
    return keys


def run_stages(ctx: Context, registry: list[Stage] | None = None) -> tuple[list[str], list[str]]:
    """Run every stage that is not done, in order; returns the listed stages that ran and were skipped."""
    registry = STAGES if registry is None else registry
    keys = stage_keys(ctx.cfg, ctx.data_key, registry)
    follows: dict[str, set[str]] = {DATASET: set()}
    ran_now: set[str] = set()
    ran, skipped = [], []
    for st in registry:
        follows[st.name] = set(st.after).union(*(follows[a] for a in st.after))
        if any(a in ran_now for a in st.after) or not ctx.markers.done(st, keys[st.name]):
            info = st.run(StageContext(ctx, st, follows[st.name] | {st.name})) or {}
            ctx.markers.mark(st, keys[st.name], info)
            ran_now.add(st.name)
        if st.listed:
            (ran if st.name in ran_now else skipped).append(st.name)
    return ran, skipped
