"""The CLI fuzzed at scale (tier ``fuzz``): over 10,000 generated inputs per run, every one exit 0 or 2.

tests/study/test_fuzz.py checks what the answers are (the exact number, the named problem) on
hypothesis-drawn inputs; this tier checks the contract alone on many more: ``study.cli.main``
runs in-process on mutations of valid inputs (truncations, byte flips, wrong types, NaN / inf /
huge numbers, unicode, empty files, missing and extra keys, wrong lengths) of formula text,
regions files, problem files, trajectory files, dataset files and command lines, drawn from a
seeded ``numpy.random.Generator`` (the same inputs every run; ``STUDY_FUZZ_SEED`` draws others,
``STUDY_FUZZ_SCALE`` scales the counts). Each input must

* return 0 or 2 (argparse's ``--help`` exit counts as 0), never raise, within a time limit;
* on 2: print nothing on stdout and exactly one non-empty line on stderr, no traceback;
* on 0 with ``--json``: print one JSON object, standard JSON (no NaN / Infinity).

A few hundred subprocess runs at the end check the same for real processes. The summary at
the end of the session prints the count per input kind (tests/conftest.py). Only tiny work is
ever started: ``check``; ``solve`` on a problem with T = 3; ``evaluate`` and ``control`` with a
small controller on at most three specifications; ``train``, ``dataset`` and ``run`` only on
inputs that fail before any training or oracle work (a missing held-out set, a missing problem).
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import signal
import subprocess
import sys
import time
import traceback
import warnings
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np
import pandas as pd
import pytest
import torch

from neural.checkpoint import save_checkpoint
from neural.model import ModelConfig
from study.cli import build_parser, main

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "stl"))
from strategies import alt_text, random_formula, random_regions, random_trajectories  # noqa: E402

pytestmark = pytest.mark.fuzz

ROOT = Path(__file__).resolve().parents[2]
DEV = ROOT / "data" / "dev.parquet"
DEMOS = ROOT / "data" / "train_demos_40.parquet"
SEED = int(os.environ.get("STUDY_FUZZ_SEED", "37"))
SCALE = float(os.environ.get("STUDY_FUZZ_SCALE", "1"))
#: Inputs per kind (in-process), and subprocess runs. The in-process total is over 10,000.
COUNTS = {"formula": 3000, "regions": 1600, "problem": 1600, "trajectory": 1600, "dataset": 700, "argv": 1800}
SUBPROCESS_RUNS = 200
#: Seconds one in-process input may take (typical: a few milliseconds; the oracle at T = 3: ~0.1 s).
LIMIT_S = 30.0


# ------------------------------------------------------------ known issues ----
# Inputs whose failure is a known CLI validation issue fixed elsewhere (issue #37's list of
# validation items). Each: (id, the item, a predicate on (argv, Result)). A matching failure
# counts as "known" instead of failing; remove an entry once its fix is in and this passes.
#: (name, what, match) of known issues an input may hit, counted apart; none is open
KNOWN: list[tuple[str, str, Callable[[list[str], "Result"], bool]]] = []


# ------------------------------------------------------------------ driver ----


class _Timeout(BaseException):
    """Raised by the alarm when an input runs past LIMIT_S (BaseException: nothing swallows it)."""


@dataclass(frozen=True)
class Result:
    code: int | None
    out: str
    err: str
    seconds: float
    crash: str = ""  # the traceback of an exception main() let through


def _on_alarm(signum: int, frame: Any) -> None:
    raise _Timeout


def run_main(argv: list[str], limit_s: float = LIMIT_S) -> Result:
    """``study ARGV`` in-process with a time limit; warnings count as the stderr lines they would print."""
    out, err = io.StringIO(), io.StringIO()
    crash, code = "", None
    previous = signal.signal(signal.SIGALRM, _on_alarm)
    start = time.perf_counter()
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err), \
                warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            for hidden in (DeprecationWarning, PendingDeprecationWarning, ImportWarning, ResourceWarning):
                warnings.filterwarnings("ignore", category=hidden)  # as Python's default filters do
            signal.setitimer(signal.ITIMER_REAL, limit_s)
            try:
                code = main(argv)
            except SystemExit as e:  # argparse's --help
                code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
            finally:
                signal.setitimer(signal.ITIMER_REAL, 0)
    except _Timeout:
        crash = f"no answer within {limit_s:.0f} s"
    except BaseException:  # noqa: BLE001 - the point: anything main() lets through
        crash = traceback.format_exc()
    finally:
        signal.signal(signal.SIGALRM, previous)
    shown = "".join(warnings.formatwarning(w.message, w.category, w.filename, w.lineno) for w in caught) \
        if not crash else ""
    return Result(code, out.getvalue(), shown + err.getvalue(), time.perf_counter() - start, crash)


def _reject_constant(name: str) -> Any:
    raise ValueError(f"non-standard JSON constant {name}")


def violation(argv: list[str], r: Result) -> str:
    """What breaks the contract ('' when nothing does)."""
    if r.crash:
        return "raised or hung:\n" + r.crash
    if r.code not in (0, 2):
        return f"exit code {r.code}"
    if "Traceback" in r.err:
        return "a traceback on stderr"
    if r.code == 2:
        lines = r.err.splitlines()
        if r.out:
            return f"exit 2 with stdout {r.out[:200]!r}"
        if len(lines) != 1 or not lines[0].strip():
            return f"exit 2 with {len(lines)} stderr lines: {r.err[:500]!r}"
        return ""
    if "--json" in argv and not any(a in ("-h", "--help") for a in argv):
        try:
            obj = json.loads(r.out, parse_constant=_reject_constant)
        except ValueError as e:
            return f"--json output is not one standard JSON object ({e}): {r.out[:200]!r}"
        if not isinstance(obj, dict) or r.out.count("\n") != 1:
            return f"--json output is not one JSON object on one line: {r.out[:200]!r}"
    return ""


class Fuzz:
    """Runs inputs of one kind, counts outcomes, keeps the first failures for the report."""

    def __init__(self, kind: str, counter: Counter[tuple[str, str]]) -> None:
        self.kind, self.counter = kind, counter
        self.failures: list[str] = []
        self.slowest: tuple[float, list[str]] = (0.0, [])

    def __call__(self, argv: list[Any], shown: Path | None = None) -> Result:
        """Run one input; ``shown``: the generated file whose start a failure report quotes."""
        argv = [str(a) for a in argv]
        r = run_main(argv)
        problem = violation(argv, r)
        if r.seconds > self.slowest[0]:
            self.slowest = (r.seconds, argv)
        if problem:
            known = next((k for k, _, match in KNOWN if match(argv, r)), None)
            if known is not None:
                self.counter[self.kind, f"known:{known}"] += 1
                return r
            self.counter[self.kind, "FAILED"] += 1
            if len(self.failures) < 12:
                head = f"\n  {shown.name} starts {shown.read_bytes()[:400]!r}" if shown and shown.is_file() else ""
                self.failures.append(f"study {' '.join(_quote(a) for a in argv)}{head}\n  -> {problem}\n  stderr: "
                                     f"{r.err[-600:]!r}")
            return r
        self.counter[self.kind, f"exit {r.code}"] += 1
        return r

    def check(self) -> None:
        if self.failures:
            pytest.fail(f"{len(self.failures)}+ {self.kind} inputs broke the contract:\n\n"
                        + "\n\n".join(self.failures), pytrace=False)


def _quote(a: str) -> str:
    return repr(a) if (not a or any(c in a for c in " '\"\\!&|()[]*;<>") or not a.isprintable()) else a


def rng_for(kind: str) -> np.random.Generator:
    return np.random.default_rng([SEED, sum(kind.encode())])


def count(kind: str) -> int:
    return max(1, int(COUNTS[kind] * SCALE))


# --------------------------------------------------------------- mutations ----

HOSTILE_NUMBERS = ["nan", "NaN", "inf", "-inf", "Infinity", "-Infinity", "1e999", "-1e400", "1e308", "-1e308",
                   "4.9e-324", "-0", "0", "1" + "0" * 400, "99999999999999999999", "1e-400", "0x10", "1_0",
                   "--1", ".", "1e", "+", "\u0663", "\uff11", "1.5.5"]
JUNK = ["", " ", "\t", "\n", "\r\n", ",", ";", '"', "'", "\\", "\x00", "\x7f", "\ufeff", "\u00e9", "\u03bb",
        "\u202e", "\U0001f600", "\udcff", "\ud800", "(", ")", "[", "]", "{", "}", "F", "G", "U", "!", "&", "|",
        "->", "in", "x", "A", "true", "false", "null", "NaN", ":"]


def mutate_text(text: str, rng: np.random.Generator, rounds: int | None = None) -> str:
    """Truncations, deletions, duplications, insertions of junk and hostile numbers, swaps."""
    rounds = int(rng.integers(1, 4)) if rounds is None else rounds
    for _ in range(rounds):
        n = len(text)
        i = int(rng.integers(0, n + 1))
        j = min(n, i + int(rng.integers(0, 12)))
        op = int(rng.integers(0, 7))
        if op == 0:
            text = text[:i]
        elif op == 1:
            text = text[:i] + text[j:]
        elif op == 2:
            text = text[:j] + text[i:j] * int(rng.integers(1, 4)) + text[j:]
        elif op == 3:
            text = text[:i] + str(rng.choice(JUNK)) + text[i:]
        elif op == 4:  # a number in place of the digits there
            k = i
            while k < n and (text[k].isdigit() or text[k] in ".-e"):
                k += 1
            text = text[:i] + str(rng.choice(HOSTILE_NUMBERS)) + text[k:]
        elif op == 5 and n:
            c = chr(int(rng.integers(1, 0x3000)))
            text = text[:i] + c + text[i + 1:]
        else:
            text = text[:i] + text[j:j + (j - i)] + text[i:j] + text[j + (j - i):]
    return text


def mutate_bytes(blob: bytes, rng: np.random.Generator) -> bytes:
    op = int(rng.integers(0, 5))
    if op == 0 or not blob:
        return blob[: int(rng.integers(0, len(blob) + 1))]
    if op == 1:
        out = bytearray(blob)
        for _ in range(int(rng.integers(1, 6))):
            out[int(rng.integers(0, len(out)))] ^= int(rng.integers(1, 256))
        return bytes(out)
    if op == 2:
        return blob + rng.bytes(int(rng.integers(1, 64)))
    if op == 3:
        i = int(rng.integers(0, len(blob)))
        return blob[:i] + rng.bytes(int(rng.integers(1, 32))) + blob[i:]
    return rng.bytes(int(rng.integers(0, 512)))


def hostile_value(rng: np.random.Generator) -> Any:
    pool: list[Any] = [None, True, False, "", "1", "A", "\u03bb", [], {}, [[]], [None], 0, -1, 1, 2, 3, 10**6,
                       10**400, -(10**400), 1e308, -1e308, 5e-324, math.nan, math.inf, -math.inf, 0.5, [0, 1],
                       [0, 1, 0, 1], [1, 0, 1, 0], [0, 1, 0, 1, 2], {"uniform": {"low": [0], "high": [1]}},
                       {"circle": [0, 0, 1]}, {"circle": [0, 0, -1]}, "NaN", [math.nan] * 4, [1e308] * 4]
    return pool[int(rng.integers(0, len(pool)))]


def _paths(obj: Any, prefix: tuple = ()) -> Iterator[tuple]:
    yield prefix
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _paths(v, prefix + (i,))


def mutate_json(obj: Any, rng: np.random.Generator) -> Any:
    """Replace, delete, add or resize one node of a JSON value (a deep copy)."""
    obj = json.loads(json.dumps(obj))
    for _ in range(int(rng.integers(1, 4))):
        paths = list(_paths(obj))
        path = paths[int(rng.integers(0, len(paths)))]
        if not path:
            obj = hostile_value(rng) if rng.random() < 0.3 else [obj] if rng.random() < 0.5 else obj
            continue
        parent = obj
        for key in path[:-1]:
            parent = parent[key]
        key = path[-1]
        op = int(rng.integers(0, 5))
        if op == 0:
            parent[key] = hostile_value(rng)
        elif op == 1:  # missing key / shorter list
            del parent[key]
        elif op == 2:  # an extra key / a longer list
            if isinstance(parent, dict):
                parent[str(rng.choice(["extra", "kind", "T", "A", "Z", "", "x0", "\u00e9"]))] = hostile_value(rng)
            else:
                parent.append(hostile_value(rng))
        elif op == 3 and isinstance(parent[key], (int, float)) and not isinstance(parent[key], bool) \
                and abs(parent[key]) < 1e300:
            parent[key] = float(parent[key]) * float(rng.choice([-1, 1e6, 1e300, 1e-300, 0]))
        else:  # a list of the wrong length, or the wrong type
            v = parent[key]
            parent[key] = v[: int(rng.integers(0, len(v) + 1))] if isinstance(v, list) else [v]
    return obj


def _hostile_bytes(text: str) -> bytes:
    """UTF-8, with lone surrogates as the (invalid) bytes they would have."""
    return text.encode("utf-8", "surrogatepass")


def json_text(obj: Any, rng: np.random.Generator) -> str:
    text = json.dumps(obj)  # NaN / Infinity as such, 10**400 as its digits: as a hostile file would
    return mutate_text(text, rng, 1) if rng.random() < 0.25 else text


# ---------------------------------------------------------------- fixtures ----


@pytest.fixture(scope="module", autouse=True)
def one_thread(one_torch_thread: None) -> None:
    """Tiny models run fastest on one thread, above all on a loaded machine (training sets 1 too)."""


@pytest.fixture()
def work(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """The working directory: whatever a command writes by default (runs/, data/) lands here."""
    monkeypatch.chdir(tmp_path)
    return tmp_path


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Valid inputs the fuzz starts from, written once (data/ is only read)."""
    from neural.model import STLController

    d = tmp_path_factory.mktemp("fuzz_base")
    torch.manual_seed(0)
    ckpt = d / "model.pt"
    save_checkpoint(ckpt, STLController(ModelConfig(encoder="seq", attention=False, encoder_hidden=16,
                                                    embed_dim=8)), None, {})
    tiny = d / "tiny.parquet"
    pd.read_parquet(DEV).head(3).to_parquet(tiny, index=False)
    regions = d / "regions.json"
    regions.write_text(json.dumps({"A": [0.5, 2.0, 0.5, 2.0], "B": [3.0, 4.5, 3.0, 4.5], "C": [0.0, 1.0, 3.5, 5.0]}))
    traj = d / "traj.csv"
    traj.write_text("\n".join(",".join(repr(float(v)) for v in row)
                              for row in random_trajectories(np.random.default_rng(0), 1)[0]) + "\n")
    short = d / "short.json"  # the oracle at T = 3 takes a fraction of a second
    short.write_text(json.dumps({"system": {"kind": "unicycle"}, "T": 3}))
    bad = d / "bad.json"
    bad.write_bytes(b"\xff{")
    log = d / "log.csv"
    log.write_text("iteration,wall_s,success_rate,mean_robustness\n0,1.0,0.5,0.1\n")
    return {"ckpt": ckpt, "tiny": tiny, "regions": regions, "traj": traj, "short": short, "bad": bad, "dir": d,
            "log": log}


