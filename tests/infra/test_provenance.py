"""atomic_write under a full disk: the target is left as it was, the error names it."""

from __future__ import annotations

import errno
import os
from pathlib import Path

import pytest

from infra.provenance import WriteError, atomic_write, write_text, writing


def test_a_full_disk_leaves_the_old_file_and_names_the_target(tmp_path: Path) -> None:
    target = tmp_path / "report.md"
    write_text(target, "old\n")

    def full(p: Path) -> None:
        p.write_text("half")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    with pytest.raises(WriteError) as info:
        atomic_write(target, full)
    assert str(info.value) == f"cannot write {target}: No space left on device"
    assert info.value.errno == errno.ENOSPC and isinstance(info.value, OSError)
    assert target.read_text() == "old\n" and sorted(tmp_path.iterdir()) == [target]  # no temporary left


def test_writing_names_the_path_once() -> None:
    with pytest.raises(WriteError, match=r"^cannot write outer: Read-only file system$"):
        with writing("outer"), writing("inner"):
            raise WriteError("outer", OSError(errno.EROFS, os.strerror(errno.EROFS)))
    with pytest.raises(WriteError, match=r"^cannot write log.csv: Permission denied$"):
        with writing("log.csv"):
            raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), "log.csv")
