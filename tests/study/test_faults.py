"""Faults through the CLI: a busy output, a full or read-only disk, SIGINT/SIGTERM, a lost Ray
worker, and corrupt inputs. Each gives one line on stderr and a documented exit status, leaves
its files valid, and the rerun of the same command gives what an undisturbed run gives.

Full disks are simulated in this process (the low-level write raises ENOSPC); a read-only
directory is chmod 0o555, and where that does not bind (root) the temporary file's creation
raises EACCES as it would. Signals and the busy-output race use real subprocesses (the crash
tier); the rest runs here in the default tier.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable, Iterator

import pandas as pd
import pytest
import torch

from neural.checkpoint import load_checkpoint
from oracle.dataset import load_manifest
from study.cli import main

ROOT = Path(__file__).resolve().parents[2]
STUDY = [sys.executable, "-m", "study.cli"]
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}
DEV = ROOT / "data" / "dev.parquet"
TRAIN = ["train", "--model", "seq_attn", "--encoder-hidden", "32", "--embed-dim", "16", "--seed", "1",
         "--eval-set", str(DEV), "--json"]
SHORT = [*TRAIN, "--iterations", "30", "--eval-every", "10", "--checkpoint-every", "10"]
DATASET = ["dataset", "--set", "extra", "--per-group", "1", "--seed", "7", "--workers", "1", "--json"]
ENOSPC = OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def _error(capsys: pytest.CaptureFixture[str]) -> str:
    """stderr's one line (asserting there is exactly one)."""
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.endswith("\n"), err
    return err.rstrip("\n")


def _weights(run: Path) -> dict[str, torch.Tensor]:
    return torch.load(run / "checkpoint.pt", weights_only=True)["weights"]


def _same_run(a: Path, b: Path) -> None:
    """Two training runs ended with equal weights and equal logs (wall time aside)."""
    wa, wb = _weights(a), _weights(b)
    assert wa.keys() == wb.keys() and all(torch.equal(wa[k], wb[k]) for k in wa)
    pd.testing.assert_frame_equal(pd.read_csv(a / "log.csv").drop(columns=["wall_s"]),
                                  pd.read_csv(b / "log.csv").drop(columns=["wall_s"]))


def _frames(out: Path) -> list[pd.DataFrame]:
    drop = ["solve_time_s"]  # wall time is the only thing allowed to differ
    return [pd.read_parquet(out.with_suffix(".parquet")).drop(columns=drop),
            pd.read_parquet(out.with_name(out.name + ".attempts.parquet")).drop(columns=drop)]


def _same_set(a: Path, b: Path) -> None:
    for fa, fb in zip(_frames(a), _frames(b)):
        pd.testing.assert_frame_equal(fa, fb)
    assert load_manifest(b)["complete"]


@pytest.fixture(scope="module")
def short_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An undisturbed 30-iteration run of SHORT."""
    out = tmp_path_factory.mktemp("ref") / "run"
    assert main([*SHORT, "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def small_set(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An undisturbed set of DATASET."""
    out = tmp_path_factory.mktemp("ref") / "set"
    assert main([*DATASET, "--out", str(out)]) == 0
    return out


# ------------------------------------------------------------ a busy output ----

HOLD = ("import sys; from infra.lock import output_lock\n"
        "with output_lock(sys.argv[1], is_dir=sys.argv[2] == 'dir'):\n"
        "    print('locked', flush=True); sys.stdin.read()\n")


@contextlib.contextmanager
def _held(output: Path, is_dir: bool) -> Iterator[int]:
    """Another process holds ``output``'s lock meanwhile; its pid."""
    proc = subprocess.Popen([sys.executable, "-c", HOLD, str(output), "dir" if is_dir else "path"],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, cwd=ROOT, env=ENV)
    try:
        assert proc.stdout is not None and proc.stdout.readline() == "locked\n"
        yield proc.pid
    finally:
        proc.communicate("")


