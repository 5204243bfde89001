"""Hostile input through the `study` CLI and the loaders: one line and exit 2, or the right number.

The CLI runs in-process (``study.cli.main`` with an argv, stdout, stderr and warnings
captured); two subprocess runs at the end check the same for a real process. Bad input
must give exit code 2, exactly one non-empty line on stderr, nothing on stdout and never
a traceback or a hang. Valid input, however odd (regions outside the workspace or
overlapping, trajectories shorter than the formula's horizon), must give the number an
independent computation gives: :func:`strategies.naive_signal` (plain loops, no shared
code), a re-simulation of the returned controls, a per-row rollout of the controller.

Everything is written under pytest's temporary directories; data/ is only read. The fuzz tier
(test_fuzz_scale.py, ``make test TIER=fuzz``) runs over 10,000 more generated inputs for the
contract alone (exit code, one stderr line, JSON); what it found is kept at the end of this file.
"""

from __future__ import annotations

import contextlib
import datetime
import io
import json
import math
import pickle
import subprocess
import sys
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import pandas as pd
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import stl
from control.systems import Unicycle, rollout
from neural.checkpoint import load_checkpoint, save_checkpoint
from neural.model import ModelConfig
from oracle.dataset import load_manifest
from stl.syntax import Always, And, Eventually, InBox, InRegion, Not, Or, Until
from study.cli import main

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "stl"))
from strategies import T, alt_text, boxes, formulas, intervals, naive_signal, trajectories  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
DEV = ROOT / "data" / "dev.parquet"
MODEL = ModelConfig(encoder="seq", attention=True, encoder_hidden=32, embed_dim=16)

# Library calls made here directly fail on a RuntimeWarning (numpy overflow, ...); inside study()
# every warning counts as the stderr lines a real run would print.
pytestmark = pytest.mark.filterwarnings("error::RuntimeWarning")

FUZZ = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much,
                                                  HealthCheck.data_too_large])


# ------------------------------------------------------------------ helpers ----


@dataclass(frozen=True)
class Run:
    code: int
    out: str
    err: str
    seconds: float


def study(*argv: object) -> Run:
    """``study ARGV`` in-process; warnings count as the stderr lines a real run would print."""
    out, err = io.StringIO(), io.StringIO()
    start = time.perf_counter()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err), \
            warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for hidden in (DeprecationWarning, PendingDeprecationWarning, ImportWarning, ResourceWarning):
            warnings.filterwarnings("ignore", category=hidden)  # as Python's default filters do
        code = main([str(a) for a in argv])
    shown = "".join(warnings.formatwarning(w.message, w.category, w.filename, w.lineno) for w in caught)
    return Run(code, out.getvalue(), shown + err.getvalue(), time.perf_counter() - start)


def refused(run: Run, *needles: str) -> str:
    """Exit 2, nothing on stdout, one non-empty line on stderr (containing every needle)."""
    assert run.code == 2, run
    assert run.out == "", run
    lines = run.err.splitlines()
    assert len(lines) == 1 and lines[0].strip(), run.err
    assert "Traceback" not in run.err
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


def answered(run: Run) -> dict:
    """Exit 0 and exactly one JSON object on stdout."""
    assert run.code == 0, run
    assert run.out.count("\n") == 1, run.out
    return json.loads(run.out)


def json_number_is(got: object, want: float) -> bool:
    """A --json number against the exact value: within 1e-12, or null for a non-finite one."""
    return got is None if not math.isfinite(want) else got == pytest.approx(want, rel=1e-12, abs=1e-12)


def write_csv(path: Path, states: np.ndarray, header: bool = False) -> Path:
    rows = [",".join(repr(float(v)) for v in row) for row in states]
    path.write_text(("qx,qy,theta\n" if header else "") + "\n".join(rows) + "\n")
    return path


def write_json(path: Path, obj: object) -> Path:
    path.write_text(json.dumps(obj))  # NaN and Infinity are written as such, as a hostile file would
    return path


@pytest.fixture(scope="module", autouse=True)
def one_thread(one_torch_thread: None) -> None:
    """Tiny models run fastest on one thread, above all on a loaded machine (training sets 1 too)."""


