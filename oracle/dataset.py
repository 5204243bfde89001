"""Certified test sets: sample specifications per group, run the oracle, keep the certified.

A *group* is one of the 19 specification types of the paper's Table VII (T1-T4) or one
of the templates T'1, T'2, T'3. Attempt ``i`` of group ``g`` draws its specification
(and the oracle's restarts) from ``SeedSequence(seed, spawn_key=(g, i))``, so a result
depends only on ``(seed, g, i)``: never on the number of workers or on the order in
which workers finish. A group's set is the first ``per_group`` certified attempts in
attempt order, and its attempt log is every attempt up to the last one kept; that
prefix rule makes the output identical for serial, parallel and resumed runs.

Every finished attempt is appended to a journal beside the output (one JSON line,
flushed), so a killed run resumes where it stopped and loses at most the solves in
flight. Outputs (written atomically): ``NAME.parquet`` (certified specifications),
``NAME.attempts.parquet`` (every attempt of the prefix) and ``NAME.manifest.json``.

A set is made for one :class:`~control.problem.ControlProblem` (default: the paper's); its
specifications come from the templates sampled for that problem (its horizon and
workspace, :meth:`~control.problem.ControlProblem.sampler`), and the manifest records the
problem (:func:`problem_record`).

A problem with a start distribution (``ControlProblem.start``) makes pairs (x0, phi): attempt
``i`` of group ``g`` also draws its x0 from the box, from its own generator,
``SeedSequence(seed, spawn_key=(g, i, START_STREAM))``, so the specifications drawn are the ones a
fixed start gives, and the oracle certifies phi from that x0 (``problem.starting_at(x0)``). Such
a set has one more column, ``x0``: each row's start as a JSON list (text).

The oracle runs the path the committed sets in ``data/`` were made with
(:data:`DATASET_NLP`, :attr:`~oracle.certify.CertifyStrategy.RESTARTS_FIRST`, the default
:class:`~oracle.relaxation.RelaxationConfig`): every solve to IPOPT's
convergence and every restart before the relaxation. #14's stop-at-witness path gives the
same statuses but, where the first start finds no witness, weaker witnesses from the
restarts (measured on ``data/dev``), so it would not reproduce those sets.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import signal
import sys
import time
from concurrent.futures import Executor, ProcessPoolExecutor
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np
import pandas as pd

from control.files import problem_to_dict
from control.problem import ControlProblem
from infra.lock import output_lock
from infra.provenance import atomic_write, git_revision, remove_stale_temps
from oracle.certify import CertifyStrategy, certify
from oracle.dataset_groups import TELOGRAF, Group, paper_groups
from oracle.dataset_journal import GroupState, Journal, Schedule, read_journal, run_pool, run_serial
from oracle.nlp import NLPConfig, NLPOracle
from oracle.result import OracleStatus
from specs import sampler, telograf
from specs.sampler import sampler_for

#: Bump when the meaning of an attempt changes, so old journals are not reused.
FORMAT_VERSION = 1
#: The NLP settings of every set: the path the committed sets in data/ were made with.
DATASET_NLP = NLPConfig(stop_at_witness=False)
#: NLPConfig fields added after the committed sets were made, with the value that reproduces
#: them: left out of the recorded settings while they hold it (so those manifests stay current).
LATER_NLP_FIELDS = {"stop_at_witness": False, "long_horizon": 32}  # every committed set has T = 16
#: the last spawn-key word of an attempt's start draw (its specification's key has two words)
START_STREAM = 1
def problem_record(problem: ControlProblem) -> dict[str, Any]:
    """The manifest's record of a problem: its problem file's object (:func:`control.files.problem_to_dict`),
    the paper's included."""
    return problem_to_dict(problem)


def nlp_record(config: NLPConfig = DATASET_NLP) -> dict[str, Any]:
    """The manifest's record of the NLP settings (see :data:`LATER_NLP_FIELDS`)."""
    raw = dataclasses.asdict(config)
    return {k: v for k, v in raw.items() if not (k in LATER_NLP_FIELDS and v == LATER_NLP_FIELDS[k])}


