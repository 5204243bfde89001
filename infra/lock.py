"""One study process per output: an exclusive lock taken before anything is written there.

The lock is ``fcntl.flock`` on a small file (``DIR/.study.lock`` for a directory,
``PARENT/.NAME.lock`` for a path such as a dataset's, which has no directory of its own).
``flock`` belongs to the open file, so the kernel frees it when the process ends however it
ends (SIGKILL included): there is never a stale lock to clean up, and the file itself stays.
The holder writes its pid into the file so that the refusal can name it.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
from pathlib import Path
from typing import Iterator

from infra.provenance import writing

#: lock files this process holds (flock would refuse a second open of the same file here)
_HELD: set[Path] = set()


class OutputInUse(ValueError):
    """Another process holds the output's lock (a ValueError: the CLI's one-line exit 2)."""


def lock_path(output: str | Path, is_dir: bool) -> Path:
    """The lock file of ``output``: inside a directory, beside any other path."""
    out = Path(output)
    return out / ".study.lock" if is_dir else out.with_name(f".{out.name}.lock")


@contextlib.contextmanager
def output_lock(output: str | Path, is_dir: bool = True) -> Iterator[None]:
    """Hold ``output``'s lock meanwhile, or raise :class:`OutputInUse` at once (never waits).

    Re-entrant within a process: an inner ``output_lock`` of a held output does nothing.
    """
    path = lock_path(output, is_dir).resolve()
    if path in _HELD:
        yield
        return
    with writing(path):
        path.parent.mkdir(parents=True, exist_ok=True)
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as e:  # a read-only output: the write that follows reports it; lock what is there
            if e.errno not in (errno.EACCES, errno.EPERM, errno.EROFS) or not path.exists():
                raise
            fd = os.open(path, os.O_RDONLY)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            if e.errno not in (errno.EWOULDBLOCK, errno.EACCES):
                raise
            holder = _holder(path)
            raise OutputInUse(f"{output} is in use by another study process"
                              f"{f' (pid {holder})' if holder else ''}; wait for it to finish or use another "
                              f"--out") from None
        with contextlib.suppress(OSError):  # the pid is a courtesy: a read-only lock file still locks
            os.ftruncate(fd, 0)
            os.write(fd, f"{os.getpid()}\n".encode())
        _HELD.add(path)
        try:
            yield
        finally:
            _HELD.discard(path)
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)


def _holder(path: Path) -> int | None:
    """The pid the lock's holder wrote, if it can be read."""
    try:
        return int(path.read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return None
