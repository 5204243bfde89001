"""The groups a certified set is drawn in: the paper's (Table VII's 19 types, T'1-T'3) or the
TeLoGraF form's four families (:mod:`specs.telograf`)."""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

from specs import paper_tables, telograf, templates, type_keys


@dataclass(frozen=True)
class Group:
    """A stratum of the test set: a name and the structure variants it samples from."""

    name: str
    variant_ids: tuple[str, ...]


#: A group's variant id for a TeLoGraF family: this prefix, then the family's name.
TELOGRAF = "telograf:"


@lru_cache(maxsize=None)
def paper_groups(which: str) -> tuple[Group, ...]:
    """``'main'``: the 19 types of T1-T4 (Table VII rows); ``'extra'``: T'1-T'3; ``'all'``: both;
    ``'telograf'``: the TeLoGraF form's four families (:mod:`specs.telograf`)."""
    if which == "telograf":
        return tuple(Group(f, (f"{TELOGRAF}{f}",)) for f in telograf.FAMILIES)
    if which not in ("main", "extra", "all"):
        raise ValueError(f"unknown group set {which!r}; choose main, extra, all or telograf")
    out: list[Group] = []
    if which in ("main", "all"):
        by_row: dict[int, list[str]] = {}
        for v in templates.variants(templates.TRAIN_TEMPLATES):
            by_row.setdefault(paper_tables.paper_type(type_keys.variant_key(v)).row, []).append(v.id)
        out += [Group(f"row{row:02d}", tuple(ids)) for row, ids in sorted(by_row.items())]
    if which in ("extra", "all"):
        out += [Group(t, tuple(v.id for v in templates.variants((t,)))) for t in templates.EXTRA_TEMPLATES]
    return tuple(out)