@dataclass(frozen=True)
class DatasetConfig:
    """What to generate."""

    groups: str = "main"
    """main (19 types of T1-T4), extra (T'1-T'3), all, or telograf (the TeLoGraF form's four families)"""
    per_group: int = 200
    """certified specifications kept per group"""
    seed: int = 0
    """base seed; attempt i of group g uses SeedSequence(seed, spawn_key=(g, i))"""
    max_attempts_factor: int = 20
    """give up on a group after per_group * this many attempts"""
    best: bool = True
    """near-optimal robustness (full beta continuation) rather than the first witness"""

    def __post_init__(self) -> None:
        paper_groups(self.groups)
        if self.per_group < 1:
            raise ValueError(f"per_group must be >= 1, got {self.per_group}")
        if self.max_attempts_factor < 1:
            raise ValueError(f"max_attempts_factor must be >= 1, got {self.max_attempts_factor}")


# ---------------------------------------------------------------- attempts ----

_ORACLE: NLPOracle | None = None


def _oracle() -> NLPOracle:
    global _ORACLE  # one oracle per worker process, so its parametric NLPs are reused
    if _ORACLE is None:
        _ORACLE = NLPOracle(DATASET_NLP)
    return _ORACLE


def run_attempt(cfg: DatasetConfig, group_index: int, attempt: int,
                problem: ControlProblem = ControlProblem()) -> dict[str, Any]:
    """Sample and certify attempt ``attempt`` of group ``group_index``: one JSON-able record."""
    group = paper_groups(cfg.groups)[group_index]
    ss = np.random.SeedSequence(cfg.seed, spawn_key=(group_index, attempt))
    rng = np.random.default_rng(ss)
    variant = group.variant_ids[int(rng.integers(len(group.variant_ids)))]
    if variant.startswith(TELOGRAF):  # the family draws its circles and its own start (clear of them)
        form = telograf.FormConfig(T=problem.T, workspace=problem.workspace)
        spec = telograf.sample(variant.removeprefix(TELOGRAF), rng, form, problem.system.state_dim)
        problem = problem.starting_at(spec.x0)
    else:
        spec = sampler.sample_spec(variant, rng, sampler_for(problem))
    record: dict[str, Any] = {"group": group.name, "group_index": group_index, "attempt": attempt,
                              **spec.to_record(), "seed": cfg.seed}
    if spec.x0 is not None:
        record["x0"] = json.dumps([float(v) for v in spec.x0])
    elif problem.start is not None:  # the pair (x0, phi): x0 from its own stream, the spec's draws untouched
        x0 = problem.start.sample(np.random.default_rng(
            np.random.SeedSequence(cfg.seed, spawn_key=(group_index, attempt, START_STREAM))))
        problem = problem.starting_at(x0)
        record["x0"] = json.dumps([float(v) for v in problem.system.x0])
    t0 = time.perf_counter()
    try:
        res = certify(spec, problem, nlp=_oracle(), bound=True,
                      best=cfg.best, rng=rng, strategy=CertifyStrategy.RESTARTS_FIRST)
    except Exception as exc:  # never let one spec kill the batch
        record.update(status=OracleStatus.UNKNOWN.value, reason=f"{type(exc).__name__}: {exc}",
                      solve_time_s=time.perf_counter() - t0)
        return record
    record.update(
        status=res.status.value,
        robustness=res.robustness,
        smooth_robustness=res.smooth_robustness,
        upper_bound=res.upper_bound,
        controls=None if res.controls is None else np.asarray(res.controls).tolist(),
        states=None if res.states is None else np.asarray(res.states).tolist(),
        solve_time_s=res.solve_time_s, iterations=res.iterations, starts=res.starts,
        solver_status=res.solver_status,
        relaxation_status=res.relaxation.status.value if res.relaxation is not None else "",
        bound_from=res.bound_from or ("relaxation" if res.relaxation is not None else ""),
        reason=res.reason,
    )
    return record


def _run_task(task: tuple[DatasetConfig, int, int, ControlProblem]) -> dict[str, Any]:
    return run_attempt(*task)


def _ignore_interrupts() -> None:
    """A local worker's initializer: Ctrl-C reaches the whole process group, but only the parent acts on it."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


# ------------------------------------------------- settings and the run ----


def _settings(cfg: DatasetConfig, problem: ControlProblem = ControlProblem()) -> dict[str, Any]:
    """Everything an attempt's result depends on, in its JSON form (as journals store it)."""
    raw = {"format": FORMAT_VERSION, "config": dataclasses.asdict(cfg),
           "nlp": nlp_record(), "problem": problem_record(problem)}
    return json.loads(json.dumps(raw))