BASE_PROBLEMS = [
    {"system": {"kind": "unicycle", "v_max": 1.5, "omega_max": 1.5708, "dt": 1.0}, "T": 16, "x0": [0, 0, 0],
     "workspace": [0, 5, 0, 5]},
    {"system": {"kind": "double_integrator", "dt": 1.0, "u_max": 1.0}, "T": 20, "x0": [0, 0, 0, 0],
     "workspace": [0, 10, 0, 10]},
    {"system": {"kind": "linear", "A": [[1, 0, 1, 0], [0, 1, 0, 1], [0, 0, 1, 0], [0, 0, 0, 1]],
                "B": [[0, 0], [0, 0], [1, 0], [0, 1]], "u_min": [-1, -1], "u_max": [1, 1]},
     "T": 12, "x0": [0, 0, 0, 0], "x_min": [None, None, -2, -2], "x_max": [None, None, 2, 2],
     "workspace": [0, 5, 0, 5]},
    {"system": {"kind": "unicycle"}, "T": 16, "x0": {"uniform": {"low": [0, 0, 0], "high": [1, 1, 0.5]}},
     "disturbance": {"kind": "gaussian", "std": [0.01, 0.01, 0.0]}},
]


def _formula_text(rng: np.random.Generator) -> str:
    phi = random_formula(rng, depth=int(rng.integers(0, 5)))
    return alt_text(phi, rng) if rng.random() < 0.5 else str(phi)


