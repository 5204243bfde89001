"""SIGTERM as an interrupt, and interrupts held to a safe point (signals raised in this process)."""

from __future__ import annotations

import signal
from typing import Iterator

import pytest

from infra.signals import Terminated, deferred_interrupts, terminate_as_interrupt


@pytest.fixture(autouse=True)
def default_handlers() -> Iterator[None]:
    """Python's own handlers for the test, whatever the process inherited: a process started in the
    background of a non-interactive shell (``cmd &`` in a script, nohup) begins with SIGINT ignored,
    and an ignored signal is left ignored (deferred_interrupts respects it)."""
    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    yield
    for sig, handler in saved.items():
        signal.signal(sig, handler)


def test_an_ignored_signal_stays_ignored() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    with deferred_interrupts() as interrupted:
        signal.raise_signal(signal.SIGINT)
        assert not interrupted()
    assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN


def test_sigterm_raises_terminated_inside_the_block_only() -> None:
    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(Terminated):
        with terminate_as_interrupt():
            signal.raise_signal(signal.SIGTERM)
    assert signal.getsignal(signal.SIGTERM) is before
    assert issubclass(Terminated, KeyboardInterrupt)


@pytest.mark.parametrize("sig, raised", [(signal.SIGINT, KeyboardInterrupt), (signal.SIGTERM, Terminated)])
def test_a_signal_waits_for_the_safe_point_then_takes_effect(sig: int, raised: type) -> None:
    reached = []
    with pytest.raises(raised):
        with terminate_as_interrupt(), deferred_interrupts() as interrupted:
            for step in range(5):
                if interrupted():
                    break
                if step == 2:
                    signal.raise_signal(sig)
                reached.append(step)  # the step a signal came in still finishes
    assert reached == [0, 1, 2]
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_a_second_signal_takes_effect_at_once() -> None:
    reached = []
    with pytest.raises(KeyboardInterrupt):
        with deferred_interrupts():
            signal.raise_signal(signal.SIGINT)
            reached.append(1)
            signal.raise_signal(signal.SIGINT)
            reached.append(2)
    assert reached == [1]
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_a_block_without_signals_changes_nothing() -> None:
    with deferred_interrupts() as interrupted:
        assert not interrupted()
    with pytest.raises(RuntimeError):  # an error leaves the handlers restored
        with deferred_interrupts():
            raise RuntimeError("boom")
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
