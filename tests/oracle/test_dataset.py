"""Certified test sets: deterministic whatever the workers, resumable, hash-checked."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest

import stl
from control.systems import Unicycle, rollout
from oracle.dataset import DatasetConfig, generate, load_manifest, paper_groups, run_attempt
from specs import templates

CFG = DatasetConfig(groups="extra", per_group=2, seed=7)


def _frames(out: Path) -> tuple[pd.DataFrame, pd.DataFrame]:
    drop = ["solve_time_s"]  # wall time is the only thing allowed to differ
    return (pd.read_parquet(out.with_suffix(".parquet")).drop(columns=drop),
            pd.read_parquet(out.with_name(out.name + ".attempts.parquet")).drop(columns=drop))


@pytest.fixture(scope="module")
def serial(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("serial") / "set"
    generate(CFG, out, workers=1, progress=False)
    return out


def test_groups_cover_the_paper_rows_and_templates() -> None:
    main = paper_groups("main")
    assert [g.name for g in main] == [f"row{i:02d}" for i in range(1, 20)]
    assert sorted(v for g in main for v in g.variant_ids) == sorted(v.id for v in templates.variants())
    assert [g.name for g in paper_groups("extra")] == list(templates.EXTRA_TEMPLATES)


def test_set_holds_certified_witnesses(serial: Path) -> None:
    specs, attempts = _frames(serial)
    manifest = load_manifest(serial)
    assert manifest["complete"] and len(specs) == 3 * CFG.per_group
    assert set(specs.status) == {"feasible"}
    assert len(attempts) == manifest["counts"]["attempts"] >= len(specs)
    for row in specs.itertuples(index=False):
        states = rollout(Unicycle(), [list(u) for u in row.controls])
        rho = stl.robustness(stl.parse(row.formula), states, json.loads(row.regions))
        assert rho > 0 and rho == pytest.approx(row.robustness, abs=1e-9)
        assert row.upper_bound >= row.robustness
    for g, info in manifest["groups"].items():
        assert info["certified"] == CFG.per_group
        assert info["feasibility_rate"] == pytest.approx(info["certified"] / info["attempts"])


@pytest.mark.slow  # worker processes; the default tier keeps test_attempt_depends_only_on_seed_group_and_index
def test_parallel_equals_serial(serial: Path, tmp_path: Path) -> None:
    out = tmp_path / "set"
    generate(CFG, out, workers=2, progress=False)
    for a, b in zip(_frames(serial), _frames(out)):
        pd.testing.assert_frame_equal(a, b)


def test_interrupted_and_resumed_equals_uninterrupted(serial: Path, tmp_path: Path) -> None:
    out = tmp_path / "set"
    seen = []

    def kill_after_three(rec: dict) -> None:
        seen.append(rec)
        if len(seen) == 3:
            raise KeyboardInterrupt  # stands in for a kill between two solves

    with pytest.raises(KeyboardInterrupt):
        generate(CFG, out, workers=1, progress=False, on_record=kill_after_three)
    journal = out.with_name(f".{out.name}.journal.jsonl")
    with journal.open("a") as fh:
        fh.write('{"group_index": 0, "attem')  # a line cut short by SIGKILL
    manifest = generate(CFG, out, workers=1, progress=False)
    assert manifest["generation"]["attempts_resumed_from_journal"] == 3
    for a, b in zip(_frames(serial), _frames(out)):
        pd.testing.assert_frame_equal(a, b)
    assert not journal.exists()  # a complete set needs no journal


def test_rerun_of_complete_set_is_a_no_op(serial: Path) -> None:
    before = serial.with_suffix(".parquet").stat().st_mtime_ns
    generate(CFG, serial, workers=1, progress=False)
    assert serial.with_suffix(".parquet").stat().st_mtime_ns == before


def test_truncated_file_is_refused(serial: Path, tmp_path: Path) -> None:
    import shutil

    copy = tmp_path / "set"
    for suffix in (".parquet", ".attempts.parquet", ".manifest.json"):
        shutil.copy(serial.parent / f"set{suffix}", tmp_path / f"set{suffix}")
    data = copy.with_suffix(".parquet")
    data.write_bytes(data.read_bytes()[:-10])
    with pytest.raises(ValueError, match="does not match its manifest"):
        load_manifest(copy)


def test_attempt_depends_only_on_seed_group_and_index() -> None:
    a, b = run_attempt(CFG, 1, 4), run_attempt(CFG, 1, 4)
    a.pop("solve_time_s"), b.pop("solve_time_s")
    assert a == b
    assert run_attempt(CFG, 1, 5)["formula"] != a["formula"] or run_attempt(CFG, 1, 5)["regions"] != a["regions"]