# ------------------------------------------------------------------- kinds ----


def test_formula_text(work: Path, files: dict[str, Path], fuzz_counter: Counter) -> None:
    """Formula text, valid and mutated, through check (and, when tiny, solve at T = 3 and control)."""
    rng, fuzz = rng_for("formula"), Fuzz("formula", fuzz_counter)
    for _ in range(count("formula")):
        text = _formula_text(rng)
        if rng.random() < 0.7:
            text = mutate_text(text, rng)
        u = rng.random()
        if u < 0.94:
            args = ["check", text, "--trajectory", files["traj"], "--regions", files["regions"]]
        elif u < 0.97:
            args = ["control", text, "--model", files["ckpt"], "--regions", files["regions"]]
        else:
            args = ["solve", text, "--regions", files["regions"], "--problem", files["short"],
                    "--milp-time-limit", "5"]
        fuzz(args + (["--json"] if rng.random() < 0.6 else []))
    fuzz.check()


def test_regions_files(work: Path, files: dict[str, Path], fuzz_counter: Counter) -> None:
    """Regions files: mutated JSON objects (boxes, circles), bytes, empty files, through check/solve/control."""
    rng, fuzz = rng_for("regions"), Fuzz("regions", fuzz_counter)
    path = work / "regions.json"
    for i in range(count("regions")):
        regions: dict[str, Any] = {k: list(v) for k, v in random_regions(rng).items()}
        if rng.random() < 0.2:
            regions["C"] = {"circle": [float(rng.uniform(0, 5)), float(rng.uniform(0, 5)), float(rng.uniform(0, 2))]}
        u = rng.random()
        if u < 0.8:
            text = json_text(mutate_json(regions, rng), rng)
            path.write_bytes(_hostile_bytes(text))
        elif u < 0.95:
            path.write_bytes(mutate_bytes(json.dumps(regions).encode(), rng))
        else:
            path.write_text(json.dumps(regions))
        formula = str(rng.choice(["F[0,2] in(A) | G[0,3] in(B)", "in(C)", "!in(A) U[0,4] in(B)", "G[0,1] !in(C)"]))
        v = rng.random()
        if v < 0.9:
            args = ["check", formula, "--trajectory", files["traj"], "--regions", path]
        elif v < 0.96:
            args = ["control", formula, "--model", files["ckpt"], "--regions", path]
        else:
            args = ["solve", "F[0,2] in(A)", "--regions", path, "--problem", files["short"], "--milp-time-limit", "5"]
        fuzz(args + (["--json"] if rng.random() < 0.6 else []), shown=path)
    fuzz.check()


