"""Flight logs that survive a crash: events.jsonl and a MAVLink .tlog.

Both are flushed at least once per second (and on demand, e.g. on every failsafe), so a
``kill -9`` loses at most the last second. Every write is one whole record (a JSON line,
a timestamped frame), and a buffered file empties its buffer before a write that does
not fit, so it hands the kernel whole records only: what a crash leaves on disk ends at
a record boundary (short of a kill landing inside a multi-page ``write()`` call). ``fly``
hangs its other live files (the tlog, timeseries.csv) on the event log's flush
(:attr:`flush_hooks`), so the periodic flush and every failsafe's flush cover them too.

The .tlog format is the one MAVProxy and QGroundControl write and pymavlink's
``mavlogdump.py`` reads: for every frame an 8-byte big-endian timestamp in microseconds
since the Unix epoch, then the raw MAVLink bytes.
"""

from __future__ import annotations

import json
import struct
import time
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

_TLOG_STAMP = struct.Struct(">Q")


class _PeriodicallyFlushed:
    """A file flushed on :meth:`flush` and by :meth:`maybe_flush` once ``flush_period_s``
    [s, wall] have passed since the last flush (each write calls it; so should a loop
    that may go quiet, or the last writes wait for the next one)."""

    def __init__(self, fh: IO[Any], flush_period_s: float) -> None:
        self._fh = fh
        self._flush_period_s = flush_period_s
        self._last_flush = time.monotonic()
        #: called by every :meth:`flush`, before the file's own flush (other live files)
        self.flush_hooks: list[Callable[[], None]] = []

    def maybe_flush(self) -> None:
        if time.monotonic() - self._last_flush >= self._flush_period_s:
            self.flush()

    def flush(self) -> None:
        self._last_flush = time.monotonic()  # first: a hook that writes here must not recurse
        for hook in self.flush_hooks:
            hook()
        if not self._fh.closed:  # a hook's owner may flush after we closed (end of a run)
            self._fh.flush()

    def close(self) -> None:
        """Flush and close the file (the hooks are not run: their files close on their own)."""
        if not self._fh.closed:
            self._fh.flush()
            self._fh.close()


#: events an operator must see as they happen (a link, a failsafe, a change of leader)
ALERT_EVENTS = frozenset(
    {
        "link_lost",
        "link_restored",
        "heartbeat_lost",
        "heartbeat_restored",
        "failsafe_hold",
        "failsafe_land",
        "failsafe_rtl",
        "leader_lost",
        "leader_virtual",
        "leader_promoted",
        "formation_without",
        "formation_reformed",
        "graph_split",
        "fail_silent",
        "geofence_breach",
        "failsafe_abort",
        "end_unreachable",
        "abort",
        "takeoff_refused",
        "landing_spread",
        "reform_failed",
        "no_geofence",
        "no_speed_limit",
        "no_leader_heading",
        "prediction_checked",
    }
)


def alert_line(record: dict[str, Any]) -> str:
    """One human line for an event record: ``t = 33.0 s  leader_promoted: lost=1 leader=2 ...``."""
    fields = " ".join(f"{k}={v}" for k, v in record.items() if k not in ("wall", "t_s", "event"))
    return f"t = {record['t_s']:.1f} s  {record['event']}: {fields}".rstrip(": ")


class EventLog(_PeriodicallyFlushed):
    """Append-only JSON-lines event log; ``t_s`` is mission/flight time, ``wall`` Unix time.

    ``on_alert`` is called with every record of :data:`ALERT_EVENTS` as it is written (the
    operator's console), after the record is in the file's buffer."""

    def __init__(
        self,
        path: Path,
        flush_period_s: float = 1.0,
        on_alert: Callable[[dict[str, Any]], None] | None = None,
    ) -> None:
        super().__init__(path.open("a", encoding="utf-8"), flush_period_s)
        self.path = path
        self.count = 0
        self.on_alert = on_alert

    def write(self, kind: str, t_s: float, **fields: Any) -> None:
        record = {"wall": round(time.time(), 6), "t_s": round(t_s, 6), "event": kind, **fields}
        self._fh.write(json.dumps(record, default=str) + "\n")
        self.count += 1
        if self.on_alert is not None and kind in ALERT_EVENTS:
            self.on_alert(record)
        self.maybe_flush()


class TlogWriter(_PeriodicallyFlushed):
    """Writes every MAVLink frame we send or receive, with a microsecond timestamp."""

    def __init__(self, path: Path, flush_period_s: float = 1.0) -> None:
        super().__init__(path.open("ab"), flush_period_s)
        self.path = path
        self.frames = 0

    def write(self, data: bytes, unix_time_s: float | None = None) -> None:
        stamp = int((time.time() if unix_time_s is None else unix_time_s) * 1e6)
        self._fh.write(_TLOG_STAMP.pack(stamp) + data)
        self.frames += 1
        self.maybe_flush()
