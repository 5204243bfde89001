"""The output lock: exclusive across processes, re-entrant within one, freed when its holder dies."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from infra.lock import OutputInUse, lock_path, output_lock

ROOT = Path(__file__).resolve().parents[2]
HOLD = ("import sys; from infra.lock import output_lock\n"
        "with output_lock(sys.argv[1], is_dir=sys.argv[2] == 'dir'):\n"
        "    print('locked', flush=True); sys.stdin.read()\n")


def hold(output: Path, is_dir: bool = True) -> subprocess.Popen:
    """Another process holding ``output``'s lock until its stdin closes."""
    proc = subprocess.Popen([sys.executable, "-c", HOLD, str(output), "dir" if is_dir else "path"],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, cwd=ROOT,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert proc.stdout is not None and proc.stdout.readline() == "locked\n"
    return proc


def test_lock_files_sit_inside_a_directory_and_beside_a_path(tmp_path: Path) -> None:
    assert lock_path(tmp_path / "run", True) == tmp_path / "run" / ".study.lock"
    assert lock_path(tmp_path / "set", False) == tmp_path / ".set.lock"


def test_a_second_process_is_refused_with_the_holders_pid(tmp_path: Path) -> None:
    proc = hold(tmp_path / "set", is_dir=False)
    try:
        with pytest.raises(OutputInUse, match=rf"set is in use by another study process \(pid {proc.pid}\)"):
            with output_lock(tmp_path / "set", is_dir=False):
                pass
        with output_lock(tmp_path / "other", is_dir=False):  # another output is free
            pass
    finally:
        proc.communicate("")
    with output_lock(tmp_path / "set", is_dir=False):  # released when the holder ends
        pass


def test_a_killed_holder_frees_the_lock(tmp_path: Path) -> None:
    proc = hold(tmp_path / "run")
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    with output_lock(tmp_path / "run"):
        assert (tmp_path / "run" / ".study.lock").read_text().strip() == str(os.getpid())


def test_the_lock_is_reentrant_in_one_process(tmp_path: Path) -> None:
    with output_lock(tmp_path / "run"):
        with output_lock(tmp_path / "run"):
            pass
        proc = subprocess.run([sys.executable, "-c", HOLD, str(tmp_path / "run"), "dir"], input="",
                              capture_output=True, text=True, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
        assert proc.returncode == 1 and "OutputInUse" in proc.stderr  # still held after the inner one