def test_problem_files(work: Path, files: dict[str, Path], fuzz_counter: Counter) -> None:
    """Problem files: mutated problems of every system kind; read by solve, evaluate and train.

    solve gets a formula that does not parse, so a problem that loads is answered by exit 2 before
    any oracle work, except for a few problems drawn with T <= 3 that still load with T <= 3: the
    oracle solves a tiny formula on them; evaluate compares the problem with the checkpoint's;
    train builds a model on it and stops at the held-out set, which the working directory lacks.
    """
    from control.files import load_problem

    rng, fuzz = rng_for("problem"), Fuzz("problem", fuzz_counter)
    path = work / "problem.json"
    for i in range(count("problem")):
        base = BASE_PROBLEMS[int(rng.integers(0, len(BASE_PROBLEMS)))]
        oracle = rng.random() < 0.06  # a short horizon: a problem that loads goes to the oracle
        if oracle:
            base = {**base, "T": int(rng.integers(1, 4))}
        u = rng.random()
        if u < 0.85:
            path.write_bytes(_hostile_bytes(json_text(mutate_json(base, rng), rng)))
        elif u < 0.97:
            path.write_bytes(mutate_bytes(json.dumps(base).encode(), rng))
        else:
            path.write_text(json.dumps(base))
        v = rng.random()
        if oracle:
            try:
                loaded = load_problem(path)
            except (ValueError, OverflowError):  # refused (OverflowError: KNOWN's problem-huge-int)
                loaded = None
            tiny = loaded is not None and loaded.T <= 3 and loaded.system.state_dim <= 6
            formula = str(rng.choice(["F[0,1] x[0] > 0.1", "G[0,1] in(-1, 5, -1, 5)", "x[1] < 2"]))
            args = ["solve", formula if tiny else "F[0,", "--problem", path, "--milp-time-limit", "5"]
        elif v < 0.8:
            args = ["solve", "F[0,2] in(A) &", "--problem", path]
        elif v < 0.93:
            args = ["evaluate", "--model", files["ckpt"], "--dataset", files["tiny"], "--problem", path]
        else:
            args = ["train", "--model", "seq", "--encoder-hidden", "8", "--problem", path, "--out", work / "run",
                    "--eval-set", work / "missing.parquet"]
        fuzz(args + (["--json"] if rng.random() < 0.5 else []), shown=path)
    fuzz.check()


