"""A dataset run's journal and scheduling (:mod:`oracle.dataset`): every finished attempt as one
JSON line (so a killed run resumes), each group's finished prefix, the round-robin hand-out of
attempts, and the serial and pooled loops that run them."""

from __future__ import annotations

import json
import math
import os
from concurrent.futures import FIRST_COMPLETED, Executor, Future, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from infra.provenance import writing
from infra.signals import deferred_interrupts
from oracle.result import OracleStatus

Record = dict[str, Any]
Key = tuple[int, int]  # (group index, attempt)


def read_journal(path: Path, settings: dict[str, Any]) -> dict[tuple[int, int], dict[str, Any]]:
    done: dict[tuple[int, int], dict[str, Any]] = {}
    if not path.exists():
        return done
    with path.open() as fh:
        lines = fh.read().split("\n")
    try:
        header = json.loads(lines[0])
    except json.JSONDecodeError:
        raise ValueError(f"journal {path} is corrupt (bad header); delete it to start over") from None
    if header.get("settings") != settings:
        raise ValueError(f"journal {path} was written with other settings; delete it or use another --out")
    for line in lines[1:]:
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue  # a line cut by a kill: that attempt is simply redone
        done[(int(rec["group_index"]), int(rec["attempt"]))] = rec
    return done


class Journal:
    """The journal file, opened for appending (its first line: the settings)."""

    def __init__(self, path: Path, settings: dict[str, Any]) -> None:
        self.path = path
        with writing(path):  # a read-only or full output: one line naming the journal
            path.parent.mkdir(parents=True, exist_ok=True)
            new = not path.exists()
            self.fh = path.open("a")
            if new:
                self.write({"settings": settings})
            else:
                self.fh.write("\n")  # end a line a kill may have cut short

    def write(self, obj: dict[str, Any]) -> None:
        with writing(self.path):  # a line cut by a full disk is skipped on resume, as a killed run's
            self.fh.write(json.dumps(obj) + "\n")
            self.fh.flush()
            os.fsync(self.fh.fileno())

    def close(self) -> None:
        self.fh.close()


@dataclass
class GroupState:
    """One group's progress."""

    kept: int = 0  # certified within the contiguous finished prefix
    prefix: int = 0  # attempts 0..prefix-1 are finished
    scheduled: int = 0  # attempts 0..scheduled-1 have been handed out

    def advance(self, done: dict[tuple[int, int], dict[str, Any]], g: int, need: int) -> None:
        while self.kept < need and (g, self.prefix) in done:
            if done[(g, self.prefix)]["status"] == OracleStatus.FEASIBLE.value:
                self.kept += 1
            self.prefix += 1


class Schedule:
    """Which attempts are finished (``done``), each group's progress, and the hand-out of the rest."""

    def __init__(self, n_groups: int, per_group: int, cap: int, done: dict[Key, Record]) -> None:
        self.per_group, self.cap, self.done = per_group, cap, done
        self.states = [GroupState() for _ in range(n_groups)]
        for g, st in enumerate(self.states):
            st.advance(done, g, per_group)
            st.scheduled = st.prefix

    @property
    def kept(self) -> int:
        return sum(st.kept for st in self.states)

    def open_groups(self) -> list[int]:
        return [g for g, st in enumerate(self.states) if st.kept < self.per_group and st.prefix < self.cap]

    def next_tasks(self, limit: int) -> list[Key]:
        """Hand out unfinished attempts round-robin over the groups still short."""
        tasks: list[Key] = []
        active = self.open_groups()
        while active and len(tasks) < limit:
            for g in list(active):
                st = self.states[g]
                while (g, st.scheduled) in self.done:
                    st.scheduled += 1
                # run ahead only by the attempts the group is expected to still need
                rate = (st.kept + 1) / (st.prefix + 2)
                allowed = math.ceil((self.per_group - st.kept) / rate)
                if st.scheduled >= self.cap or st.scheduled - st.prefix >= allowed:
                    active.remove(g)
                    continue
                tasks.append((g, st.scheduled))
                st.scheduled += 1
                if len(tasks) >= limit:
                    break
        return tasks

    def record(self, rec: Record) -> int:
        """A finished attempt; how many more certified specifications the prefixes keep now."""
        before = self.kept
        self.done[(int(rec["group_index"]), int(rec["attempt"]))] = rec
        for g, st in enumerate(self.states):
            st.advance(self.done, g, self.per_group)
        return self.kept - before


def run_serial(schedule: Schedule, run: Callable[[Key], Record], finish: Callable[[Record], None]) -> None:
    """The attempts one by one in this process. IPOPT turns a Ctrl-C inside a solve into a failed
    solve: signals are held to the end of the attempt, and no attempt a signal came during is
    finished (journaled; the rerun redoes it)."""
    with deferred_interrupts() as interrupted:
        while not interrupted():
            tasks = schedule.next_tasks(1)
            if not tasks:
                break
            rec = run(tasks[0])
            if not interrupted():
                finish(rec)


def run_pool(schedule: Schedule, pool: Executor, workers: int, submit: Callable[[Executor, Key], Future],
             finish: Callable[[Record], None]) -> None:
    """The attempts on ``pool``, ``2 * workers`` in flight. The workers ignore SIGINT (a solve it
    reached would be a wrong record): this process stops on it, and the attempts in flight are not
    finished."""
    pending: dict[Future, Key] = {}
    while True:
        for task in schedule.next_tasks(2 * workers - len(pending)):
            pending[submit(pool, task)] = task
        if not pending:
            break
        finished, _ = wait(pending, return_when=FIRST_COMPLETED)
        for fut in finished:
            del pending[fut]
            finish(fut.result())
