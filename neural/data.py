"""Specifications from files: the sets controllers are evaluated on, and oracle demonstrations.

A dataset is a Parquet (or CSV) file with at least ``formula`` and ``regions`` columns
(README, "File formats"); demonstrations add the oracle's ``controls`` and ``states``. A set made
for a problem with a start distribution adds ``x0``, each row's start (a JSON list; README,
"Problems"): its rollouts start there (:attr:`SpecSet.x0`).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any, NamedTuple, Sequence

import numpy as np
import pandas as pd
import torch

import stl
from control.problem import ControlProblem
from specs import sampler, templates
from specs.spec import Spec, spec_list


@dataclass(frozen=True)
class SpecSet:
    """Specifications to evaluate on: parallel lists, plus the optional type/group columns."""

    formulas: tuple[stl.Formula, ...]
    regions: tuple[dict[str, tuple[float, float, float, float]], ...]
    frame: pd.DataFrame
    x0: np.ndarray | None = None
    """(N, n) float64 each row's start (the ``x0`` column), or None: the system's x0 for all"""

    def __len__(self) -> int:
        return len(self.formulas)

    @cached_property
    def specs(self) -> tuple[Spec, ...]:
        """The rows as :class:`~specs.spec.Spec` values, each with its start where the set has an ``x0``."""
        return tuple(spec_list(self.formulas, self.regions, self.x0))

    def take(self, indices: Any) -> "SpecSet":
        """The specs at these positions, in this order."""
        idx = [int(i) for i in indices]
        return SpecSet(tuple(self.formulas[i] for i in idx), tuple(self.regions[i] for i in idx),
                       self.frame.iloc[idx].reset_index(drop=True), None if self.x0 is None else self.x0[idx])


def load_specs(path: str | Path, limit: int | None = None, state_dim: int | None = None) -> SpecSet:
    """A dataset file (Parquet, or CSV) with at least ``formula`` and ``regions`` columns.

    Every row must hold formula text, a regions map (JSON text or a mapping) naming every
    region its formula uses, and text in ``type`` when that column is present. An ``x0`` column
    gives each row's start: a JSON list (or a list) of finite numbers, as many in every row
    (``state_dim`` of them, when given).
    """
    p = Path(path)
    try:
        text_columns = {"formula": str, "regions": str, "type": str}  # CSV: no guessing 'true' -> True
        df = pd.read_csv(p, dtype=text_columns) if p.suffix.lower() == ".csv" else pd.read_parquet(p)
    except FileNotFoundError:
        raise ValueError(f"dataset {p} does not exist") from None
    except Exception as e:  # pyarrow / pandas raise many kinds for a corrupt file
        raise ValueError(f"cannot read dataset {p}: {type(e).__name__}: {e}") from None
    missing = {"formula", "regions"} - set(df.columns)
    if missing:
        raise ValueError(f"dataset {p} lacks the column(s) {sorted(missing)}")
    if limit is not None:
        df = df.head(limit)
    if len(df) == 0:
        raise ValueError(f"dataset {p} has no specifications")
    formulas, regions = [], []
    types = df["type"] if "type" in df else None
    for i, row in enumerate(df.itertuples(index=False), start=1):
        try:
            spec = Spec.from_row(row.formula, row.regions)
            regions.append(spec.regions_dict)
            formulas.append(spec.formula)
            if types is not None and not isinstance(types.iloc[i - 1], str):
                raise ValueError(f"type must be text, got {type(types.iloc[i - 1]).__name__}")
        except (ValueError, TypeError) as e:
            raise ValueError(f"dataset {p}, row {i}: {e}") from None
    x0 = _starts(p, df["x0"], state_dim) if "x0" in df else None
    return SpecSet(tuple(formulas), tuple(regions), df.reset_index(drop=True), x0)


def _starts(p: Path, column: pd.Series, state_dim: int | None) -> np.ndarray:
    """(N, n) the ``x0`` column's starts; ValueError naming the file and the row."""
    rows: list[np.ndarray] = []
    for i, value in enumerate(column, start=1):
        try:
            value = json.loads(value) if isinstance(value, str) else value
            arr = np.asarray(value) if isinstance(value, (list, tuple, np.ndarray)) else np.zeros((0, 0))
        except (TypeError, ValueError):
            arr = np.zeros((0, 0))
        n = state_dim if state_dim is not None else (len(rows[0]) if rows else None)
        if arr.ndim != 1 or arr.dtype.kind not in "iuf" or not np.isfinite(arr).all() or not arr.size \
                or (n is not None and arr.size != n):
            want = f"{n} finite numbers" if n is not None else "a list of finite numbers"
            raise ValueError(f"dataset {p}, row {i}: x0 must be {want} (a JSON list, one per state component), "
                             f"got {str(value)[:60]}")
        rows.append(arr.astype(np.float64))
    return np.stack(rows)