def is_current(out: str | Path, cfg: DatasetConfig, problem: ControlProblem = ControlProblem()) -> bool:
    """Whether the set ``out`` (a path without suffix) is complete, intact and made with these
    settings, so :func:`generate` returns it as it is."""
    return _finished(Path(out), _settings(cfg, problem)) is not None


def generate(
    cfg: DatasetConfig,
    out: str | Path,
    workers: int | None = None,
    progress: bool = True,
    on_record: Callable[[dict[str, Any]], None] | None = None,
    executor: Executor | None = None,
    problem: ControlProblem = ControlProblem(),
) -> dict[str, Any]:
    """Generate (or resume) the set ``out`` (a path without suffix) for ``problem``; returns the
    manifest.

    ``executor``: run the attempts there (e.g. :class:`study.executor.RayExecutor`), keeping
    ``workers`` of them in flight; by default a local pool of ``workers`` processes. Another
    process generating ``out`` meanwhile is refused (:class:`infra.lock.OutputInUse`).
    """
    with output_lock(out, is_dir=False):
        return _generate(cfg, Path(out), workers, progress, on_record, executor, problem)


def _generate(cfg: DatasetConfig, out: Path, workers: int | None, progress: bool,
              on_record: Callable[[dict[str, Any]], None] | None, executor: Executor | None,
              problem: ControlProblem) -> dict[str, Any]:
    for suffix in (".parquet", ".attempts.parquet", ".manifest.json"):  # left by a killed run
        remove_stale_temps(out.with_name(out.name + suffix))
    groups = paper_groups(cfg.groups)
    workers = (os.cpu_count() or 1) if workers is None else int(workers)
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    settings = _settings(cfg, problem)
    journal_path = out.with_name(f".{out.name}.journal.jsonl")
    existing = _finished(out, settings)
    if existing is not None:
        return existing
    done = read_journal(journal_path, settings)
    schedule = Schedule(len(groups), cfg.per_group, cfg.per_group * cfg.max_attempts_factor, done)
    resumed = len(done)
    bar = _progress(progress, len(groups) * cfg.per_group, schedule.kept)
    journal = Journal(journal_path, settings)
    started = time.perf_counter()
    ran = 0

    def finish(rec: dict[str, Any]) -> None:
        nonlocal ran
        ran += 1
        journal.write(rec)
        more = schedule.record(rec)
        if bar is not None:
            bar.update(more)
            bar.set_postfix(attempts=len(done), workers=workers)
        if on_record is not None:
            on_record(rec)

    try:
        if workers == 1 and executor is None:
            run_serial(schedule, lambda task: run_attempt(cfg, *task, problem), finish)
        else:
            pool = executor or ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn"),
                                                   initializer=_ignore_interrupts)
            try:
                run_pool(schedule, pool, workers, lambda ex, task: ex.submit(_run_task, (cfg, *task, problem)), finish)
            finally:
                if executor is None:
                    pool.shutdown(cancel_futures=True)
    finally:
        journal.close()
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - started
    return _write_outputs(cfg, groups, schedule.states, done, out, workers, wall, ran, resumed, journal_path,
                          settings)


def _progress(enabled: bool, total: int, initial: int) -> Any:
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, unit="spec", desc="certified", file=sys.stderr, dynamic_ncols=True)


# ------------------------------------------------------------------ outputs ----

SET_COLUMNS = ["formula", "regions", "template", "variant", "type", "group", "status", "robustness",
               "smooth_robustness", "upper_bound", "controls", "states", "solve_time_s", "iterations",
               "starts", "seed", "attempt"]
ATTEMPT_COLUMNS = ["group", "attempt", "formula", "regions", "template", "variant", "type", "status",
                   "robustness", "upper_bound", "relaxation_status", "bound_from", "solve_time_s", "reason", "seed"]


