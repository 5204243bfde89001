"""SIGTERM handled like Ctrl-C, and interrupts held back to a point where stopping is safe.

Signal handlers can only be set in the main thread; elsewhere (a thread, some executors'
workers) both context managers leave the handlers alone, and signals keep their usual effect.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from types import FrameType
from typing import Any, Callable, Iterator


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised as a KeyboardInterrupt so that the cleanup of an interrupt runs for it too."""


def _raise_terminated(signum: int, frame: FrameType | None) -> None:
    raise Terminated()


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


@contextlib.contextmanager
def terminate_as_interrupt() -> Iterator[None]:
    """Within the block SIGTERM raises :class:`Terminated`; the previous handler is restored after."""
    if not _main_thread():
        yield
        return
    old = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


@contextlib.contextmanager
def deferred_interrupts() -> Iterator[Callable[[], bool]]:
    """Within the block SIGINT and SIGTERM only record themselves; the block polls the function it
    gets (True once one came) at its safe points and ends early there. On leaving the block the
    handlers are restored and a recorded signal is raised again, so it then has its usual effect
    (KeyboardInterrupt, :class:`Terminated`, or the process's end). A second signal while one is
    recorded takes effect at once: the way out of a block that never reaches a safe point."""
    if not _main_thread():
        yield lambda: False
        return
    pending: list[int] = []
    old: dict[int, Any] = {}

    def restore() -> None:
        for sig, handler in old.items():
            signal.signal(sig, handler)
        old.clear()

    def record(signum: int, frame: FrameType | None) -> None:
        if pending:  # the second: stop now
            restore()
            signal.raise_signal(signum)
            return
        pending.append(signum)

    for sig in (signal.SIGINT, signal.SIGTERM):
        current = signal.getsignal(sig)
        if current is not signal.SIG_IGN and current is not None:
            old[sig] = signal.signal(sig, record)
    try:
        yield lambda: bool(pending)
    except BaseException:  # an error, or the second signal's KeyboardInterrupt: already on its way out
        restore()
        raise
    restore()
    if pending:  # also when a library swallowed the second one's KeyboardInterrupt
        signal.raise_signal(pending[0])