def test_trajectory_files(work: Path, files: dict[str, Path], fuzz_counter: Counter) -> None:
    """Trajectory CSVs: random walks (any width, header or not) mutated as text and as bytes."""
    rng, fuzz = rng_for("trajectory"), Fuzz("trajectory", fuzz_counter)
    path = work / "traj.csv"
    for i in range(count("trajectory")):
        n = int(rng.choice([1, 2, 3, 3, 3, 4, 6]))
        states = random_trajectories(rng, 1, int(rng.integers(0, 20)), n)[0]
        if rng.random() < 0.2:
            states = states * float(rng.choice([1e150, 1e300, -1e300, 1e-300]))
        rows = [",".join(repr(float(v)) for v in row) for row in states]
        header = [",".join(["qx", "qy", "theta", "v", "w", "z"][:n])] if rng.random() < 0.3 else []
        text = ("\r\n" if rng.random() < 0.1 else "\n").join(header + rows) + "\n"
        u = rng.random()
        if u < 0.75:
            path.write_bytes(_hostile_bytes(mutate_text(text, rng)))
        elif u < 0.9:
            path.write_bytes(mutate_bytes(text.encode(), rng))
        else:
            path.write_text(text)
        formula = str(rng.choice(["F[0,5] in(0, 1, 0, 1)", "x[0] > 1e300", "G[0,3] x[2] <= -1", "x[5] < 0",
                                  "true", "false", "F[0,100] x[0] >= 0", "!x[1] > 0 U[0,3] x[0] > 2"]))
        fuzz(["check", formula, "--trajectory", path] + (["--json"] if rng.random() < 0.6 else []), shown=path)
    fuzz.check()


