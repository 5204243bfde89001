"""Reading user files: trajectories (CSV) and regions (JSON). Errors are ValueError."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

from stl.syntax import Box, check_regions


def read_regions(path: str | Path) -> dict[str, Box]:
    """A regions file: JSON object ``{"A": [x0, x1, y0, y1], ...}``."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as e:
        raise ValueError(f"cannot read regions file {p}: {e.strerror or e}") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise ValueError(f"regions file {p} is not valid JSON: {e.msg} at line {e.lineno}") from None
    if not isinstance(data, dict):
        raise ValueError(f"regions file {p} must hold a JSON object {{\"A\": [x0, x1, y0, y1], ...}}")
    return check_regions(data)


def read_trajectory(path: str | Path) -> np.ndarray:
    """A trajectory CSV: one row per time step, one column per state component.

    A first row that is not all numbers is taken as a header. Returns (T+1, n) float64.
    """
    p = Path(path)
    try:
        with p.open(newline="") as fh:
            rows = [r for r in csv.reader(fh) if r and any(c.strip() for c in r)]
    except OSError as e:
        raise ValueError(f"cannot read trajectory file {p}: {e.strerror or e}") from None
    except (csv.Error, UnicodeDecodeError) as e:
        raise ValueError(f"trajectory file {p} is not a readable CSV: {e}") from None
    if rows and not _all_numbers(rows[0]):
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


def _all_numbers(row: list[str]) -> bool:
    try:
        [float(c) for c in row]
    except ValueError:
        return False
    return True
