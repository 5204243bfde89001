"""Training progress read from the runs' logs: runs done, iterations across runs, time left."""

from __future__ import annotations

import io
import os
import time
from pathlib import Path

from study.progress import RunTarget, TrainingProgress, iterations_done, progress_line

HEADER = "phase,iteration,wall_s,loss\n"


def _log(path: Path, rows: list[tuple[str, int]], tail: str = "") -> None:
    """Write a log whole and rename it into place, as training writes its logs (``append_log_row``,
    ``trim_log``): the progress thread never reads a file truncated for rewriting."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(".log.csv.tmp")
    tmp.write_text(HEADER + "".join(f"{p},{i},0.1,1.0\n" for p, i in rows) + tail)
    os.replace(tmp, path)


def test_iterations_are_each_phases_last_logged_one_summed_over_a_schedules_phases(tmp_path: Path) -> None:
    _log(tmp_path / "a" / "log.csv", [("imitation", 50), ("imitation", 100), ("robustness", 30)], tail="robustness,4")
    assert iterations_done(tmp_path / "a") == 130  # the row cut off mid-write is not read as 4
    _log(tmp_path / "s" / "phases" / "1_im" / "log.csv", [("imitation", 20), ("robustness", 40)])
    _log(tmp_path / "s" / "phases" / "2_b40" / "log.csv", [("robustness", 10)])
    _log(tmp_path / "s" / "log.csv", [("robustness", 999)])  # the finished schedule's combined log: not counted twice
    assert iterations_done(tmp_path / "s") == 70
    assert iterations_done(tmp_path / "none") == 0


def test_the_line_counts_runs_and_iterations_and_estimates_the_time_left(tmp_path: Path) -> None:
    targets = [RunTarget(tmp_path / "a", 100), RunTarget(tmp_path / "b", 300)]
    assert progress_line(targets, 10.0, done=[0, 0]) == "training: 0/2 runs done, 0/400 iterations (0%)"
    assert progress_line(targets, 10.0, done=[100, 100]) == \
        "training: 1/2 runs done, 200/400 iterations (50%), ~10 s left"
    assert progress_line(targets, 600.0, done=[100, 50]).endswith("~17 min left")  # 600 s * 250 / 150
    assert progress_line(targets, 5.0, done=[150, 300]) == "training: 2/2 runs done, 400/400 iterations (100%)"


def test_in_a_log_file_a_line_is_printed_only_when_it_changed_and_at_the_end(tmp_path: Path) -> None:
    stream = io.StringIO()
    target = RunTarget(tmp_path / "a", 10)
    with TrainingProgress([target], stream=stream, interval=0.01, log_interval=0.0):
        for i in (2, 2, 6):
            _log(tmp_path / "a" / "log.csv", [("robustness", i)])
            for _ in range(200):  # until the thread has seen it
                if f" {i}/10 " in stream.getvalue():
                    break
                time.sleep(0.01)
        _log(tmp_path / "a" / "log.csv", [("robustness", 10)])
    lines = stream.getvalue().splitlines()
    assert "\r" not in stream.getvalue() and len(lines) == len(set(lines))  # no repeats, no carriage returns
    assert lines[-1] == "  training: 1/1 runs done, 10/10 iterations (100%)"
    assert any(" 2/10 " in line for line in lines) and any(" 6/10 " in line for line in lines)