def _mutate_frame(frame: pd.DataFrame, rng: np.random.Generator) -> pd.DataFrame:
    frame = frame.copy()
    op = int(rng.integers(0, 7))
    col = str(rng.choice(list(frame.columns)))
    row = int(rng.integers(0, len(frame)))
    if op == 0:
        frame = frame.drop(columns=[col])
    elif op == 1:
        frame = frame.rename(columns={col: col + str(rng.choice(["", "_", " ", "\u00e9"])) + "x"})
    elif op == 2:
        frame[str(rng.choice(["extra", "x0", "type", "template"]))] = [hostile_value(rng) if rng.random() < 0.5
                                                                       else json.dumps(hostile_value(rng))
                                                                       for _ in range(len(frame))]
    elif op == 3 and col in ("formula", "type", "regions"):
        frame[col] = frame[col].astype(object)
        frame.at[row, col] = mutate_text(str(frame.at[row, col]), rng)
    elif op == 4:
        frame["regions"] = frame["regions"].astype(object)
        frame.at[row, "regions"] = json_text(mutate_json(json.loads(frame.at[row, "regions"]), rng), rng)
    elif op == 5:
        frame = frame.iloc[: int(rng.integers(0, len(frame) + 1))]
    else:
        frame[col] = frame[col].astype(object)
        frame.at[row, col] = hostile_value(rng)
    return frame


def _utf8(v: Any) -> Any:
    return v.encode("utf-8", "replace").decode("utf-8") if isinstance(v, str) else v


def test_dataset_files(work: Path, files: dict[str, Path], fuzz_counter: Counter) -> None:
    """Datasets (Parquet and CSV): mutated columns and cells, damaged bytes; evaluate reads them,
    train reads the held-out set and demonstrations (always broken there: nothing trains)."""
    rng, fuzz = rng_for("dataset"), Fuzz("dataset", fuzz_counter)
    base = pd.read_parquet(files["tiny"])[["formula", "regions", "type"]]
    demos = pd.read_parquet(DEMOS).head(2)
    for i in range(count("dataset")):
        suffix = str(rng.choice([".parquet", ".csv"]))
        path = work / f"set{suffix}"
        frame = _mutate_frame(base, rng).map(_utf8)  # a file holds UTF-8: no lone surrogates
        try:
            frame.to_parquet(path, index=False) if suffix == ".parquet" else frame.to_csv(path, index=False)
        except (ValueError, TypeError, OverflowError):  # pyarrow cannot write a column of mixed types
            if suffix != ".parquet":
                raise
            frame.astype(str).to_parquet(path, index=False)
        if rng.random() < 0.25:
            path.write_bytes(mutate_bytes(path.read_bytes(), rng))
        if rng.random() < 0.9:
            args = ["evaluate", "--model", files["ckpt"], "--dataset", path]
        elif rng.random() < 0.5:  # a broken held-out set
            path.write_bytes(mutate_bytes(files["tiny"].read_bytes()[:-8], rng)[:-1])
            args = ["train", "--model", "seq", "--encoder-hidden", "8", "--iterations", "1", "--eval-set", path,
                    "--out", work / "run"]
        else:  # demonstrations lacking what imitation reads
            broken = demos.drop(columns=[str(rng.choice(["controls", "states", "formula", "regions"]))])
            broken.to_parquet(work / "demos.parquet", index=False)
            args = ["train", "--model", "seq", "--encoder-hidden", "8", "--objective", "oracle", "--iterations", "1",
                    "--imitation-iterations", "1", "--demonstrations", work / "demos.parquet",
                    "--eval-set", files["tiny"], "--out", work / "run"]
        fuzz(args + (["--json"] if rng.random() < 0.6 else []), shown=path)
    fuzz.check()


# ------------------------------------------------------------- command lines ----

INT_VALUES = ["-1", "0", "1", "2", "3", "x", "", "1.5", "nan", "1e3", "-0", " 2", "\u0663", "none", "None", "--json"]
HUGE_INTS = ["99999999999999999999", "1" + "0" * 5000, str(2**63), "1000000000"]
FLOAT_VALUES = ["nan", "inf", "-inf", "0", "-1", "1e-300", "1e308", "1e999", "x", "", "0x10", "1_000", "0.05",
                "none", "-0.0", "5", "\u0663"]
