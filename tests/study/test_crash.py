"""SIGKILL at random moments, then rerun: the results equal an uninterrupted run's.

Each command runs as a real subprocess in its own session; the kill goes to the whole
process group (workers included), at moments drawn from a seeded generator over the
uninterrupted run's duration. After each kill every file the command left must be
readable, and the rerun must finish with identical results.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable

import numpy as np
import pandas as pd
import pytest
import torch

pytestmark = pytest.mark.crash  # minutes of subprocesses: `make test-long` or `-m crash`

STUDY = [sys.executable, "-m", "study.cli"]
ROOT = Path(__file__).resolve().parents[2]
KILLS = 2  # moments per command (random points of progress, plus a random delay)
RNG = np.random.default_rng(20261212)
SURVIVED: list[str] = []


def _run(args: list[str]) -> float:
    t = time.perf_counter()
    proc = subprocess.run([*STUDY, *args], capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return time.perf_counter() - t


def _kill_when(args: list[str], ready: Callable[[], bool], jitter: float) -> bool:
    """Start the command; once ``ready()`` holds, wait ``jitter`` s and SIGKILL its process group.

    Returns False when the command ended before it could be killed.
    """
    proc = subprocess.Popen([*STUDY, *args], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=ROOT,
                            start_new_session=True)
    deadline = time.monotonic() + 300
    while proc.poll() is None and not ready() and time.monotonic() < deadline:
        time.sleep(0.02)
    time.sleep(jitter)
    if proc.poll() is not None:
        return False
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    return True


def _lines(path: Path) -> int:
    try:
        return path.read_bytes().count(b"\n")
    except FileNotFoundError:
        return 0


def _readable(directory: Path) -> None:
    """Every visible file a killed command left can be read: no half-written outputs."""
    for f in directory.rglob("*"):
        if not f.is_file() or f.name.startswith("."):
            continue
        if f.suffix == ".parquet":
            pd.read_parquet(f)
        elif f.suffix == ".json":
            json.loads(f.read_text())
        elif f.suffix == ".pt":
            torch.load(f, weights_only=True)
        elif f.suffix == ".csv":
            pd.read_csv(f)


def _frames(out: Path) -> list[pd.DataFrame]:
    drop = ["solve_time_s"]  # wall time is the only thing allowed to differ
    return [pd.read_parquet(out.with_suffix(".parquet")).drop(columns=drop),
            pd.read_parquet(out.with_name(out.name + ".attempts.parquet")).drop(columns=drop)]


def test_dataset_survives_sigkill(tmp_path: Path) -> None:
    args = ["dataset", "--set", "extra", "--per-group", "2", "--seed", "7", "--workers", "2"]
    ref = tmp_path / "ref" / "set"
    _run([*args, "--out", str(ref)])
    attempts = len(_frames(ref)[1])
    for i in range(KILLS):
        out = tmp_path / f"kill{i}" / "set"
        after = int(RNG.integers(0, attempts))  # journal lines (finished attempts) before the kill
        jitter = float(RNG.uniform(0, 0.3))
        journal = out.with_name(f".{out.name}.journal.jsonl")
        killed = _kill_when([*args, "--out", str(out)], lambda: _lines(journal) > after, jitter)
        _readable(out.parent)
        _run([*args, "--out", str(out)])
        for a, b in zip(_frames(ref), _frames(out)):
            pd.testing.assert_frame_equal(a, b)
        assert not list(out.parent.glob(".*.tmp"))
        SURVIVED.append(f"dataset after {after} attempts +{jitter:.2f}s" + ("" if killed else " (ended first)"))


def _weights(path: Path) -> dict[str, torch.Tensor]:
    return torch.load(path, weights_only=True)["weights"]


def test_train_survives_sigkill(tmp_path: Path) -> None:
    args = ["train", "--model", "gnn_attn", "--iterations", "60", "--eval-every", "7", "--checkpoint-every", "10",
            "--eval-set", str(ROOT / "data" / "dev.parquet")]
    ref = tmp_path / "ref"
    _run([*args, "--out", str(ref)])
    want = _weights(ref / "checkpoint.pt")
    log_ref = pd.read_csv(ref / "log.csv").drop(columns=["wall_s"])
    for i in range(KILLS):
        out = tmp_path / f"kill{i}"
        after = int(RNG.integers(0, len(log_ref)))  # evaluations logged before the kill
        jitter = float(RNG.uniform(0, 0.3))
        killed = _kill_when([*args, "--out", str(out)], lambda: _lines(out / "log.csv") > after, jitter)
        _readable(out)
        _run([*args, "--out", str(out)])
        got = _weights(out / "checkpoint.pt")
        assert all(torch.equal(want[k], got[k]) for k in want)
        pd.testing.assert_frame_equal(log_ref, pd.read_csv(out / "log.csv").drop(columns=["wall_s"]))
        assert not list(out.glob(".*.tmp"))
        SURVIVED.append(f"train after {after} evaluations +{jitter:.2f}s" + ("" if killed else " (ended first)"))


STAGE_FILES = ["runs/seq_attn_paper_s0/log.csv", "runs/tree_paper_s0/checkpoint.pt", "train.done.json",
               "evaluate.done.json", "gallery.png", "extras.done.json"]


@pytest.mark.slow
def test_run_survives_sigkill(tmp_path: Path) -> None:
    args = ["run", "--preset", "tiny"]
    ref = tmp_path / "ref"
    _run([*args, "--out", str(ref)])
    _readable(ref)  # an uninterrupted run's outputs first: an empty table still has its header
    tables = ["table_ii.csv", "table_vii.csv", "table_vi.csv"]
    for i, name in enumerate(RNG.choice(STAGE_FILES, size=3, replace=False)):
        out = tmp_path / f"kill{i}"
        jitter = float(RNG.uniform(0, 0.5))
        killed = _kill_when([*args, "--out", str(out)], lambda: (out / name).exists(), jitter)
        _readable(out)
        _run([*args, "--out", str(out)])
        pd.testing.assert_frame_equal(pd.read_parquet(ref / "evaluations.parquet"),
                                      pd.read_parquet(out / "evaluations.parquet"))
        for t in tables:
            pd.testing.assert_frame_equal(pd.read_csv(ref / t), pd.read_csv(out / t))
        assert not list(out.rglob(".*.tmp"))
        SURVIVED.append(f"run once {name} existed +{jitter:.2f}s" + ("" if killed else " (ended first)"))


def teardown_module() -> None:
    print(f"\nkills survived: {len(SURVIVED)}: {', '.join(SURVIVED)}")