def _frame(records: Iterable[dict[str, Any]], columns: Sequence[str]) -> pd.DataFrame:
    records = list(records)
    if any("x0" in r for r in records):  # pairs (x0, phi): a set without a start distribution has no x0 column
        columns = [*columns, "x0"]
    df = pd.DataFrame(records)
    for c in columns:
        if c not in df:
            df[c] = None
    return df[list(columns)].reset_index(drop=True)


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _write_outputs(cfg: DatasetConfig, groups: Sequence[Group], states: Sequence[GroupState],
                   done: dict[tuple[int, int], dict[str, Any]], out: Path, workers: int, wall: float,
                   ran: int, resumed: int, journal_path: Path, settings: dict[str, Any]) -> dict[str, Any]:
    kept_rows, attempt_rows, per_group = [], [], {}
    for g, (group, st) in enumerate(zip(groups, states)):
        prefix = [done[(g, i)] for i in range(st.prefix)]
        certified = [r for r in prefix if r["status"] == OracleStatus.FEASIBLE.value]
        kept_rows += certified
        attempt_rows += prefix
        n = len(prefix)
        infeasible = sum(r["status"] == OracleStatus.INFEASIBLE.value for r in prefix)
        per_group[group.name] = {
            "variants": list(group.variant_ids),
            "certified": len(certified),
            "attempts": n,
            "proved_infeasible": infeasible,
            "unknown": n - len(certified) - infeasible,
            "feasibility_rate": len(certified) / n if n else None,
            "complete": len(certified) >= cfg.per_group,
            "median_solve_time_s": float(np.median([r["solve_time_s"] for r in prefix])) if prefix else None,
        }
    specs = _frame(kept_rows, SET_COLUMNS)
    attempts = _frame(attempt_rows, ATTEMPT_COLUMNS)
    paths = {"set": out.with_suffix(".parquet"), "attempts": out.with_name(out.name + ".attempts.parquet")}
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(paths["set"], lambda p: specs.to_parquet(p, index=False))
    atomic_write(paths["attempts"], lambda p: attempts.to_parquet(p, index=False))
    manifest = {
        "name": out.name,
        "settings": settings,
        "counts": {"certified": len(specs), "attempts": len(attempts), "groups": len(groups)},
        "complete": all(v["complete"] for v in per_group.values()),
        "groups": per_group,
        "generation": {"workers": workers, "wall_time_s": round(wall, 3), "attempts_run": ran,
                       "attempts_resumed_from_journal": resumed,
                       "solve_time_s_total": round(float(sum(r["solve_time_s"] for r in done.values())), 3)},
        "revision": git_revision(),
        "files": {k: {"path": p.name, "sha256": sha256(p), "rows": int(len(specs) if k == "set" else len(attempts))}
                  for k, p in paths.items()},
    }
    manifest_path = out.with_name(out.name + ".manifest.json")
    atomic_write(manifest_path, lambda p: p.write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n"))
    if manifest["complete"]:
        journal_path.unlink(missing_ok=True)
    return manifest


def _finished(out: Path, settings: dict[str, Any]) -> dict[str, Any] | None:
    """The manifest of a complete set made with these settings whose files check out, else None."""
    if not out.with_name(out.name + ".manifest.json").exists():
        return None
    try:
        manifest = load_manifest(out)
    except ValueError:
        return None
    return manifest if manifest.get("complete") and manifest.get("settings") == settings else None


def load_manifest(out: str | Path) -> dict[str, Any]:
    """Read a set's manifest and check its files' hashes; refuses a mismatched or truncated file."""
    out = Path(out)
    path = out.with_name(out.name + ".manifest.json")
    try:
        manifest = json.loads(path.read_text())
    except (OSError, ValueError) as e:  # ValueError: not JSON, or bytes that are not UTF-8
        raise ValueError(f"cannot read manifest {path}: {e}") from None
    files = manifest.get("files") if isinstance(manifest, dict) else None
    if not isinstance(files, dict) or "set" not in files:
        raise ValueError(f"manifest {path} lists no set file; it is not a dataset manifest")
    for key, entry in files.items():
        name, digest = (entry.get("path"), entry.get("sha256")) if isinstance(entry, dict) else (None, None)
        if not (isinstance(name, str) and isinstance(digest, str)) or name in ("", "..") or Path(name).name != name:
            raise ValueError(f"manifest {path}: file entry {key!r} needs a plain file name and a sha256")
        f = path.with_name(name)
        if not f.is_file() or sha256(f) != digest:
            raise ValueError(f"{f} does not match its manifest {path.name} (missing, changed or truncated)")
    return manifest