#: Integer options a huge value cannot make slow (a bound checked against a small limit, or a seed).
HUGE_OK = {"--hypotheses", "--samples", "--early", "--seed", "--refine-starts", "--seeds", "--per-group",
           "--workers", "--demo-per-type"}
#: Commands that would start real work on valid options: always given a missing problem file.
HEAVY = {"dataset", "run"}


def _options(parser: Any) -> dict[str, Any]:
    import argparse

    subs = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(subs.choices)


def _value(action: Any, rng: np.random.Generator, files: dict[str, Path], work: Path) -> list[str]:
    import argparse

    if isinstance(action, (argparse._StoreTrueAction, argparse.BooleanOptionalAction)) or action.nargs == 0:
        return []
    if action.choices:
        pool = list(action.choices) + ["", "bogus", str(next(iter(action.choices))).upper()]
        return [str(pool[int(rng.integers(0, len(pool)))])]
    metavar = str(action.metavar or "")
    dest = action.dest
    if action.nargs == 2:  # --log FILE LABEL
        return [str(rng.choice([files["log"], work / "none.csv", files["bad"]])), str(rng.choice(["a", "", "\u03bb"]))]
    if dest in ("out",) or metavar in ("DIR", "PATH"):
        return [str(rng.choice([work / "out", work / "o.png", work / "o.txt", "", work, "/dev/null/x"]))]
    if dest in ("plot",):
        return [str(rng.choice([work / "t.png", work / "t.txt", work / "t", "", work, "/dev/null/t.png"]))]
    if dest == "problem":
        return [str(rng.choice([files["short"], files["bad"], work / "none.json", files["dir"], ""]))]
    if dest in ("regions",):
        return [str(rng.choice([files["regions"], files["bad"], work / "none.json", files["dir"]]))]
    if dest in ("trajectory",):
        return [str(rng.choice([files["traj"], files["bad"], work / "none.csv", files["dir"], "/dev/null"]))]
    if dest in ("dataset",):
        return [str(rng.choice([files["tiny"], files["bad"], work / "none.parquet", files["dir"]]))]
    if dest in ("eval_set", "demonstrations", "init_from", "train_pool"):
        return [str(rng.choice([files["bad"], work / "none.parquet", files["dir"], "", "none"]))]
    if action.type is int or metavar in ("N", "K", "E", "S", "STEPS"):
        pool = INT_VALUES + (HUGE_INTS if action.option_strings[0] in HUGE_OK else [])
        return [str(pool[int(rng.integers(0, len(pool)))])]
    if action.type is float or metavar in ("X", "LR", "C"):
        return [str(rng.choice(FLOAT_VALUES))]
    if dest == "model":  # a checkpoint (evaluate, control) or an encoder name (train)
        return [str(rng.choice([files["ckpt"], files["bad"], work / "none.pt", "seq", "tree_attn", "bogus", ""]))]
    return [str(rng.choice(["x", "", "none", "\u03bb", "0", "seq", files["bad"]]))]


def _command_line(parser: Any, rng: np.random.Generator, files: dict[str, Path], work: Path) -> list[str]:
    subs = _options(parser)
    name = str(rng.choice(sorted(subs)))
    if rng.random() < 0.03:
        return [str(rng.choice(["", "bogus", "--help", "-h", "--json", "chek", "\u03bb"]))]
    p = subs[name]
    argv = [name]
    if name == "plot":
        argv.append(str(rng.choice(["learning-curves", "learning-curves", "bogus"])))
        p = next(iter(_options(p).values()))
    optionals = [a for a in p._actions if a.option_strings and a.dest != "help"]
    positionals = [a for a in p._actions if not a.option_strings]
    for a in positionals:
        if rng.random() < 0.95:
            argv.append(str(rng.choice(["x[0] > 0", "F[0,2] in(A)", "F[0,3] in(0, 1, 0, 1) & G[0,1] x[1] < 4",
                                        "F[0,", "", "in(Z)", "true", mutate_text("G[0,2] in(B)", rng)])))
    k = int(rng.integers(0, min(6, len(optionals)) + 1))
    for i in rng.choice(len(optionals), size=k, replace=rng.random() < 0.1):
        a = optionals[int(i)]
        flag = str(rng.choice(a.option_strings))
        vals = _value(a, rng, files, work)
        if vals and rng.random() < 0.15:
            argv.append(f"{flag}={vals[0]}")
            argv.extend(vals[1:])
        else:
            argv.append(flag if rng.random() > 0.03 else flag[: max(3, len(flag) - 2)])  # an abbreviation
            argv.extend(vals)
    if rng.random() < 0.05:
        argv.insert(int(rng.integers(1, len(argv) + 1)), str(rng.choice(["--bogus", "-x", "--", "--json=1", "-"])))
    # keep the work tiny: what would start the oracle or training on valid input cannot
    required = {"check": ["--trajectory", files["traj"]], "evaluate": ["--model", files["ckpt"], "--dataset",
                                                                         files["tiny"]],
                "control": ["--model", files["ckpt"]]}
    if name in required and not any(o in argv for o in required[name][::2]) and rng.random() < 0.8:
        argv.extend(str(v) for v in required[name])
    if name in HEAVY or (name == "train" and "--eval-set" not in argv) or name == "solve":
        argv = [a for a in argv if not a.startswith("--problem")]
        if name == "solve":
            argv += ["--problem", str(files["short"] if rng.random() < 0.5 else work / "none.json"),
                     "--milp-time-limit", "5"]
        elif name == "train":
            argv += ["--eval-set", str(work / "none.parquet"), "--demonstrations", str(work / "none.parquet")]
        else:
            argv += ["--problem", str(work / "none.json")]
    if name == "train":  # no size option may allocate a huge model before the held-out set is read
        argv = [a if not a.isdigit() or len(a) < 4 else "7" for a in argv]
    return argv