@pytest.mark.parametrize("args, output, is_dir", [
    (DATASET, "set", False),
    (SHORT, "run", True),
    (["run", "--preset", "tiny", "--json"], "study", True),
], ids=["dataset", "train", "run"])
def test_a_busy_output_is_refused_with_one_line(args: list[str], output: str, is_dir: bool, tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / output
    with _held(out, is_dir) as pid:
        assert main([*args, "--out", str(out)]) == 2
        assert _error(capsys) == (f"study {args[0]}: {out} is in use by another study process (pid {pid}); "
                                  f"wait for it to finish or use another --out")
    assert not [f for f in (out if is_dir else tmp_path).iterdir() if not f.name.endswith(".lock")]


def _start(args: list[str]) -> subprocess.Popen:
    return subprocess.Popen([*STUDY, *args], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            cwd=ROOT, env=ENV, start_new_session=True)


def _wait_for(ready: Callable[[], bool], proc: subprocess.Popen, timeout: float = 120) -> None:
    deadline = time.monotonic() + timeout
    while not ready():
        assert proc.poll() is None, f"ended first: {proc.stderr.read() if proc.stderr else ''}"
        assert time.monotonic() < deadline
        time.sleep(0.02)


def _holds(lock: Path, proc: subprocess.Popen) -> Callable[[], bool]:
    return lambda: lock.exists() and lock.read_text().strip() == str(proc.pid)


@pytest.mark.crash
@pytest.mark.parametrize("kind", ["train", "dataset"])
def test_the_first_command_finishes_while_a_second_is_refused(kind: str, tmp_path: Path) -> None:
    if kind == "train":
        out, lock = tmp_path / "run", tmp_path / "run" / ".study.lock"
        args = [*TRAIN, "--iterations", "400", "--eval-every", "100", "--checkpoint-every", "100", "--out", str(out)]
    else:
        out, lock = tmp_path / "set", tmp_path / ".set.lock"
        args = [*DATASET, "--per-group", "3", "--out", str(out)]
    first = _start(args)
    _wait_for(_holds(lock, first), first)
    os.kill(first.pid, signal.SIGSTOP)  # the first holds its lock, stopped, until the second is done: no race
    try:
        second = subprocess.run([*STUDY, *args], capture_output=True, text=True, cwd=ROOT, env=ENV, timeout=120)
    finally:
        os.kill(first.pid, signal.SIGCONT)
    assert second.returncode == 2 and second.stderr.count("\n") == 1
    assert f"is in use by another study process (pid {first.pid})" in second.stderr
    assert first.wait(timeout=300) == 0, first.stderr.read() if first.stderr else ""
    if kind == "train":  # the first's outputs are whole
        _, payload = load_checkpoint(out / "checkpoint.pt")
        assert payload["state"]["iteration"] == 400
        assert list(pd.read_csv(out / "log.csv").iteration) == [100, 200, 300, 400]
    else:
        assert load_manifest(out)["complete"]


# ------------------------------------------------- a full or read-only disk ----

def _full_after(n: int, match: Callable[[Path], bool], on_self: bool = True) -> Callable:
    """A stand-in for a write method (of a Path, or taking the path first with ``on_self=False``):
    the (n+1)-th write to a matching path fails with ENOSPC."""
    calls: list[Path] = []

    def wrap(real: Callable) -> Callable:
        def write(self: object, *args: object, **kwargs: object) -> object:
            path = Path(self if on_self else args[0])  # type: ignore[arg-type]
            if match(path):
                calls.append(path)
                if len(calls) > n:
                    raise ENOSPC
            return real(self, *args, **kwargs)
        return write
    return wrap


def _temp_of(name: str) -> Callable[[Path], bool]:
    """Whether a path is atomic_write's temporary file for ``name``."""
    return lambda p: p.name.startswith(f".{name}.") and p.name.endswith(".tmp")


@contextlib.contextmanager
def _read_only(directory: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """``directory`` read-only meanwhile. chmod binds every user but root; for root the temporary
    file atomic_write creates there fails with EACCES instead, as chmod would make it."""
    directory.chmod(0o555)
    probe = directory / ".probe"
    try:
        probe.touch()
    except PermissionError:
        binds = True
    else:
        probe.unlink()
        binds = False
    try:
        with monkeypatch.context() as m:
            if not binds:
                real = tempfile.mkstemp

                def mkstemp(*args: object, dir: str | None = None, **kwargs: object) -> tuple[int, str]:
                    if dir is not None and Path(dir).resolve() == directory.resolve():
                        raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(dir))
                    return real(*args, dir=dir, **kwargs)  # type: ignore[call-overload]
                m.setattr(tempfile, "mkstemp", mkstemp)
            yield
    finally:
        directory.chmod(0o755)


def _partial_run(run: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> str:
    """SHORT into ``run`` with the disk full at its second checkpoint (iteration 20); the error line."""
    with monkeypatch.context() as m:
        m.setattr(Path, "write_bytes", _full_after(1, _temp_of("checkpoint.pt"))(Path.write_bytes))
        assert main([*SHORT, "--out", str(run)]) == 2
    line = _error(capsys)
    _, payload = load_checkpoint(run / "checkpoint.pt")  # the first checkpoint, whole
    assert payload["state"]["iteration"] == 10
    return line


def test_a_full_disk_at_a_checkpoint(short_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                     monkeypatch: pytest.MonkeyPatch) -> None:
    run = tmp_path / "run"
    line = _partial_run(run, capsys, monkeypatch)
    assert line == f"study train: cannot write {run / 'checkpoint.pt'}: No space left on device"
    assert not list(run.glob(".*.tmp"))
    assert main([*SHORT, "--out", str(run)]) == 0
    _same_run(short_run, run)


def test_a_read_only_run_directory(short_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                   monkeypatch: pytest.MonkeyPatch) -> None:
    run = tmp_path / "run"
    _partial_run(run, capsys, monkeypatch)
    with _read_only(run, monkeypatch):
        assert main([*SHORT, "--out", str(run)]) == 2
    # the first write of the resumed run: the log cut back to the checkpoint (its row 20 went past it)
    assert _error(capsys) == f"study train: cannot write {run / 'log.csv'}: Permission denied"
    _, payload = load_checkpoint(run / "checkpoint.pt")
    assert payload["state"]["iteration"] == 10
    assert main([*SHORT, "--out", str(run)]) == 0
    _same_run(short_run, run)


def _fsync_full_after(n: int) -> Callable[[int], None]:
    """A stand-in for os.fsync (only the dataset journal calls it): ENOSPC from the (n+1)-th call."""
    calls: list[int] = []
    real = os.fsync

    def fsync(fd: int) -> None:
        calls.append(fd)
        if len(calls) > n:
            raise ENOSPC
        real(fd)
    return fsync


def _journal(out: Path) -> Path:
    return out.with_name(f".{out.name}.journal.jsonl")


def test_a_full_disk_at_the_journal(small_set: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                    monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / "set"
    with monkeypatch.context() as m:  # the journal syncs each line: the header, attempt 1, then a full disk
        m.setattr(os, "fsync", _fsync_full_after(2))
        assert main([*DATASET, "--out", str(out)]) == 2
    assert _error(capsys) == f"study dataset: cannot write {_journal(out)}: No space left on device"
    assert not out.with_suffix(".parquet").exists()
    assert main([*DATASET, "--out", str(out)]) == 0
    _same_set(small_set, out)


def test_a_full_disk_at_the_dataset_file(small_set: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                         monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / "set"
    with monkeypatch.context() as m:
        m.setattr(pd.DataFrame, "to_parquet", _full_after(0, _temp_of("set.parquet"), on_self=False)(pd.DataFrame.to_parquet))
        assert main([*DATASET, "--out", str(out)]) == 2
    assert _error(capsys) == f"study dataset: cannot write {out.with_suffix('.parquet')}: No space left on device"
    assert _journal(out).exists() and not list(tmp_path.glob(".*.tmp"))
    assert main([*DATASET, "--out", str(out)]) == 0
    _same_set(small_set, out)
    generation = load_manifest(out)["generation"]
    assert generation["attempts_run"] == 0 and generation["attempts_resumed_from_journal"] > 0  # all journaled


def test_a_read_only_dataset_directory(small_set: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                       monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / "sets" / "set"
    with monkeypatch.context() as m:  # a first part: the journal holds one attempt
        m.setattr(os, "fsync", _fsync_full_after(2))
        assert main([*DATASET, "--out", str(out)]) == 2
    capsys.readouterr()
    with _read_only(out.parent, monkeypatch):
        assert main([*DATASET, "--out", str(out)]) == 2
    assert _error(capsys) == f"study dataset: cannot write {out.with_suffix('.parquet')}: Permission denied"
    assert main([*DATASET, "--out", str(out)]) == 0
    _same_set(small_set, out)
    assert load_manifest(out)["generation"]["attempts_run"] == 0


# ---------------------------------------------------------- SIGINT and SIGTERM ----

SIGNALS = [pytest.param(signal.SIGINT, 130, "interrupted", id="SIGINT"),
           pytest.param(signal.SIGTERM, 143, "terminated", id="SIGTERM")]
LONG = [*TRAIN, "--iterations", "120", "--eval-every", "20", "--checkpoint-every", "50"]


@pytest.fixture(scope="module")
def long_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("ref") / "run"
    assert main([*LONG, "--out", str(out)]) == 0
    return out


def _lines(path: Path) -> int:
    try:
        return path.read_bytes().count(b"\n")
    except FileNotFoundError:
        return 0


def _signal(proc: subprocess.Popen, sig: int) -> tuple[int, str]:
    """SIGINT to the process group, as Ctrl-C sends it; SIGTERM to the process, as kill does."""
    (os.killpg if sig == signal.SIGINT else os.kill)(proc.pid, sig)
    _, err = proc.communicate(timeout=120)
    return proc.returncode, err


@pytest.mark.crash
@pytest.mark.parametrize("sig, code, word", SIGNALS)
def test_train_stops_at_a_checkpoint_and_resumes_exactly(sig: int, code: int, word: str, long_run: Path,
                                                         tmp_path: Path) -> None:
    run = tmp_path / "run"
    proc = _start([*LONG, "--out", str(run)])
    _wait_for(lambda: _lines(run / "log.csv") >= 2, proc)  # one held-out evaluation logged (iteration 20)
    rc, err = _signal(proc, sig)
    assert rc == code and err.splitlines()[-1] == f"study train: {word}; run the same command again to resume"
    _, payload = load_checkpoint(run / "checkpoint.pt")
    it = payload["state"]["iteration"]
    assert 20 <= it < 120 and it >= pd.read_csv(run / "log.csv").iteration.max()  # saved where it stopped
    assert not list(run.glob(".*.tmp"))
    assert main([*LONG, "--out", str(run)]) == 0
    _same_run(long_run, run)


@pytest.fixture(scope="module")
def larger_set(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("ref") / "set"
    assert main([*DATASET, "--per-group", "2", "--out", str(out)]) == 0
    return out


@pytest.mark.crash
@pytest.mark.parametrize("sig, code, word", SIGNALS)
@pytest.mark.parametrize("workers", ["1", "2"])
def test_dataset_stops_and_the_rerun_gives_the_same_rows(sig: int, code: int, word: str, workers: str,
                                                         larger_set: Path, tmp_path: Path) -> None:
    out = tmp_path / "set"
    args = [*DATASET, "--per-group", "2", "--workers", workers, "--out", str(out)]
    proc = _start(args)
    _wait_for(lambda: _lines(_journal(out)) >= 2, proc)  # the header and one attempt
    rc, err = _signal(proc, sig)
    assert rc == code and err.splitlines()[-1] == f"study dataset: {word}; run the same command again to resume"
    journal = _journal(out).read_text()
    assert "Interrupt" not in journal  # no attempt a signal cut short was journaled as a failed solve
    assert main([*args[:-1], str(out)]) == 0
    _same_set(larger_set, out)


@pytest.mark.e2e
def test_run_stops_on_sigterm_then_a_full_disk_at_the_report_then_finishes(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / "study"
    args = ["run", "--preset", "tiny", "--json", "--out", str(out)]
    proc = _start(args)
    _wait_for(lambda: (out / "runs" / "seq_attn_paper_s0" / "log.csv").exists(), proc, timeout=300)
    rc, err = _signal(proc, signal.SIGTERM)
    assert rc == 143 and err.splitlines()[-1] == "study run: terminated; run the same command again to resume"
    for marker in out.glob("*.done.json"):  # whatever finished says so in a whole file
        assert "key" in json.loads(marker.read_text())
    assert not (out / "train.done.json").exists() and not list(out.rglob(".*.tmp"))
    with monkeypatch.context() as m:
        m.setattr(Path, "write_text", _full_after(0, _temp_of("report.md"))(Path.write_text))
        assert main(args) == 2
    assert _error(capsys) == f"study run: cannot write {out / 'report.md'}: No space left on device"
    assert main(args) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["ran"] == [] and "Table II analog" in (out / "report.md").read_text()  # only the report redone


# ---------------------------------------------------------- a lost Ray worker ----

def _ray_task_pids() -> list[int]:
    """Ray workers running a dataset attempt now (Ray titles a busy worker ray::FUNCTION)."""
    pids = []
    for proc in Path("/proc").iterdir():
        try:
            if proc.name.isdigit() and (proc / "cmdline").read_bytes().startswith(b"ray::_run_task"):
                pids.append(int(proc.name))
        except OSError:
            continue
    return pids


@pytest.mark.ray
def test_a_killed_ray_worker_changes_nothing(larger_set: Path, tmp_path: Path) -> None:
    from oracle.dataset import DatasetConfig, generate
    from study.executor import executor_width, make_executor

    killed: list[int] = []

    def kill_one(rec: dict) -> None:  # after the first result, SIGKILL a worker in the middle of another
        if killed:
            return
        deadline = time.monotonic() + 30
        while not (pids := _ray_task_pids()) and time.monotonic() < deadline:
            time.sleep(0.01)
        if pids:
            os.kill(pids[0], signal.SIGKILL)
            killed.append(pids[0])

    out = tmp_path / "set"
    with make_executor("ray", 2) as pool:
        generate(DatasetConfig(groups="extra", per_group=2, seed=7), out, workers=executor_width(pool, 1),
                 progress=False, executor=pool, on_record=kill_one)
    assert killed, "no Ray worker was running an attempt to kill"
    _same_set(larger_set, out)


# -------------------------------------------------------------- corrupt inputs ----

@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("ckpt") / "run"
    assert main([*TRAIN, "--iterations", "2", "--eval-every", "2", "--out", str(out)]) == 0
    return out / "checkpoint.pt"


def _truncated(tmp: Path) -> Path:
    path = tmp / "dev.parquet"
    data = DEV.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    return path


def _changed_beside_manifest(tmp: Path) -> Path:
    """data/dev's set with one row fewer, beside its manifest (whose sha256 is the whole set's)."""
    path = tmp / "dev.parquet"
    pd.read_parquet(DEV).iloc[1:].to_parquet(path, index=False)
    shutil.copy(DEV.with_name("dev.manifest.json"), tmp / "dev.manifest.json")
    return path


def _column_missing(tmp: Path) -> Path:
    path = tmp / "set.parquet"
    pd.read_parquet(DEV).drop(columns=["regions"]).to_parquet(path, index=False)
    return path


def _column_mistyped(tmp: Path) -> Path:
    path = tmp / "set.parquet"
    df = pd.read_parquet(DEV)
    df["regions"] = range(len(df))
    df.to_parquet(path, index=False)
    return path


DATASET_FAULTS = {
    "truncated": (_truncated, "cannot read dataset {path}: "),
    "manifest": (_changed_beside_manifest, "dataset {path} does not match its manifest dev.manifest.json"),
    "missing column": (_column_missing, "dataset {path} lacks the column(s) ['regions']"),
    "mistyped column": (_column_mistyped, "dataset {path}, row 1: regions must be a JSON object as text, got int"),
}


@pytest.mark.parametrize("command", ["evaluate", "train --eval-set"])
@pytest.mark.parametrize("fault", list(DATASET_FAULTS))
def test_a_bad_dataset_is_one_line_naming_it(fault: str, command: str, checkpoint: Path, tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    make, want = DATASET_FAULTS[fault]
    path = make(tmp_path)
    if command == "evaluate":
        args = ["evaluate", "--model", str(checkpoint), "--dataset", str(path), "--json"]
    else:
        args = [*TRAIN[:-3], "--eval-set", str(path), "--iterations", "2", "--out", str(tmp_path / "run"), "--json"]
    assert main(args) == 2
    prefix = "study evaluate: " if command == "evaluate" else "study train: held-out set (eval_set): "
    assert _error(capsys).startswith(prefix + want.format(path=path))


def _nan_weight(ckpt: Path, tmp: Path) -> tuple[Path, str]:
    payload = torch.load(ckpt, weights_only=True)
    name = sorted(k for k, w in payload["weights"].items() if w.is_floating_point())[0]
    payload["weights"][name] = payload["weights"][name].clone().fill_(float("nan"))
    path = tmp / "nan.pt"
    torch.save(payload, path)
    return path, f"checkpoint {path} is corrupt: weight {name!r} is not finite floating point (torch.float32)"


def _truncated_checkpoint(ckpt: Path, tmp: Path) -> tuple[Path, str]:
    path = tmp / "cut.pt"
    data = ckpt.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    return path, f"{path} is not a readable controller checkpoint"


def _other_problem(ckpt: Path, tmp: Path) -> tuple[Path, str]:
    return ckpt, f"checkpoint {ckpt} was trained for the problem unicycle"


CHECKPOINT_FAULTS = {"NaN weight": _nan_weight, "truncated": _truncated_checkpoint, "other problem": _other_problem}


@pytest.mark.parametrize("fault", list(CHECKPOINT_FAULTS))
def test_a_bad_checkpoint_is_one_line_naming_it(fault: str, checkpoint: Path, tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    path, want = CHECKPOINT_FAULTS[fault](checkpoint, tmp_path)
    args = ["evaluate", "--model", str(path), "--dataset", str(DEV), "--json"]
    if fault == "other problem":
        args += ["--problem", str(ROOT / "benchmarks" / "problems" / "double_integrator.json")]
    assert main(args) == 2
    assert _error(capsys).startswith("study evaluate: " + want)


def test_a_dataset_of_another_problem_is_refused(checkpoint: Path, capsys: pytest.CaptureFixture[str]) -> None:
    other = sorted((ROOT / "data" / "double_integrator").glob("*.manifest.json"))[0]
    path = other.with_name(other.name.removesuffix(".manifest.json") + ".parquet")
    assert main(["evaluate", "--model", str(checkpoint), "--dataset", str(path), "--json"]) == 2
    assert _error(capsys).startswith(f"study evaluate: dataset {path} was made for another problem")


def test_resuming_a_run_of_another_model_is_refused(checkpoint: Path, tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "run"
    shutil.copytree(checkpoint.parent, run)
    args = [*TRAIN, "--iterations", "2", "--eval-every", "2", "--out", str(run)]
    assert main([*args[:2], "gnn_attn", *args[3:]]) == 2
    assert _error(capsys) == (f"study train: {run / 'checkpoint.pt'} was trained with other settings; "
                              f"use another --out to start afresh")
