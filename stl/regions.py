"""Regions maps: named regions of the plane that ``in(NAME)`` reads, checked and read from JSON.

A region is a box ``[x0, x1, y0, y1]`` or a circle ``{"circle": [cx, cy, r]}`` (:mod:`stl.shapes`).
"""

from __future__ import annotations

import json
from collections import abc
from typing import Any, Mapping, Sequence

from stl.measures import region_names
from stl.shapes import Region, check_region, region_json
from stl.syntax import Formula


def check_regions(regions: Mapping[str, Any] | None) -> dict[str, Region]:
    """Validate a regions map ``{name: (x0, x1, y0, y1) | {"circle": (cx, cy, r)} | Circle}``."""
    if regions is None:
        return {}
    if not isinstance(regions, abc.Mapping):  # collections.abc's: typing's isinstance is ~1 us slower
        raise ValueError(f"regions must be a mapping name -> [x0, x1, y0, y1] or {{\"circle\": [cx, cy, r]}}, "
                         f"got {type(regions).__name__}")
    return {str(k): check_region(v, f"region {k!r}") for k, v in regions.items()}


def regions_to_json(regions: Mapping[str, Region] | Sequence[tuple[str, Region]]) -> str:
    """Checked regions as the JSON text :func:`regions_from_json` reads back."""
    pairs = regions.items() if isinstance(regions, abc.Mapping) else regions
    return json.dumps({k: region_json(v) for k, v in pairs})


def regions_from_json(text: str) -> dict[str, Region]:
    """A regions map from JSON text ``{"A": [x0, x1, y0, y1], "C": {"circle": [cx, cy, r]}, ...}``;
    a name given twice is refused."""

    def unique(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for key, value in pairs:
            if key in out:
                raise ValueError(f"region {key!r} is given twice")
            out[key] = value
        return out

    try:
        data = json.loads(text, object_pairs_hook=unique)
    except json.JSONDecodeError as e:
        raise ValueError(f"regions are not valid JSON: {e.msg} at line {e.lineno}") from None
    # other ValueErrors (a name twice, an integer of more than 4300 digits) pass through
    if not isinstance(data, dict):
        raise ValueError('regions must be a JSON object {"A": [x0, x1, y0, y1], "C": {"circle": [cx, cy, r]}, ...}')
    return check_regions(data)


def regions_for(phi: Formula, regions: Mapping[str, Any] | None) -> dict[str, Region]:
    """Validate ``regions`` and check it names every region ``phi`` uses."""
    checked = check_regions(regions)
    missing = [n for n in region_names(phi) if n not in checked]
    if missing:
        known = ", ".join(sorted(checked)) or "none given"
        raise ValueError(f"unknown region {missing[0]!r} (regions: {known})")
    return checked
