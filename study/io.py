"""Reading user files: trajectories (CSV), regions and problems (JSON). Errors are ValueError."""

from __future__ import annotations

import csv
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from stl.regions import regions_from_json
from stl.shapes import Region


def finite_json(obj: Any) -> Any:
    """``obj`` with every non-finite float (NaN, +-inf, numpy's too) replaced by None, for JSON
    output: ``json.dumps(finite_json(x), allow_nan=False)`` is always valid JSON."""
    if isinstance(obj, dict):
        return {k: finite_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite_json(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return finite_json(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def json_line(payload: Any) -> str:
    """A command's ``--json`` output: one JSON object, non-finite numbers as ``null``."""
    return json.dumps(finite_json(payload), allow_nan=False)


def read_regions(path: str | Path) -> dict[str, Region]:
    """A regions file: JSON object ``{"A": [x0, x1, y0, y1], "C": {"circle": [cx, cy, r]}, ...}``."""
    p = Path(path)
    try:
        text = p.read_text()
    except (OSError, ValueError) as e:  # ValueError: a NUL in the path, or bytes that are not UTF-8
        raise ValueError(f"cannot read regions file {p}: {getattr(e, 'strerror', None) or e}") from None
    try:
        regions = regions_from_json(text)
    except ValueError as e:
        raise ValueError(f"regions file {p}: {e}") from None
    from stl.parser import is_name

    bad = next((k for k in regions if not is_name(k)), None)
    if bad is not None:
        raise ValueError(f"regions file {p}: region name {bad!r} cannot appear in a formula (in(NAME): letters, "
                         f"digits and _, not starting with a digit)")
    return regions


def read_trajectory(path: str | Path) -> np.ndarray:
    """A trajectory CSV: one row per time step, one column per state component.

    A first row with no number in it is taken as a header; a first row that mixes numbers
    and text is an error, not a header (dropping it would shift the trajectory by one step).
    Returns (T+1, n) float64.
    """
    p = Path(path)
    try:
        with p.open(newline="") as fh:
            rows = [r for r in csv.reader(fh) if r and any(c.strip() for c in r)]
    except (csv.Error, UnicodeDecodeError) as e:
        raise ValueError(f"trajectory file {p} is not a readable CSV: {e}") from None
    except (OSError, ValueError) as e:  # ValueError: a NUL in the path
        raise ValueError(f"cannot read trajectory file {p}: {getattr(e, 'strerror', None) or e}") from None
    if rows and not any(_is_number(c) for c in rows[0]):
        rows = rows[1:]
    if not rows:
        raise ValueError(f"trajectory file {p} has no data rows")
    width = len(rows[0])
    values: list[list[float]] = []
    for i, row in enumerate(rows, start=1):
        if len(row) != width:
            raise ValueError(f"trajectory file {p}: data row {i} has {len(row)} columns, expected {width}")
        try:
            vals = [float(c) for c in row]
        except ValueError:
            raise ValueError(f"trajectory file {p}: data row {i} has a value that is not a number: {row}") from None
        if not all(math.isfinite(v) for v in vals):
            raise ValueError(f"trajectory file {p}: data row {i} has NaN or infinite values")
        values.append(vals)
    return np.asarray(values, dtype=np.float64)


def _is_number(cell: str) -> bool:
    try:
        float(cell)
    except ValueError:
        return False
    return True


def read_problem(path: str | Path) -> Any:
    """A problem file (README, "Problems"; every field: docs/cli.md, "Problem files in full") as a :class:`control.problem.ControlProblem`."""
    from control.files import load_problem

    return load_problem(path)


#: the repository's root (the package is installed in place: ``pip install -e .``)
REPO_ROOT = Path(__file__).resolve().parents[1]


def repo_path(path: str | Path) -> Path:
    """One of the repository's own files (``data/dev.parquet``), wherever the command runs: as
    given when the current directory is the repository's root (so runs record the same text as
    ever), else absolute."""
    p = Path(path)
    try:
        at_root = Path.cwd().resolve() == REPO_ROOT
    except OSError:  # the current directory was removed
        at_root = False
    return p if at_root or p.is_absolute() else REPO_ROOT / p


def problem_data_path(problem_file: str | None, path: str) -> str:
    """Where a set goes by default, in the repository's data/ wherever the command runs: ``path``
    for the paper's problem, ``data/STEM/NAME`` for a problem file (so the paper's sets in data/
    are never overwritten)."""
    return str(repo_path(Path("data") / Path(problem_file).stem / Path(path).name if problem_file else path))


def check_dataset_problem(path: str | Path, problem: Any) -> None:
    """A set made by ``study dataset`` records its problem in the manifest beside it: ValueError
    unless it is ``problem``. (A set without a manifest is checked spec by spec: horizon, components.)"""
    from control.files import describe
    from oracle.dataset import problem_record

    p = Path(path)
    manifest = p.with_name(p.stem.removesuffix(".attempts") + ".manifest.json")
    try:
        recorded = json.loads(manifest.read_text())["settings"]["problem"]
    except (OSError, ValueError, KeyError, TypeError):
        return
    if recorded != json.loads(json.dumps(problem_record(problem))):
        raise ValueError(f"dataset {p} was made for another problem than the controller's, {describe(problem)} "
                         f"(see {manifest.name}); evaluate on a set made for it (study dataset --problem)")


def check_dataset_manifest(path: str | Path) -> None:
    """A set that ``study dataset`` made has a manifest beside it with the file's sha256: ValueError
    naming the file when it no longer matches (truncated or changed since). A file its manifest
    does not list, or one without a manifest, is not checked here."""
    from oracle.dataset import sha256

    p = Path(path)
    manifest = p.with_name(p.stem.removesuffix(".attempts") + ".manifest.json")
    try:
        files = json.loads(manifest.read_text())["files"]
        digest = next(e["sha256"] for e in files.values() if isinstance(e, dict) and e.get("path") == p.name)
    except (OSError, ValueError, KeyError, TypeError, AttributeError, StopIteration):
        return
    if p.is_file() and sha256(p) != digest:
        raise ValueError(f"dataset {p} does not match its manifest {manifest.name} (its sha256 differs: "
                         f"truncated or changed since it was made); make it again with study dataset")


def check_specs_fit(specs: Any, problem: Any, path: str | Path) -> None:
    """Every spec of a dataset within the problem: its horizon at most T. ValueError naming the
    file and the row (numbered from 1 over the data rows, as :func:`neural.data.load_specs` does)."""
    for i, phi in enumerate(specs.formulas, start=1):
        try:
            problem.check_horizon(phi)
        except ValueError as e:
            raise ValueError(f"dataset {path}, row {i}: {e}") from None


def demonstrations(per_group: int, workers: int | None, quiet: bool, problem: Any = None,
                    folder: Path = Path("data")) -> str:
    """Certified training specifications with the oracle's controls (seed 1, apart from the test sets)."""
    from control.problem import ControlProblem
    from infra.provenance import stdout_to_stderr
    from oracle.dataset import DatasetConfig, generate

    out = folder / f"train_demos_{per_group}"
    print(f"study train: the oracle's demonstrations ({per_group} per type, seed 1) go to {out}.parquet "
          f"(a complete set there is reused)", file=sys.stderr, flush=True)
    with stdout_to_stderr():
        generate(DatasetConfig(groups="main", per_group=per_group, seed=1), out, workers=workers, progress=not quiet,
                 problem=problem or ControlProblem())
    return str(out.with_suffix(".parquet"))
