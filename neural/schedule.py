"""A training schedule: phases of one run, each a :class:`~neural.train_config.TrainConfig` of its own.

The project's best controllers come from a sequence of trainings, each starting from the weights
the one before it left (imitation of the oracle, robustness phases with their learning-rate and
temperature schedules, a last phase on a certified pool). A :class:`Schedule` holds that sequence
as data: the settings every phase shares, and what each phase sets on top of them. Named
schedules live in ``neural/schedules/NAME.json``; a path to such a file works the same.

:func:`train_schedule` runs one into a single directory and resumes it where it stopped::

    OUT/schedule.json            the schedule, its scale and the shared settings (checked on resume)
    OUT/phases/1_NAME/ ...       each phase a ``neural.train.train`` run (checkpoint, log, config)
    OUT/checkpoint.pt, log.csv   the last phase's checkpoint and every phase's log, once all are done

Phase i > 1 starts from phase i - 1's checkpoint (``init_from``) with a fresh optimiser, exactly as
chaining ``study train --init-from`` does, so a schedule gives the weights that chain gives.
"""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import pandas as pd

from control.problem import ControlProblem
from infra.lock import output_lock
from infra.provenance import atomic_write, write_text
from neural.model import ModelConfig
from neural.train_config import TrainConfig

SCHEDULES = Path(__file__).with_name("schedules")
#: Phase settings a schedule may not set: they are the run's own (where it reads and what it starts from).
_RUN_FIELDS = ("eval_set", "init_from", "threads", "device")
#: Counts that a scale divides (rounded up; at least 1 where the count is positive).
_SCALED = ("iterations", "imitation_iterations", "eval_every", "checkpoint_every")
#: Settings that name files: a relative path is read from the schedule's root (see :func:`load_schedule`).
_PATHS = ("demonstrations", "train_pool")
_TRAIN_FIELDS = {f.name for f in dataclasses.fields(TrainConfig)}
_MODEL_FIELDS = {f.name for f in dataclasses.fields(ModelConfig)}


@dataclass(frozen=True)
class Phase:
    """One phase: its name (``[A-Za-z0-9_]``), the seed offset from the run's seed, and the TrainConfig
    fields it sets over the schedule's shared ones."""

    name: str
    seed_offset: int = 0
    settings: tuple[tuple[str, Any], ...] = ()


@dataclass(frozen=True)
class Schedule:
    """Phases run in order, each from the last one's weights. ``model``: ModelConfig fields over the
    ``--model`` base (e.g. hypotheses, decoder_hidden); ``train``: TrainConfig fields every phase shares."""

    name: str
    phases: tuple[Phase, ...]
    model: tuple[tuple[str, Any], ...] = ()
    train: tuple[tuple[str, Any], ...] = ()
    description: str = ""

    def phase_config(self, i: int, base: TrainConfig, scale: int = 1) -> TrainConfig:
        """Phase ``i``'s TrainConfig: ``base`` (the run's), then the shared settings, then the phase's;
        the counts divided by ``scale`` (rounded up) and the seed ``base.seed + seed_offset``."""
        phase = self.phases[i]
        kw: dict[str, Any] = {**dict(self.train), **dict(phase.settings)}
        kw = {f: (max(1, math.ceil(v / scale)) if f in _SCALED and v > 0 else v) for f, v in kw.items()}
        return dataclasses.replace(base, **kw, seed=base.seed + phase.seed_offset)

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "description": self.description, "model": dict(self.model),
                "train": dict(self.train),
                "phases": [{"name": p.name, "seed_offset": p.seed_offset, **dict(p.settings)} for p in self.phases]}


def _pairs(where: str, value: Any, allowed: set[str], root: Path | None = None) -> tuple[tuple[str, Any], ...]:
    if not isinstance(value, Mapping):
        raise ValueError(f"{where} must be a JSON object")
    unknown = sorted(set(value) - allowed)
    if unknown:
        raise ValueError(f"{where} has unknown fields {unknown}")
    resolved = {k: (str(root / v) if root is not None and k in _PATHS and isinstance(v, str) and not Path(v).is_absolute()
                    else v) for k, v in value.items()}
    return tuple(sorted(resolved.items()))


def schedule_from_dict(d: Any, source: str = "schedule", root: Path | None = None) -> Schedule:
    """A Schedule from its JSON object (relative file settings read from ``root``, else as they are);
    ValueError naming ``source`` and the field for bad input."""
    if not isinstance(d, Mapping):
        raise ValueError(f"{source}: a schedule is a JSON object")
    unknown = sorted(set(d) - {"name", "description", "model", "train", "phases"})
    if unknown:
        raise ValueError(f"{source}: unknown fields {unknown}")
    train_fields = _TRAIN_FIELDS - set(_RUN_FIELDS)
    phases = d.get("phases")
    if not isinstance(phases, list) or not phases:
        raise ValueError(f"{source}: phases must be a non-empty list")
    out, names = [], set()
    for i, p in enumerate(phases, 1):
        if not isinstance(p, Mapping):
            raise ValueError(f"{source}: phase {i} must be a JSON object")
        name, offset = p.get("name"), p.get("seed_offset", 0)
        if not (isinstance(name, str) and name.replace("_", "").isalnum() and name.isascii()) or name in names:
            raise ValueError(f"{source}: phase {i} needs a unique name of letters, digits and _, got {name!r}")
        if not (isinstance(offset, int) and not isinstance(offset, bool) and offset >= 0):
            raise ValueError(f"{source}: phase {name}: seed_offset must be a non-negative integer, got {offset!r}")
        names.add(name)
        rest = {k: v for k, v in p.items() if k not in ("name", "seed_offset")}
        out.append(Phase(name, offset, _pairs(f"{source}: phase {name}", rest, train_fields, root)))
    name = d.get("name", Path(source).stem)
    if not isinstance(name, str) or not name:
        raise ValueError(f"{source}: name must be a non-empty string")
    return Schedule(name, tuple(out), _pairs(f"{source}: model", d.get("model", {}), _MODEL_FIELDS),
                    _pairs(f"{source}: train", d.get("train", {}), train_fields, root), str(d.get("description", "")))


