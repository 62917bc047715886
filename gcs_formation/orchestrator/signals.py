"""Signals end a flight the way Ctrl-C does: hold, then land, outputs written.

``timeout``, systemd, CI runners and container stops send SIGTERM; a closed terminal sends
SIGHUP; Ctrl-C is SIGINT and Ctrl-\\ SIGQUIT. Under :func:`stop_on_signals` the first of
these raises :class:`StopRequested` (a ``KeyboardInterrupt``) in the main thread, which the
flight runner answers by holding and landing every vehicle; any later one is reported
through ``on_repeat`` and otherwise ignored, so it cannot cut the landing short (SIGKILL
still ends the process; the autopilots' own timeouts then act). A signal that was ignored
when we started (``nohup``, a shell's background job) stays ignored.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from types import FrameType

#: the signals that end a flight safely
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGQUIT)


class StopRequested(KeyboardInterrupt):
    """A signal asked us to end the flight; ``signal_name`` says which (e.g. 'SIGTERM')."""

    def __init__(self, signal_name: str) -> None:
        super().__init__(signal_name)
        self.signal_name = signal_name


@contextmanager
def stop_on_signals(on_repeat: Callable[[str], None] | None = None) -> Iterator[None]:
    """Within the block, the first stop signal raises :class:`StopRequested`; later ones
    call ``on_repeat(signal_name)``. Handlers are restored on exit. A no-op outside the
    main thread (Python delivers signals only there)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    raised: list[str] = []

    def handler(signum: int, _frame: FrameType | None) -> None:
        name = signal.Signals(signum).name
        if raised:
            if on_repeat is not None:
                on_repeat(name)
            return
        raised.append(name)
        raise StopRequested(name)

    previous = {}
    for sig in STOP_SIGNALS:
        current = signal.getsignal(sig)
        if current is signal.SIG_IGN:
            continue
        previous[sig] = current
        signal.signal(sig, handler)
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)