@pytest.fixture(scope="module")
def work(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("fuzz")


@pytest.fixture(scope="module")
def ckpt(work: Path) -> Path:
    from neural.model import STLController

    torch.manual_seed(0)
    path = work / "model.pt"
    save_checkpoint(path, STLController(MODEL), None, {})
    return path


@pytest.fixture(scope="module")
def gnn_ckpt(work: Path) -> Path:
    from neural.model import STLController

    torch.manual_seed(0)
    path = work / "gnn.pt"
    save_checkpoint(path, STLController(ModelConfig(encoder="gnn", attention=False, encoder_hidden=16)), None, {})
    return path


@pytest.fixture(scope="module")
def tiny_set(work: Path) -> Path:
    """The first rows of the committed dev set (a copy: data/ is never written)."""
    path = work / "tiny.parquet"
    pd.read_parquet(DEV).head(6).to_parquet(path, index=False)
    return path


#: Boxes in or near the workspace (often overlapping) and far outside it.
region_boxes = st.one_of(
    boxes(),
    st.tuples(st.floats(-1e6, 1e6), st.floats(0, 1e6), st.floats(-1e6, 1e6), st.floats(0, 1e6)).map(
        lambda t: (t[0], t[0] + t[1], t[2], t[2] + t[3])),
)
regions_maps = st.fixed_dictionaries({n: region_boxes for n in ("A", "B", "C")})


def _encodable(max_leaves: int = 4) -> st.SearchStrategy:
    """Formulas in the controllers' vocabulary (boxes only) that fit T = 16."""
    atoms = st.one_of(st.sampled_from([InRegion("A"), InRegion("B")]), boxes().map(lambda b: InBox(*b)))
    iv = intervals(max_bound=4)

    def extend(children: st.SearchStrategy) -> st.SearchStrategy:
        return st.one_of(
            children.map(Not), st.builds(And, children, children), st.builds(Or, children, children),
            st.builds(lambda ab, c: Eventually(ab[0], ab[1], c), iv, children),
            st.builds(lambda ab, c: Always(ab[0], ab[1], c), iv, children),
            st.builds(lambda ab, left, right: Until(ab[0], ab[1], left, right), iv, children, children),
        )

    return st.recursive(atoms, extend, max_leaves=max_leaves).filter(lambda f: f.horizon <= T)


# ------------------------------------------------------------ study check ----


@settings(max_examples=40, **FUZZ)
@given(phi=formulas(max_leaves=8), regions=regions_maps, states=trajectories(), header=st.booleans(),
       seed=st.integers(0, 2**32 - 1))
def test_check_valid_input_gives_the_exact_number(work: Path, phi, regions, states, header, seed) -> None:
    """Any horizon (windows past T are cut, as the contract says), any regions, 1..17 steps."""
    traj = write_csv(work / "traj.csv", states, header)
    regs = write_json(work / "regions.json", {k: list(v) for k, v in regions.items()})
    got = answered(study("check", alt_text(phi, np.random.default_rng(seed)), "--trajectory", traj,
                         "--regions", regs, "--json"))
    want = naive_signal(phi, states, regions)[0]
    assert set(got) == {"robustness"}
    assert json_number_is(got["robustness"], want), (got, want)


def test_check_huge_interval_on_a_short_trace(work: Path) -> None:
    traj = write_csv(work / "short.csv", np.array([[0.0, 0, 0], [2.5, 0, 0], [1.0, 0, 0]]))
    for text, want in [("F[0,1000000000] x[0] > 1", 1.5), ("G[0,1000000000] x[0] > 1", -1.0),
                       ("F[5,1000000000] x[0] > 1", -math.inf), ("G[999999999,1000000000] x[0] > 1", math.inf)]:
        got = answered(study("check", text, "--trajectory", traj, "--json"))["robustness"]
        assert got == (want if math.isfinite(want) else None)  # --json: non-finite is null
        text_out = study("check", text, "--trajectory", traj)
        assert text_out.code == 0 and text_out.out.startswith(f"robustness: {want:.6g} ("), text_out  # the sign
    refused(study("check", "F[0,1000000001] x[0] > 1", "--trajectory", traj), "exceeds the limit")
    refused(study("check", "F[0," + "9" * 5000 + "] x[0] > 1", "--trajectory", traj), "exceeds the limit")


BAD_NUMBERS = ["nan", "NaN", "inf", "-inf", "Infinity", "-Infinity", "1e999", "-1e400"]


@settings(max_examples=30, **FUZZ)
@given(states=trajectories(), data=st.data())
def test_check_trajectory_with_nan_or_inf_is_refused(work: Path, states, data) -> None:
    rows = [[repr(float(v)) for v in row] for row in states]
    i = data.draw(st.integers(0, len(rows) - 1))
    j = data.draw(st.integers(0, len(rows[0]) - 1))
    rows[i][j] = data.draw(st.sampled_from(BAD_NUMBERS))
    traj = work / "bad.csv"
    traj.write_text("\n".join(",".join(r) for r in rows) + "\n")
    refused(study("check", "F[0,3] x[0] > 0", "--trajectory", traj), "NaN or infinite")


@settings(max_examples=30, **FUZZ)
@given(states=trajectories(st.integers(2, T + 1)), kind=st.sampled_from(["short row", "long row", "text cell", "narrow"]),
       data=st.data())
def test_check_trajectory_of_the_wrong_shape_is_refused(work: Path, states, kind, data) -> None:
    rows = [[repr(float(v)) for v in row] for row in states]
    i = data.draw(st.integers(0, len(rows) - 1))
    formula, needle = "F[0,3] in(0, 1, 0, 1)", "columns"
    if kind == "short row":
        rows[i] = rows[i][:-1]
    elif kind == "long row":
        rows[i] = rows[i] + ["0.5"]
    elif kind == "text cell":
        rows[i][data.draw(st.integers(0, 2))] = data.draw(st.sampled_from(["abc", "", "0x10", "1.5.5", "--1", "[1]"]))
        needle = "not a number"
    else:  # too few columns for what the formula reads
        k = data.draw(st.integers(1, 3))
        rows = [r[:k] for r in rows]
        index = k + data.draw(st.integers(0, 10**9 - 3))
        formula, needle = data.draw(st.sampled_from([(f"F[0,2] x[{index}] > 0", f"state component {index}"),
                                                     ("in(0, 1, 0, 1)", "state component 1")]))
        if k >= 2 and formula.startswith("in"):
            formula, needle = f"x[{index}] < 1", f"state component {index}"
    traj = work / "shape.csv"
    traj.write_text("\n".join(",".join(r) for r in rows) + "\n")
    refused(study("check", formula, "--trajectory", traj), needle)


@pytest.mark.parametrize("text", ["", "\n\n\n", "qx,qy,theta\n", " , , \n"], ids=["empty", "blank", "header", "commas"])
def test_check_trajectory_without_steps_is_refused(work: Path, text: str) -> None:
    traj = work / "empty.csv"
    traj.write_text(text)
    refused(study("check", "x[0] > 0", "--trajectory", traj), "no data rows")


@settings(max_examples=30, **FUZZ)
@given(blob=st.binary(max_size=2000), which=st.sampled_from(["trajectory", "regions"]))
def test_check_random_bytes_files_are_refused(work: Path, blob: bytes, which: str) -> None:
    bad = work / "blob.bin"
    bad.write_bytes(b"\xff\xfe" + blob)  # never UTF-8, so never a valid file by chance
    good_traj = write_csv(work / "ok.csv", np.zeros((3, 3)))
    if which == "trajectory":
        refused(study("check", "x[0] > 0", "--trajectory", bad), "trajectory file")
    else:
        refused(study("check", "x[0] > 0", "--trajectory", good_traj, "--regions", bad), "regions file")


# ------------------------------------------------------------------ regions ----

BAD_BOXES = st.one_of(
    st.tuples(st.integers(0, 3), st.sampled_from([math.nan, math.inf, -math.inf])).map(
        lambda t: [float(t[1]) if k == t[0] else [0.0, 1.0, 0.0, 1.0][k] for k in range(4)]),
    st.tuples(st.floats(-10, 10), st.floats(0.001, 10)).map(lambda t: [t[0], t[0] - t[1], 0.0, 1.0]),  # x0 > x1
    st.tuples(st.floats(-10, 10), st.floats(0.001, 10)).map(lambda t: [0.0, 1.0, t[0], t[0] - t[1]]),  # y0 > y1
    st.lists(st.floats(0, 1), max_size=8).filter(lambda v: len(v) != 4),
    st.sampled_from(["1234", "0,1,0,1", [True, 1, 0, 1], ["0", "1", "0", "1"], [[0], [1], [0], [1]],
                     {"x0": 0, "x1": 1, "y0": 0, "y1": 1}, None, 5, [0, 1, 0, 10**400], [1e400, 1e401, 0, 1]]),
)


@settings(max_examples=40, **FUZZ)
@given(box=BAD_BOXES, name=st.sampled_from(["A", "B", "Zed"]), command=st.sampled_from(["check", "solve", "control"]))
def test_bad_region_boxes_are_refused(work: Path, ckpt: Path, box, name: str, command: str) -> None:
    regions = {"A": [0.0, 1.0, 0.0, 1.0], name: box}
    path = work / "bad_regions.json"
    path.write_text(json.dumps(regions))  # 10**400 is written as its 401 digits
    traj = write_csv(work / "ok.csv", np.zeros((3, 3)))
    args = {"check": ["--trajectory", traj], "solve": [], "control": ["--model", ckpt]}[command]
    refused(study(command, "F[0,2] in(A)", *args, "--regions", path), "regions file", f"region '{name}'")


@pytest.mark.parametrize("text, needle", [
    ("[]", "JSON object"), ("null", "JSON object"), ('"A"', "JSON object"), ("3", "JSON object"),
    ('{"A": [0, 1, 0, 1], "A": [2, 3, 2, 3]}', "'A' is given twice"), ("{", "not valid JSON"),
    ('{"A": [0, 1, 0, ' + "1" * 5000 + "]}", "regions file"), ("", "not valid JSON"),
])
def test_malformed_regions_files_are_refused(work: Path, text: str, needle: str) -> None:
    path = work / "malformed.json"
    path.write_text(text)
    traj = write_csv(work / "ok.csv", np.zeros((3, 3)))
    refused(study("check", "F[0,2] in(A)", "--trajectory", traj, "--regions", path), "regions file", needle)


@settings(max_examples=30, **FUZZ)
@given(name=st.from_regex(r"[A-Za-z_][A-Za-z0-9_]{0,12}", fullmatch=True).filter(lambda n: n not in ("A", "B")),
       with_file=st.booleans(), command=st.sampled_from(["check", "solve", "control"]))
def test_unknown_region_names_are_named(work: Path, ckpt: Path, name: str, with_file: bool, command: str) -> None:
    path = write_json(work / "known.json", {"A": [0.0, 1.0, 0.0, 1.0], "B": [2.0, 3.0, 2.0, 3.0]})
    traj = write_csv(work / "ok.csv", np.zeros((3, 3)))
    args = {"check": ["--trajectory", traj], "solve": [], "control": ["--model", ckpt]}[command]
    regions = ["--regions", path] if with_file else []
    refused(study(command, f"G[0,2] in(A) & F[0,2] in({name})", *args, *regions),
            f"unknown region '{'A' if not with_file else name}'")


# ------------------------------------------------- horizons, nesting, numbers ----


@settings(max_examples=30, **FUZZ)
@given(phi=formulas(max_leaves=5), extra=st.integers(0, 10**6), op=st.sampled_from(["F", "G"]),
       regions=regions_maps, states=trajectories(st.just(T + 1)))
def test_horizon_beyond_T_is_refused_for_synthesis_and_monitored_by_check(work: Path, ckpt: Path, phi, extra, op,
                                                                           regions, states) -> None:
    long = (Eventually if op == "F" else Always)(0, T + 1 + extra, phi)
    regs = write_json(work / "regions.json", {k: list(v) for k, v in regions.items()})
    text = str(long)
    refused(study("solve", text, "--regions", regs), f"horizon {long.horizon} exceeds")
    refused(study("control", text, "--model", ckpt, "--regions", regs), f"horizon {long.horizon} exceeds")
    traj = write_csv(work / "traj.csv", states)
    got = answered(study("check", text, "--trajectory", traj, "--regions", regs, "--json"))
    assert json_number_is(got["robustness"], naive_signal(long, states, regions)[0]), got


DEEP = {
    "not": "!" * 10_000 + "in(A)",
    "brackets": "(" * 10_000 + "in(A)" + ")" * 10_000,
    "eventually": "F[0,1] " * 10_000 + "in(A)",
    "and-chain": "in(A) & " * 10_000 + "in(A)",
    "until": "in(A) U[0,1] (" * 10_000 + "in(A)" + ")" * 10_000,
}


@pytest.mark.parametrize("shape, command", [(s, "check") for s in sorted(DEEP)]
                         + [(s, c) for s in ("not", "brackets") for c in ("solve", "control")])
def test_ten_thousand_levels_give_one_line_fast(work: Path, ckpt: Path, shape: str, command: str) -> None:
    regs = write_json(work / "a.json", {"A": [0, 1, 0, 1]})
    args = {"check": ["--trajectory", write_csv(work / "ok.csv", np.zeros((3, 3)))], "solve": [],
            "control": ["--model", ckpt]}[command]
    run = study(command, DEEP[shape], *args, "--regions", regs)
    refused(run, "position")
    assert run.seconds < 10.0  # linear in the text (~0.3 s here); a hang would be far slower


@pytest.mark.parametrize("text", [
    "x[0] > nan", "x[0] < inf", "x[0] >= -inf", "x[0] <= 1e999", "in(0, inf, 0, 1)", "in(nan, 1, 0, 1)",
    "in(0, 1, 0, -1e400)", "F[0,1e3] in(A)", "F[0.5,2] in(A)", "x[1.0] > 0", "x[-1] > 0", "in(2, 1, 0, 1)",
])
def test_non_finite_or_malformed_numbers_in_formulas_are_refused(work: Path, text: str) -> None:
    traj = write_csv(work / "ok.csv", np.zeros((3, 3)))
    regs = write_json(work / "a.json", {"A": [0, 1, 0, 1]})
    refused(study("check", text, "--trajectory", traj, "--regions", regs), "position")


# -------------------------------------------------------------- checkpoints ----


@settings(max_examples=30, **FUZZ)
@given(kind=st.sampled_from(["random", "truncated", "flipped"]), data=st.data(),
       command=st.sampled_from(["evaluate", "control"]))
def test_corrupt_checkpoint_files(work: Path, ckpt: Path, tiny_set: Path, kind: str, data, command: str) -> None:
    """Random bytes and truncations are refused; a flipped byte is refused or loads weights that give true numbers."""
    good = ckpt.read_bytes()
    if kind == "random":
        blob = data.draw(st.binary(max_size=4096))
    elif kind == "truncated":
        blob = good[: data.draw(st.integers(0, len(good) - 1))]
    else:
        i = data.draw(st.integers(0, len(good) - 1))
        blob = good[:i] + bytes([good[i] ^ data.draw(st.integers(1, 255))]) + good[i + 1:]
    bad = work / "corrupt.pt"
    bad.write_bytes(blob)
    regs = write_json(work / "a.json", {"A": [2.0, 3.5, 0.5, 2.0]})
    args = ["evaluate", "--model", bad, "--dataset", tiny_set] if command == "evaluate" else \
        ["control", "F[0,16] in(A)", "--model", bad, "--regions", regs]
    run = study(*args, "--json")
    if kind != "flipped" or run.code != 0:
        refused(run, "checkpoint")
        return
    if command == "control":  # the weights loaded: the number must be that of the returned trajectory
        got = json.loads(run.out)
        states = np.array(got["states"])
        assert np.isfinite(states).all() and states.shape == (T + 1, 3)
        assert got["robustness"] == pytest.approx(naive_signal(stl.parse("F[0,16] in(A)"), states,
                                                               {"A": (2.0, 3.5, 0.5, 2.0)})[0], abs=1e-12)


def _payload(ckpt: Path) -> dict:
    return torch.load(ckpt, weights_only=True)


def _edit(change: Callable[[dict], object]) -> Callable[[dict], object]:
    """The payload ``change`` returns, or the payload it changed in place (when it returns None)."""
    def apply(p: dict) -> object:
        out = change(p)
        return p if out is None else out
    return apply


def _first(p: dict) -> str:
    return next(iter(p["weights"]))


CRAFTED = {
    "not a dict": _edit(lambda p: [1, 2, 3]),
    "a tensor": _edit(lambda p: torch.zeros(3)),
    "other format": _edit(lambda p: p.update(format="something/9")),
    "no model config": _edit(lambda p: p.pop("model_config")),
    "model config text": _edit(lambda p: p.update(model_config="seq")),
    "unknown encoder": _edit(lambda p: p["model_config"].update(encoder="bogus")),
    "size as text": _edit(lambda p: p["model_config"].update(encoder_hidden="32")),
    "size as bool": _edit(lambda p: p["model_config"].update(embed_dim=True)),
    "negative size": _edit(lambda p: p["model_config"].update(decoder_layers=-1)),
    "unknown field": _edit(lambda p: p["model_config"].update(evil=1)),
    "huge size": _edit(lambda p: p["model_config"].update(encoder_hidden=10**6)),
    "huge gnn steps": _edit(lambda p: p["model_config"].update(gnn_steps=10**9)),  # on the GNN checkpoint
    "nan scale": _edit(lambda p: p["model_config"].update(space_scale=float("nan"))),
    "no weights": _edit(lambda p: p.pop("weights")),
    "weights list": _edit(lambda p: p.update(weights=[1, 2])),
    "missing weight": _edit(lambda p: p["weights"].pop(_first(p))),
    "extra weight": _edit(lambda p: p["weights"].update(extra=torch.zeros(2))),
    "wrong shape": _edit(lambda p: p["weights"].update({_first(p): torch.zeros(1, 2, 3)})),
    "weight not a tensor": _edit(lambda p: p["weights"].update({_first(p): [1.0, 2.0]})),
    "nan weight": _edit(lambda p: p["weights"][_first(p)].view(-1).__setitem__(0, float("nan"))),
    "inf weight": _edit(lambda p: p["weights"][_first(p)].view(-1).__setitem__(3, float("inf"))),
    "integer weights": _edit(lambda p: p.update(weights={k: v.long() for k, v in p["weights"].items()})),
}


def test_foreign_pickle_gives_one_line(work: Path, tiny_set: Path) -> None:
    """A pickle torch did not write (protocol 4, a class outside the weights-only allowlist)."""
    bad = work / "foreign.pt"
    bad.write_bytes(pickle.dumps({"format": "stl-controller/1", "when": datetime.date(2020, 1, 1)}, protocol=4))
    refused(study("evaluate", "--model", bad, "--dataset", tiny_set), "not a readable controller checkpoint")
    refused(study("control", "F[0,3] in(0, 1, 0, 1)", "--model", bad), "not a readable controller checkpoint")


@pytest.mark.parametrize("case", sorted(CRAFTED))
def test_crafted_checkpoints_are_refused_quickly(work: Path, ckpt: Path, gnn_ckpt: Path, tiny_set: Path,
                                                 case: str) -> None:
    bad = work / f"crafted_{case.replace(' ', '_')}.pt"
    torch.save(CRAFTED[case](_payload(gnn_ckpt if "gnn" in case else ckpt)), bad)
    with pytest.raises(ValueError, match="checkpoint"):
        load_checkpoint(bad)
    regs = write_json(work / "a.json", {"A": [2.0, 3.5, 0.5, 2.0]})
    for args in (["evaluate", "--model", bad, "--dataset", tiny_set],
                 ["control", "F[0,16] in(A)", "--model", bad, "--regions", regs]):
        run = study(*args)
        refused(run, "checkpoint")
        assert run.seconds < 10.0  # nothing of the crafted size was allocated or run (~0.05 s here)


@settings(max_examples=25, **FUZZ)
@given(phi=_encodable(), regions=st.fixed_dictionaries({"A": region_boxes, "B": region_boxes}))
def test_control_numbers_are_those_of_the_returned_trajectory(work: Path, ckpt: Path, phi, regions) -> None:
    """Regions anywhere (outside the workspace, overlapping): the robustness is that of the rollout."""
    regs = write_json(work / "ab.json", {k: list(v) for k, v in regions.items()})
    got = answered(study("control", str(phi), "--model", ckpt, "--regions", regs, "--json"))
    controls, states = np.array(got["controls"]), np.array(got["states"])
    assert controls.shape == (T, 2) and states.shape == (T + 1, 3)
    assert np.abs(controls[:, 0]).max() <= 1.5 + 1e-6 and np.abs(controls[:, 1]).max() <= math.pi / 2 + 1e-6
    np.testing.assert_allclose(rollout(Unicycle(), controls), states, atol=1e-4)  # float32 rollout
    want = naive_signal(phi, states, regions)[0]
    assert json_number_is(got["robustness"], want), (got["robustness"], want)
    assert got["satisfied"] == (want > 0)


# ----------------------------------------------------------------- datasets ----


@settings(max_examples=30, **FUZZ)
@given(kind=st.sampled_from(["random parquet", "random csv", "truncated parquet", "flipped footer"]), data=st.data())
def test_corrupt_dataset_files_are_refused(work: Path, ckpt: Path, kind: str, data) -> None:
    good = DEV.read_bytes()
    if kind.startswith("random"):
        blob = data.draw(st.binary(max_size=4096))
        if kind == "random csv":
            blob = b"\xff" + blob
    elif kind == "truncated parquet":
        blob = good[: data.draw(st.integers(0, len(good) - 1))]
    else:  # the footer holds the schema: damage one of its last bytes
        i = len(good) - data.draw(st.integers(1, 8))
        blob = good[:i] + bytes([good[i] ^ data.draw(st.integers(1, 255))]) + good[i + 1:]
    bad = work / ("corrupt.csv" if kind == "random csv" else "corrupt.parquet")
    bad.write_bytes(blob)
    refused(study("evaluate", "--model", ckpt, "--dataset", bad, "--json"), "dataset", str(bad.name))


ROW = {"formula": "F[0,5] in(A)", "regions": '{"A": [0, 1, 0, 1]}', "type": "F(in)"}
BAD_FRAMES = {
    "no columns": (pd.DataFrame({"a": [1], "b": [2]}), "lacks the column(s)"),
    "no regions": (pd.DataFrame({"formula": [ROW["formula"]]}), "lacks the column(s) ['regions']"),
    "no rows": (pd.DataFrame({"formula": pd.Series([], dtype=str), "regions": pd.Series([], dtype=str)}),
                "has no specifications"),
    "formula int": (pd.DataFrame({"formula": [1], "regions": [ROW["regions"]]}), "row 1"),
    "formula missing": (pd.DataFrame({"formula": [ROW["formula"], None], "regions": [ROW["regions"]] * 2}), "row 2"),
    "formula garbage": (pd.DataFrame({"formula": ["F[0,5 in(A)"], "regions": [ROW["regions"]]}), "row 1: position"),
    "formula nan number": (pd.DataFrame({"formula": ["x[0] > nan"], "regions": ["{}"]}), "row 1: position 7"),
    "regions int": (pd.DataFrame({"formula": [ROW["formula"]], "regions": [5]}), "row 1"),
    "regions missing": (pd.DataFrame({"formula": [ROW["formula"]], "regions": [None]}), "row 1"),
    "regions bad json": (pd.DataFrame({"formula": [ROW["formula"]], "regions": ['{"A": [0, 1,']}), "not valid JSON"),
    "regions list": (pd.DataFrame({"formula": [ROW["formula"]], "regions": ["[0, 1, 0, 1]"]}), "JSON object"),
    "region text box": (pd.DataFrame({"formula": [ROW["formula"]], "regions": ['{"A": "1234"}']}), "region 'A'"),
    "region nan": (pd.DataFrame({"formula": [ROW["formula"]], "regions": ['{"A": [NaN, 1, 0, 1]}']}), "non-finite"),
    "region empty box": (pd.DataFrame({"formula": [ROW["formula"]], "regions": ['{"A": [1, 0, 0, 1]}']}), "empty"),
    "region twice": (pd.DataFrame({"formula": [ROW["formula"]], "regions": ['{"A": [0,1,0,1], "A": [2,3,2,3]}']}),
                     "twice"),
    "unknown region": (pd.DataFrame({"formula": ["F[0,5] in(B)"], "regions": [ROW["regions"]]}), "unknown region 'B'"),
    "type missing": (pd.DataFrame({**{k: [v] * 2 for k, v in ROW.items()}, "type": ["F(in)", None]}), "row 2: type"),
    "type list": (pd.DataFrame({**{k: [v] for k, v in ROW.items()}, "type": [[1, 2]]}), "row 1: type"),
    "horizon beyond T": (pd.DataFrame({"formula": ["F[0,17] in(A)"], "regions": [ROW["regions"]]}), "horizon 17"),
    "outside vocabulary": (pd.DataFrame({"formula": ["x[0] > 1"], "regions": ["{}"]}), "vocabulary"),
    "huge box": (pd.DataFrame({"formula": ["F[0,5] in(A)"], "regions": ['{"A": [0, 1e300, 0, 1]}']}), "too large"),
}


@pytest.mark.parametrize("case, suffix", [(c, s) for c in sorted(BAD_FRAMES) for s in (".parquet", ".csv")
                                           if (c, s) != ("type list", ".csv")])  # CSV text '[1, 2]' is a name
def test_datasets_with_wrong_columns_or_values_are_refused(work: Path, ckpt: Path, case: str, suffix: str) -> None:
    frame, needle = BAD_FRAMES[case]
    path = work / f"bad_{case.replace(' ', '_')}{suffix}"
    frame.to_parquet(path, index=False) if suffix == ".parquet" else frame.to_csv(path, index=False)
    refused(study("evaluate", "--model", ckpt, "--dataset", path, "--json"), needle)


@pytest.mark.parametrize("text", ["\xff\xfe garbage", 'formula,regions\n"never closed', "", "formula,regions\n",
                                  "formula,regions,x\n1,2\n3,4,5,6,7\n", "a;b;c\n1;2;3\n"])
def test_garbage_csv_datasets_are_refused(work: Path, ckpt: Path, text: str) -> None:
    path = work / "garbage.csv"
    path.write_bytes(text.encode("latin-1"))
    refused(study("evaluate", "--model", ckpt, "--dataset", path), "dataset")


@settings(max_examples=12, **FUZZ)
@given(specs=st.lists(st.tuples(_encodable(3), st.fixed_dictionaries({"A": region_boxes, "B": region_boxes})),
                      min_size=1, max_size=5),
       suffix=st.sampled_from([".parquet", ".csv"]))
def test_evaluate_numbers_match_a_rollout_per_row(work: Path, ckpt: Path, specs, suffix: str) -> None:
    frame = pd.DataFrame({"formula": [str(phi) for phi, _ in specs],
                          "regions": [json.dumps({k: list(v) for k, v in r.items()}) for _, r in specs],
                          "type": [f"t{i % 2}" for i in range(len(specs))]})
    path = work / f"valid{suffix}"
    frame.to_parquet(path, index=False) if suffix == ".parquet" else frame.to_csv(path, index=False)
    got = answered(study("evaluate", "--model", ckpt, "--dataset", path, "--json"))
    model, _ = load_checkpoint(ckpt)
    model.eval()
    rho = []
    with torch.no_grad():
        for phi, regions in specs:
            states = model(model.prepare([phi], [regions])).states[0].double().numpy()
            rho.append(naive_signal(phi, states, regions)[0])
    rho = np.array(rho)
    assert got["n"] == len(specs)
    assert got["mean_robustness"] == pytest.approx(rho.mean(), rel=1e-5, abs=1e-5)
    assert got["success_rate"] == pytest.approx((rho > 0).mean())
    assert sum(v["n"] for v in got["per_template"].values()) == len(specs)


def _demos(work: Path, name: str, change: Callable[[pd.DataFrame], pd.DataFrame]) -> Path:
    frame = pd.read_parquet(ROOT / "data" / "train_demos_40.parquet").head(3)
    frame = change(frame)
    path = work / f"demos_{name}.parquet"
    frame.to_parquet(path, index=False)
    return path


@pytest.mark.parametrize("case", ["nan control", "short trajectory", "no states", "controls missing", "eval set"])
def test_train_refuses_corrupt_datasets(work: Path, case: str) -> None:
    bad = work / "cut.parquet"
    bad.write_bytes(DEV.read_bytes()[:1000])
    demos = {
        "nan control": lambda f: f.assign(controls=[[[math.nan, 0.0]] * T] * len(f)),
        "short trajectory": lambda f: f.assign(states=[s[:5] for s in f.states]),
        "no states": lambda f: f.drop(columns=["states"]),
        "controls missing": lambda f: f.assign(controls=[None] * len(f)),
    }
    out = work / f"run_{case.replace(' ', '_')}"
    if case == "eval set":
        run = study("train", "--model", "seq", "--iterations", "1", "--eval-set", bad, "--out", out)
        refused(run, "cannot read dataset")
        return
    path = _demos(work, case.replace(" ", "_"), demos[case])
    run = study("train", "--model", "seq", "--objective", "oracle", "--demonstrations", path, "--iterations", "1",
                "--imitation-iterations", "1", "--eval-set", DEV, "--out", out)
    refused(run, "demonstrations")
    assert not (out / "checkpoint.pt").exists()


# ----------------------------------------------------------------- manifest ----


def _copy_set(work: Path, name: str) -> Path:
    folder = work / name
    folder.mkdir(exist_ok=True)
    for suffix in (".parquet", ".attempts.parquet", ".manifest.json"):
        (folder / f"dev{suffix}").write_bytes((ROOT / "data" / f"dev{suffix}").read_bytes())
    return folder / "dev"


@settings(max_examples=25, **FUZZ)
@given(kind=st.sampled_from(["truncated", "flipped", "appended", "deleted"]),
       which=st.sampled_from([".parquet", ".attempts.parquet"]), data=st.data())
def test_manifest_refuses_changed_files_naming_them(work: Path, kind: str, which: str, data) -> None:
    out = _copy_set(work, "manifest")
    assert load_manifest(out)["counts"]["certified"] == 110  # the pristine copy checks out
    f = out.with_name(f"dev{which}")
    blob = f.read_bytes()
    if kind == "truncated":
        f.write_bytes(blob[: data.draw(st.integers(0, len(blob) - 1))])
    elif kind == "flipped":
        i = data.draw(st.integers(0, len(blob) - 1))
        f.write_bytes(blob[:i] + bytes([blob[i] ^ data.draw(st.integers(1, 255))]) + blob[i + 1:])
    elif kind == "appended":
        f.write_bytes(blob + data.draw(st.binary(min_size=1, max_size=64)))
    else:
        f.unlink()
    with pytest.raises(ValueError, match=f"dev{which.replace('.', '[.]')} does not match its manifest"):
        load_manifest(out)


MANIFESTS = {
    "a list": "[]", "null": "null", "empty object": "{}", "files a list": '{"files": []}',
    "no set entry": '{"files": {"attempts": {"path": "dev.attempts.parquet", "sha256": "0"}}}',
    "entry text": '{"files": {"set": "dev.parquet"}}',
    "no hash": '{"files": {"set": {"path": "dev.parquet"}}}',
    "path outside": '{"files": {"set": {"path": "../dev.parquet", "sha256": "0"}}}',
    "path parent": '{"files": {"set": {"path": "..", "sha256": "0"}}}',
    "path number": '{"files": {"set": {"path": 5, "sha256": "0"}}}',
    "not json": "{files", "not utf-8": "\udcff",
}


@pytest.mark.parametrize("case", sorted(MANIFESTS))
def test_malformed_manifests_are_refused(work: Path, case: str) -> None:
    out = _copy_set(work, "malformed")
    path = out.with_name("dev.manifest.json")
    path.write_bytes(MANIFESTS[case].encode("utf-8", "surrogateescape"))
    with pytest.raises(ValueError, match="manifest") as info:
        load_manifest(out)
    assert "dev.manifest.json" in str(info.value) and "\n" not in str(info.value)


# ------------------------------------------------------------------ options ----


@settings(max_examples=30, **FUZZ)
@given(option=st.sampled_from(["--lr", "--lr-final", "--clip", "--beta-start", "--beta-end", "--rho-cap",
                               "--imitation-weight", "c", "max-steps"]),
       value=st.sampled_from(["nan", "inf", "-inf", "NaN", "1e999"]), steps=st.integers(-10**6, -1))
def test_non_finite_options_are_refused(work: Path, ckpt: Path, option: str, value: str, steps: int) -> None:
    if option == "c":
        run = study("control", "F[0,16] in(A)", "--model", ckpt, "--adapt", "--c", value)
    elif option == "max-steps":
        run = study("control", "F[0,16] in(A)", "--model", ckpt, "--adapt", "--max-steps", steps)
    else:  # refused before any training starts
        out = work / "never"
        run = study("train", "--model", "seq", option, value, "--out", out)
        assert not out.exists()
    refused(run)


# ---------------------------------------------------------- real processes ----


def test_a_real_process_gives_one_line_and_exit_2(tmp_path: Path) -> None:
    """The in-process runs above stand for real ones; two subprocesses (no torch import) show it."""
    for args in (["check", "!" * 10_000 + "in(A)", "--trajectory", str(tmp_path / "none.csv")],
                 ["check", "x[0] > 0", "--trajectory", str(tmp_path / "none.csv")]):
        proc = subprocess.run([sys.executable, "-m", "study.cli", *args], capture_output=True, text=True, timeout=120,
                              cwd=ROOT)
        assert proc.returncode == 2 and proc.stdout == ""
        assert len(proc.stderr.splitlines()) == 1 and "Traceback" not in proc.stderr, proc.stderr


# ------------------------------------------- found by the fuzz tier (test_fuzz_scale.py) ----


@pytest.mark.parametrize("kind", [["unicycle"], {"name": "unicycle"}, 3, None, True])
def test_a_problem_file_whose_kind_is_not_a_name_is_refused(work: Path, kind: object) -> None:
    """A list or an object as the system kind raised TypeError (unhashable) before it was checked."""
    path = write_json(work / "kind.json", {"system": {"kind": kind}, "T": 3})
    refused(study("solve", "F[0,2] in(A)", "--problem", path), "problem file", "unknown system kind")


def test_learning_curves_with_an_empty_label_print_no_warning(work: Path) -> None:
    """An empty LABEL drew a legend with no entries, and matplotlib warned on stderr."""
    log = work / "log.csv"
    log.write_text("iteration,wall_s,success_rate,mean_robustness\n0,1.0,0.5,0.1\n1,2.0,0.6,0.2\n")
    run = study("plot", "learning-curves", "--log", log, "", "--out", work / "curves.png", "--json")
    assert answered(run) == {"out": str(work / "curves.png"), "curves": 1}
    assert run.err == ""