def check_starts(specs: SpecSet, problem: ControlProblem, where: str = "the dataset") -> None:
    """Whether a set's own starts suit a controller for ``problem``: each has one entry per state
    component; a problem without a start distribution was trained from ``system.x0`` alone, so
    rows that start elsewhere are refused (rows at ``system.x0`` are as good as none)."""
    if specs.x0 is None:
        return
    n = problem.system.state_dim
    if specs.x0.shape[1] != n:
        raise ValueError(f"{where} gives x0 with {specs.x0.shape[1]} entries; the controller's "
                         f"{problem.system.kind} has {n} state components")
    if problem.start is None:
        off = np.flatnonzero(np.any(specs.x0 != np.asarray(problem.system.x0, np.float64), axis=1))
        if off.size:
            raise ValueError(f"{where} gives each row its own x0 (row {off[0] + 1}: {specs.x0[off[0]].tolist()}), but "
                             f"the controller's problem has no start distribution: it was trained from x0 = "
                             f"{list(problem.system.x0)} only; use a controller trained for the set's problem")


class Demonstrations(NamedTuple):
    """Oracle demonstrations: specs, controls (N, T, m) and states (N, T+1, n), float32 tensors."""

    specs: SpecSet
    controls: torch.Tensor
    states: torch.Tensor


def load_demonstrations(path: str | Path, device: str = "cpu", problem: ControlProblem = ControlProblem()) -> Demonstrations:
    """Certified specs with the oracle's controls and states, each checked for shape and NaN."""
    specs = load_specs(path)
    if "controls" not in specs.frame or "states" not in specs.frame:
        raise ValueError(f"demonstrations {path} need controls and states columns")
    shapes = {"controls": (problem.T, problem.system.control_dim),
              "states": (problem.T + 1, problem.system.state_dim)}
    out = {}
    for column, shape in shapes.items():
        rows = []
        for i, value in enumerate(specs.frame[column], start=1):
            try:
                value = json.loads(value) if isinstance(value, str) else value  # CSV holds JSON text
                arr = np.array([np.asarray(r) for r in value])
            except (TypeError, ValueError):
                arr = np.zeros(0)
            if arr.shape != shape or arr.dtype.kind not in "iuf" or not np.isfinite(arr).all():
                raise ValueError(f"demonstrations {path}, row {i}: {column} must be "
                                 f"{shape[0]} x {shape[1]} finite numbers")
            rows.append(arr.astype(np.float64))
        out[column] = torch.tensor(np.stack(rows), dtype=torch.float32, device=device)
    return Demonstrations(specs, out["controls"], out["states"])


def pool_by_variant(path: str | Path, variants: "Sequence[templates.Variant]") -> "dict[str, list[sampler.Specification]]":
    """The feasible rows of a certified dataset as Specifications, by variant id (TrainConfig.train_pool);
    every variant of ``variants`` must have one."""
    specs = load_specs(path)
    frame = specs.frame
    if "variant" not in frame:
        raise ValueError(f"training pool {path} needs a variant column (a `study dataset` output)")
    feasible = frame["status"] == "feasible" if "status" in frame else np.ones(len(frame), bool)
    pool: dict[str, list[sampler.Specification]] = {}
    for i in np.flatnonzero(np.asarray(feasible)):
        v = str(frame["variant"].iloc[i])
        spec = sampler.specification(specs.formulas[i], specs.regions[i], variant=v)
        if specs.x0 is not None:  # the pair's start (read only by a run whose specs carry their own)
            spec = dataclasses.replace(spec, x0=tuple(float(c) for c in specs.x0[i]))
        pool.setdefault(v, []).append(spec)
    missing = [v.id for v in variants if v.id not in pool]
    if missing:
        raise ValueError(f"training pool {path} has no feasible spec of {len(missing)} variant(s), "
                         f"e.g. {', '.join(missing[:3])}")
    return pool