def named_schedules() -> list[str]:
    """The names :func:`load_schedule` knows without a path."""
    return sorted(p.stem for p in SCHEDULES.glob("*.json"))


def load_schedule(name_or_path: str) -> Schedule:
    """A named schedule (``neural/schedules/NAME.json``, its relative file settings read from the
    repository's root) or a schedule file (read from the file's folder); ValueError for bad input."""
    path, root = Path(name_or_path), Path(name_or_path).resolve().parent
    if not path.suffix and not path.exists():
        path, root = SCHEDULES / f"{name_or_path}.json", SCHEDULES.resolve().parents[1]
        if not path.exists():
            raise ValueError(f"no schedule {name_or_path!r}: the named ones are {', '.join(named_schedules())}, "
                             f"or give a path to a schedule file")
    try:
        d = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError) as e:
        raise ValueError(f"schedule {path}: cannot be read ({e})") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"schedule {path}: not JSON ({e})") from None
    return schedule_from_dict(d, str(path), root)


def check_schedule(schedule: Schedule, base: TrainConfig, scale: int = 1) -> list[TrainConfig]:
    """Every phase's config (building each checks it: ValueError naming the phase); ``scale`` >= 1."""
    if not (isinstance(scale, int) and not isinstance(scale, bool) and scale >= 1):
        raise ValueError(f"the schedule's scale must be a positive integer, got {scale!r}")
    configs = []
    for i, phase in enumerate(schedule.phases):
        try:
            configs.append(schedule.phase_config(i, base, scale))
        except (ValueError, TypeError) as e:
            raise ValueError(f"schedule {schedule.name}, phase {phase.name}: {e}") from None
        if configs[-1].iterations < 1 and not (configs[-1].objective == "oracle"
                                               and configs[-1].imitation_iterations > 0):
            raise ValueError(f"schedule {schedule.name}, phase {phase.name}: no iterations")
    return configs


def phase_dirs(schedule: Schedule, out: str | Path) -> list[Path]:
    """Each phase's run directory under ``out``."""
    return [Path(out) / "phases" / f"{i}_{p.name}" for i, p in enumerate(schedule.phases, 1)]


def _record(schedule: Schedule, model_cfg: ModelConfig, base: TrainConfig, scale: int) -> dict[str, Any]:
    run = {f: getattr(base, f) for f in ("eval_set", "seed", "objective", "demonstrations")}
    return {"schedule": schedule.to_dict(), "scale": scale, "model": dataclasses.asdict(model_cfg), "run": run}


def train_schedule(model_cfg: ModelConfig, base: TrainConfig, schedule: Schedule, out: str | Path,
                   scale: int = 1, progress: bool = True, problem: ControlProblem = ControlProblem(),
                   stop_after: int | None = None) -> dict[str, Any]:
    """Run (or resume) ``schedule`` into ``out``; returns the last phase's summary with ``phases``.

    ``base``: the run's TrainConfig (its eval set, seed, objective, ...), which the schedule's settings
    override; ``stop_after``: stop once this many iterations of this call are done (tests), as a signal
    does. A rerun resumes the phase that was stopped; a finished phase is left as it is. ``out`` trained
    with another schedule, scale or model is refused (ValueError)."""
    from neural.train import train

    configs, out = check_schedule(schedule, base, scale), Path(out)
    record = _record(schedule, model_cfg, base, scale)
    with output_lock(out):
        stored = out / "schedule.json"
        if stored.exists() and json.loads(stored.read_text()) != json.loads(json.dumps(record)):
            raise ValueError(f"{out} was trained with another schedule, scale or model; use another --out")
        write_text(stored, json.dumps(record, indent=2) + "\n")
        dirs, summaries, left = phase_dirs(schedule, out), [], stop_after
        for i, (phase, cfg, run_dir) in enumerate(zip(schedule.phases, configs, dirs)):
            if i:
                cfg = dataclasses.replace(cfg, init_from=str(dirs[i - 1]))
            if progress:
                print(f"schedule {schedule.name}: phase {i + 1}/{len(dirs)} {phase.name}", file=sys.stderr)
            summary = train(model_cfg, cfg, run_dir, progress=progress, problem=problem, stop_after=left)
            summaries.append({**summary, "schedule_phase": phase.name})
            if not summary["finished"]:
                return {**summary, "finished": False, "phases": summaries}
            if left is not None:
                left -= summary["steps_run"]
        atomic_write(out / "checkpoint.pt", lambda p: shutil.copyfile(dirs[-1] / "checkpoint.pt", p))
        logs = [pd.read_csv(d / "log.csv").assign(schedule_phase=p.name) for p, d in zip(schedule.phases, dirs)]
        log = pd.concat(logs, ignore_index=True)
        atomic_write(out / "log.csv", lambda p: log.to_csv(p, index=False))
    return {**summaries[-1], "checkpoint": str(out / "checkpoint.pt"), "log": str(out / "log.csv"),
            "wall_s": round(sum(s["wall_s"] for s in summaries), 2), "phases": summaries}

