"""stop_on_signals: the first stop signal raises StopRequested, later ones are only reported."""

from __future__ import annotations

import os
import signal
from collections.abc import Iterator

import pytest

from gcs_formation.orchestrator.signals import STOP_SIGNALS, StopRequested, stop_on_signals


@pytest.fixture
def not_ignored() -> Iterator[None]:
    """A harmless handler on every stop signal: a shell's background job (CI) starts with
    SIGINT and SIGQUIT ignored, and stop_on_signals leaves ignored signals ignored."""
    old = {s: signal.signal(s, lambda *_: None) for s in STOP_SIGNALS}
    yield
    for s, handler in old.items():
        signal.signal(s, handler)


@pytest.mark.parametrize("sig", STOP_SIGNALS, ids=lambda s: signal.Signals(s).name)
@pytest.mark.usefixtures("not_ignored")
def test_first_signal_stops_later_ones_are_reported_and_handlers_restored(sig: int) -> None:
    before = {s: signal.getsignal(s) for s in STOP_SIGNALS}
    repeats: list[str] = []
    with pytest.raises(StopRequested) as stopped, stop_on_signals(on_repeat=repeats.append):
        try:
            os.kill(os.getpid(), sig)
        except StopRequested:
            os.kill(os.getpid(), signal.SIGTERM)  # during the landing: must not stop it
            os.kill(os.getpid(), sig)
            raise
    assert stopped.value.signal_name == signal.Signals(sig).name
    assert repeats == ["SIGTERM", signal.Signals(sig).name]
    assert {s: signal.getsignal(s) for s in STOP_SIGNALS} == before


def test_a_signal_ignored_at_start_stays_ignored() -> None:
    old = signal.signal(signal.SIGHUP, signal.SIG_IGN)  # as under nohup
    try:
        with stop_on_signals():
            os.kill(os.getpid(), signal.SIGHUP)  # nothing happens
        assert signal.getsignal(signal.SIGHUP) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGHUP, old)
