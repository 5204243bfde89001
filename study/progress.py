"""Progress of training runs that work elsewhere (processes, Ray): read from their logs, shown here.

Each run appends a row to its ``log.csv`` at every evaluation (``neural.train``), a schedule's runs
under ``phases/*/``. :class:`TrainingProgress` polls those files from a thread and prints one line:
runs done of total, iterations across runs, and an estimate of the time left at the rate so far.
On a terminal the line is rewritten in place every few seconds; elsewhere (a log file) a new line
is printed at most every ``log_interval`` seconds, and only when it changed.
"""

from __future__ import annotations

import csv
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence, TextIO


@dataclass(frozen=True)
class RunTarget:
    """A run directory and the iterations (imitation and robustness) it runs in all."""

    run_dir: Path
    total: int


def _log_iterations(log: Path) -> int:
    """Iterations a log records: each phase's last logged iteration, summed (0 for no log)."""
    last: dict[str, int] = {}
    try:
        with log.open(newline="") as fh:
            for row in csv.DictReader(fh):
                try:
                    last[row["phase"]] = max(last.get(row["phase"], 0), int(row["iteration"]))
                except (KeyError, TypeError, ValueError):  # a row cut off while it is written
                    continue
    except OSError:
        return 0
    return sum(last.values())


def iterations_done(run_dir: Path) -> int:
    """Iterations a run directory's logs record (a schedule's: every phase's)."""
    phases = run_dir / "phases"
    if phases.is_dir():
        return sum(_log_iterations(log) for log in sorted(phases.glob("*/log.csv")))
    return _log_iterations(run_dir / "log.csv")


def progress_line(targets: Sequence[RunTarget], elapsed: float, done: Sequence[int] | None = None) -> str:
    """``training: R/N runs done, I/J iterations (P%), ~M min left`` (``done``: each run's iterations,
    read from the logs when not given)."""
    done = [iterations_done(t.run_dir) for t in targets] if done is None else done
    capped = [min(d, t.total) for d, t in zip(done, targets)]
    finished = sum(d >= t.total for d, t in zip(capped, targets))
    total, now = sum(t.total for t in targets), sum(capped)
    line = f"training: {finished}/{len(targets)} runs done, {now}/{total} iterations ({100 * now / max(total, 1):.0f}%)"
    if 0 < now < total and elapsed > 0:
        left = elapsed * (total - now) / now
        line += f", ~{left / 60:.0f} min left" if left >= 90 else f", ~{left:.0f} s left"
    return line


class TrainingProgress:
    """While it is entered, a thread prints :func:`progress_line` for ``targets`` to ``stream``."""

    def __init__(self, targets: Sequence[RunTarget], stream: TextIO | None = None, interval: float = 2.0,
                 log_interval: float = 60.0, clock: Callable[[], float] = time.monotonic) -> None:
        self.targets, self.stream = list(targets), stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.interval = interval
        self.log_interval, self.clock = log_interval, clock
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="training-progress", daemon=True)
        self._last_line, self._last_print = "", -float("inf")

    def __enter__(self) -> "TrainingProgress":
        self.t0 = self.clock()
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()
        self._show(final=True)
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()

    def _loop(self) -> None:
        while not self._stop.wait(self.interval):
            self._show(final=False)

    def _show(self, final: bool) -> None:
        now = self.clock()
        line = progress_line(self.targets, now - self.t0)
        if self.tty:
            self.stream.write("\r  " + line.ljust(len(self._last_line)))
        elif line != self._last_line and (final or now - self._last_print >= self.log_interval):
            self.stream.write("  " + line + "\n")
            self._last_print = now
        else:
            return
        self._last_line = line
        self.stream.flush()