def test_command_lines(work: Path, files: dict[str, Path], fuzz_counter: Counter) -> None:
    """Command lines of every command from the parser itself: options in any subset, with bad,
    empty, non-finite, unicode and (where that stays cheap) huge values, abbreviations, ``=``."""
    rng, fuzz = rng_for("argv"), Fuzz("argv", fuzz_counter)
    parser = build_parser()
    for i in range(count("argv")):
        argv = _command_line(parser, rng, files, work)
        fuzz(argv + (["--json"] if rng.random() < 0.4 and argv and argv[0] not in ("", "-h", "--help") else []))
    fuzz.check()


# ---------------------------------------------------------- real processes ----


def test_real_processes(work: Path, files: dict[str, Path], fuzz_counter: Counter) -> None:
    """A few hundred subprocesses of the same kinds of input (one interpreter start each, ~1 s)."""
    rng = rng_for("subprocess")
    parser = build_parser()
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    runs = max(1, int(SUBPROCESS_RUNS * SCALE))
    batch: list[list[str]] = []
    for i in range(runs):
        u = rng.random()
        if u < 0.4:
            text = mutate_text(_formula_text(rng), rng)
            argv = ["check", text, "--trajectory", str(files["traj"]), "--regions", str(files["regions"])]
        elif u < 0.6:
            path = work / f"traj{i}.csv"
            path.write_bytes(mutate_bytes(files["traj"].read_bytes(), rng))
            argv = ["check", "F[0,5] x[0] > 1", "--trajectory", str(path)]
        elif u < 0.8:
            path = work / f"problem{i}.json"
            path.write_bytes(_hostile_bytes(json_text(mutate_json(BASE_PROBLEMS[int(rng.integers(0, 3))], rng), rng)))
            argv = ["solve", "F[0,2] in(A) &", "--problem", str(path)]
        else:
            argv = [a for a in _command_line(parser, rng, files, work) if a not in ("control", "evaluate", "train")]
        batch.append(argv + (["--json"] if rng.random() < 0.5 else []))
    def real(argv: list[str]) -> subprocess.CompletedProcess:
        # what a real argv holds: bytes without NUL (lone surrogates as their UTF-8-like bytes)
        cmd = [os.fsencode(sys.executable), b"-m", b"study.cli",
               *(a.encode("utf-8", "surrogatepass").replace(b"\x00", b"") for a in argv)]
        return subprocess.run(cmd, capture_output=True, timeout=120, cwd=work, env=env)

    failures = []
    with ThreadPoolExecutor(2) as pool:  # interpreter starts dominate: two at a time
        procs = list(pool.map(real, batch))
    for argv, proc in zip(batch, procs):
        r = Result(proc.returncode, proc.stdout.decode("utf-8", "replace"), proc.stderr.decode("utf-8", "replace"),
                   0.0)
        problem = violation(argv, r)
        known = next((k for k, _, match in KNOWN if match(argv, r)), None) if problem else None
        fuzz_counter["subprocess", "FAILED" if problem and not known else f"known:{known}" if known
                     else f"exit {proc.returncode}"] += 1
        if problem and not known:
            line = " ".join(_quote(a) for a in argv)
            failures.append(f"study {line} (a subprocess)\n  -> {problem}\n  stderr: {r.err[-600:]!r}")
    if failures:
        pytest.fail(f"{len(failures)} real processes broke the contract:\n\n" + "\n\n".join(failures[:12]),
                    pytrace=False)
