"""Session-wide hooks: the skip gate CI runs under, the fuzz tier's count table, and a clean
process for every test.

* ``STUDY_CI_STRICT_SKIPS=1`` (set by ``.ci/run``): a skipped test whose node id matches no
  entry of ``tests/skip_allowlist.txt`` fails the session, listed with its reason; a silent
  skip (a missing environment, a missing package) would otherwise pass CI unnoticed.
* Tests that count generated inputs add to the ``fuzz_counter`` fixture; the terminal summary
  prints the table (inputs per kind and outcome), so CI logs show how many ran.
* With pytest-randomly active, the summary repeats its seed (``-q`` hides the header that has it).
* Every test leaves the process as it found it: our packages' module-level settings (the
  UPPER_CASE names a benchmark or a test may set, such as ``neural.fast.SMALL_PRODUCTS``), torch's
  thread count, default dtype and grad mode, and numpy's error handling are restored after each
  test, so that no test's outcome depends on which tests ran before it.
"""

from __future__ import annotations

import os
import re
import signal
import sys
import warnings
from collections import Counter
from pathlib import Path
from typing import Any, Iterator

import numpy as np
import pytest

ALLOWLIST = Path(__file__).with_name("skip_allowlist.txt")
STRICT_ENV = "STUDY_CI_STRICT_SKIPS"

_counts: Counter[tuple[str, str]] = Counter()
_skips: list[tuple[str, str]] = []  # (node id, reason)


def read_allowlist(path: Path = ALLOWLIST) -> list[tuple[re.Pattern[str], str]]:
    """(node id pattern, reason) per entry; ValueError for an entry without a reason."""
    entries = []
    for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        pattern, sep, reason = line.partition(" | ")
        if not sep or not pattern.strip() or not reason.strip():
            raise ValueError(f"{path.name} line {n}: expected 'PATTERN | REASON', got {line!r}")
        regex = ".*".join(re.escape(part) for part in pattern.strip().split("*"))
        entries.append((re.compile(regex + r"\Z"), reason.strip()))
    return entries


def _skip_reason(report: pytest.TestReport | pytest.CollectReport) -> str:
    longrepr = report.longrepr
    if isinstance(longrepr, tuple) and len(longrepr) == 3:
        return str(longrepr[2]).removeprefix("Skipped: ")
    return str(longrepr)


def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    if report.skipped and not hasattr(report, "wasxfail"):
        _skips.append((report.nodeid, _skip_reason(report)))


def pytest_collectreport(report: pytest.CollectReport) -> None:
    if report.skipped:  # a module-level importorskip
        _skips.append((report.nodeid, _skip_reason(report)))


def _unlisted() -> list[tuple[str, str]]:
    allowed = read_allowlist()
    return [(node, why) for node, why in _skips if not any(p.match(node) for p, _ in allowed)]


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    if os.environ.get(STRICT_ENV) == "1" and _unlisted() and exitstatus == pytest.ExitCode.OK:
        session.exitstatus = pytest.ExitCode.TESTS_FAILED


def pytest_terminal_summary(terminalreporter, exitstatus: int, config: pytest.Config) -> None:
    seed = getattr(config.option, "randomly_seed", None) if config.pluginmanager.hasplugin("randomly") else None
    if isinstance(seed, int):  # the header says it too, but -q (make test) hides the header
        terminalreporter.write_line(f"random test order: Using --randomly-seed={seed} (the same order again: "
                                    f"make test PYTEST_ARGS=--randomly-seed={seed}; file order: -p no:randomly)")
    if _counts:
        kinds = sorted({k for k, _ in _counts})
        outcomes = sorted({o for _, o in _counts})
        first = max(len(k) for k in [*kinds, "input kind"])
        widths = [max(8, len(o)) for o in outcomes]
        terminalreporter.section("fuzz inputs run")

        def line(label: str, cells: list[object], total: object) -> None:
            terminalreporter.write_line(f"{label:<{first}}  " + "  ".join(f"{c:>{w}}" for c, w in zip(cells, widths))
                                        + f"  {total:>8}")

        line("input kind", outcomes, "total")
        for k in kinds:
            row = [_counts[k, o] for o in outcomes]
            line(k, row, sum(row))
        col = [sum(_counts[k, o] for k in kinds) for o in outcomes]
        line("total", col, sum(col))
    if os.environ.get(STRICT_ENV) == "1":
        unlisted = _unlisted()
        if unlisted:
            terminalreporter.section("skips not on tests/skip_allowlist.txt", red=True)
            for node, why in unlisted:
                terminalreporter.write_line(f"{node}: {why}", red=True)
            terminalreporter.write_line(f"{STRICT_ENV}=1: the {len(unlisted)} skip(s) above fail this run; "
                                        "install what they need in .ci/run or list them with a reason", red=True)


@pytest.fixture(scope="session")
def fuzz_counter() -> Counter[tuple[str, str]]:
    """The session's (input kind, outcome) counter, printed at the end (see the module docstring)."""
    return _counts


#: the packages whose module-level settings are restored
OURS = ("stl", "control", "specs", "oracle", "neural", "study", "infra", "benchmarks")
#: the signals whose handlers are restored after each test (one left changed would break every
#: later test of Ctrl-C; the test that left it is named in the warnings summary)
SIGNALS = (signal.SIGINT, signal.SIGTERM)


def _settings() -> dict[tuple[str, str], Any]:
    """(module, NAME) -> value for every UPPER_CASE module attribute of our loaded modules."""
    out = {}
    for name, mod in list(sys.modules.items()):
        if mod is None or name.split(".")[0] not in OURS:
            continue
        for attr, value in vars(mod).items():
            if attr.isupper() and not attr.startswith("__"):
                out[name, attr] = value
    return out


@pytest.fixture(autouse=True)
def _restore_process_state(request: pytest.FixtureRequest) -> Iterator[None]:
    import torch

    settings = _settings()
    threads, dtype, grad, errs = torch.get_num_threads(), torch.get_default_dtype(), torch.is_grad_enabled(), np.geterr()
    handlers = {sig: signal.getsignal(sig) for sig in SIGNALS}
    yield
    for sig, handler in handlers.items():
        if signal.getsignal(sig) is not handler:
            warnings.warn(f"{request.node.nodeid} left {signal.Signals(sig).name}'s handler as "
                          f"{signal.getsignal(sig)!r}; restored", stacklevel=1)
            signal.signal(sig, handler)
    for (name, attr), value in settings.items():
        mod = sys.modules.get(name)
        if mod is not None and vars(mod).get(attr, value) is not value:
            setattr(mod, attr, value)
    if torch.get_num_threads() != threads:
        torch.set_num_threads(threads)
    torch.set_default_dtype(dtype)
    torch.set_grad_enabled(grad)
    np.seterr(**errs)


@pytest.fixture(scope="module")
def one_torch_thread() -> Iterator[None]:
    """torch on one thread for a module's tests, as before them afterwards."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
