"""Flight logs that survive a crash: events.jsonl and a MAVLink .tlog.

Both are flushed at least once per second (and on demand, e.g. on every failsafe), so a
``kill -9`` loses at most the last second. The .tlog format is the one MAVProxy and
QGroundControl write and pymavlink's ``mavlogdump.py`` reads: for every frame an 8-byte
big-endian timestamp in microseconds since the Unix epoch, then the raw MAVLink bytes.
"""

from __future__ import annotations

import json
import struct
import time
from pathlib import Path
from typing import IO, Any

_TLOG_STAMP = struct.Struct(">Q")


class _PeriodicallyFlushed:
    """A file flushed at most ``flush_period_s`` after any write, and on :meth:`flush`."""

    def __init__(self, fh: IO[Any], flush_period_s: float) -> None:
        self._fh = fh
        self._flush_period_s = flush_period_s
        self._last_flush = time.monotonic()

    def maybe_flush(self) -> None:
        if time.monotonic() - self._last_flush >= self._flush_period_s:
            self.flush()

    def flush(self) -> None:
        self._fh.flush()
        self._last_flush = time.monotonic()

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.flush()
            self._fh.close()


class EventLog(_PeriodicallyFlushed):
    """Append-only JSON-lines event log; ``t_s`` is mission/flight time, ``wall`` Unix time."""

    def __init__(self, path: Path, flush_period_s: float = 1.0) -> None:
        super().__init__(path.open("a", encoding="utf-8"), flush_period_s)
        self.path = path
        self.count = 0

    def write(self, kind: str, t_s: float, **fields: Any) -> None:
        record = {"wall": round(time.time(), 6), "t_s": round(t_s, 6), "event": kind, **fields}
        self._fh.write(json.dumps(record, default=str) + "\n")
        self.count += 1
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
