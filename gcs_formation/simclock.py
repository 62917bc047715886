"""A simulated clock shared by ``fly`` and the embedded simulator it starts.

Why: at a speed-up K, a process that is descheduled for w wall seconds loses K*w simulated
seconds. On a loaded 2-core machine a 125 ms hiccup of ``fly`` at 12x was 1.5 simulated
seconds without setpoints and without reading telemetry: every link looked lost and the
formation error jumped 20x; a hiccup of the stub made it catch up 7 physics steps in a
burst. Neither is a property of the laws or of a real flight at 1x, and both made flown
tests depend on the machine's scheduler.

The protocol (both sides optional; nothing on the wire changes):

* The simulator publishes an *anchor* before every physics step, before the step sends
  anything: the simulated time the step ends at and the wall time (``CLOCK_MONOTONIC``) at
  which it was due.
* ``fly``'s clock is the last anchor (:meth:`SharedSimClock.gcs_now_s`), not extrapolated:
  it moves in physics steps, only as the vehicles' own time does, and stops when the
  simulator stops (descheduled, or waiting, below). With the router taking the receive
  time after its reads, a report stamped ``time_boot_ms`` is then never received at an
  earlier time of ours, and ``BootClock``'s offset (gcs_formation.mavlink.vehicle) is
  exact. Extrapolated, or with the receive time read before the socket, a report now and
  then met a clock behind its stamp; the running-minimum offset dropped by 20-40 ms and
  stayed there, and B-T3 showed it as 1-2 cm steps that took 20 s to relax.
  :meth:`wall_until` says how long to sleep.
* ``fly`` promises, before every wait, the wall time by which it will run again
  (:meth:`promise`). A simulator that finds the promise broken by more than its slack
  pauses simulated time (it shifts its wall anchor) instead of flying the vehicles on
  stale setpoints, for at most ``wait_cap_wall_s`` of wall time per pause: a ``fly`` that
  hung or died is then treated as what it is, and the autopilots' own timeouts fire.
* A simulator that was itself descheduled slips its clock instead of running the missed
  steps back to back.

Pauses and slips are counted here (:meth:`counters`) so a run can report how often the
simulation waited. A stall injected on purpose over UDP should call :meth:`release` (no
promise) so that it stays a real stall; the fault matrix's stall runs in memory, without
this clock. Memory layout: a 64-byte file of little-endian doubles behind
a sequence number (a seqlock: one writer per field group, readers retry on a torn read).
"""

from __future__ import annotations

import math
import mmap
import os
import struct
import time
from pathlib import Path

__all__ = ["COOP_SLACK_WALL_S", "COOP_SLIP_AFTER_WALL_S", "RELOOK_WALL_S", "SharedSimClock"]

#: A promise broken by less than this (or one of the simulator's wake periods, whichever is
#: longer) is loop jitter, epoll's millisecond and a law tick, not a hiccup of ``fly``
#: [wall s]. Tight on purpose: B-T3 flown at 12x measured 0.004 m in its windows with 10 ms,
#: 0.0015-0.003 m with 2 ms, for about 4 % more wall time (many sub-ms holds).
COOP_SLACK_WALL_S = 0.003
#: The simulator slips its clock when a step is this late (or one of its wake periods,
#: whichever is longer) [wall s].
COOP_SLIP_AFTER_WALL_S = 0.002
#: How often ``fly`` looks again for a step that is due but not yet published [wall s].
RELOOK_WALL_S = 5e-4

_SIZE = 64
# seq (uint64), anchor sim s, anchor due wall s | promise wall s |
# pauses, paused wall s, slips, slipped wall s
_ANCHOR = struct.Struct("<Qdd")
_PROMISE = struct.Struct("<d")
_COUNTERS = struct.Struct("<dddd")
_OFF_ANCHOR, _OFF_PROMISE, _OFF_COUNTERS = 0, 24, 32


class SharedSimClock:
    """One shared simulated clock, memory-mapped from ``path`` (see the module docstring).

    Args:
        path: the clock file (created by :meth:`create`).
        speedup: simulated seconds per wall second.
        wait_cap_wall_s: longest the simulator waits for a broken promise [wall s].
        stale_after_wall_s: an anchor unchanged this long [wall s] means the simulator is
            gone; ``fly``'s clock then runs on from where it stopped, so its link timeouts
            see the silence.
    """

    def __init__(
        self, path: Path, speedup: float, *, wait_cap_wall_s: float = 0.5, stale_after_wall_s: float = 1.0
    ) -> None:
        self.path = Path(path)
        self.speedup = float(speedup)
        self.wait_cap_wall_s = wait_cap_wall_s
        self.stale_after_wall_s = stale_after_wall_s
        fd = os.open(self.path, os.O_RDWR)
        try:
            self._map = mmap.mmap(fd, _SIZE)
        finally:
            os.close(fd)
        # reader state (fly's side)
        self._offset_s: float | None = None
        self._last_now_s = -math.inf
        self._seen_anchor: tuple[float, float] | None = None
        self._seen_at_wall = 0.0

    @classmethod
    def create(cls, path: Path, speedup: float, **kw: float) -> SharedSimClock:
        """A new clock file at ``path``: no anchor yet, no promise."""
        with open(path, "wb") as f:
            f.write(bytes(_SIZE))
        clock = cls(path, speedup, **kw)
        clock._write_anchor(math.nan, math.nan)
        clock.release()
        return clock

    def close(self) -> None:
        self._map.close()

    # ------------------------------------------------------------------ simulator side

    def _write_anchor(self, sim_s: float, wall_s: float) -> None:
        seq = _ANCHOR.unpack_from(self._map, _OFF_ANCHOR)[0]
        struct.pack_into("<Q", self._map, _OFF_ANCHOR, seq + 1)  # odd: being written
        struct.pack_into("<dd", self._map, _OFF_ANCHOR + 8, sim_s, wall_s)
        struct.pack_into("<Q", self._map, _OFF_ANCHOR, seq + 2)

    def publish(self, sim_s: float, due_wall_s: float) -> None:
        """Simulated time ``sim_s`` was due at ``due_wall_s`` (``time.monotonic()`` base)."""
        self._write_anchor(sim_s, due_wall_s)

    def gcs_overdue_wall_s(self, now_wall_s: float) -> float:
        """Wall seconds by which ``fly``'s last promise is broken (<= 0: kept or none)."""
        promise = _PROMISE.unpack_from(self._map, _OFF_PROMISE)[0]
        return now_wall_s - promise

    def count(self, *, paused_wall_s: float = 0.0, slipped_wall_s: float = 0.0) -> None:
        """Add one pause (waiting for ``fly``) or one slip (the simulator was late)."""
        pauses, paused, slips, slipped = _COUNTERS.unpack_from(self._map, _OFF_COUNTERS)
        if paused_wall_s > 0:
            pauses, paused = pauses + 1, paused + paused_wall_s
        if slipped_wall_s > 0:
            slips, slipped = slips + 1, slipped + slipped_wall_s
        _COUNTERS.pack_into(self._map, _OFF_COUNTERS, pauses, paused, slips, slipped)

    # ------------------------------------------------------------------ fly's side

    def promise(self, wake_by_wall_s: float) -> None:
        """``fly`` will be running again by ``wake_by_wall_s`` (``time.monotonic()`` base)."""
        _PROMISE.pack_into(self._map, _OFF_PROMISE, wake_by_wall_s)

    def release(self) -> None:
        """No promise: the simulator never waits (before start, at exit, an injected stall)."""
        _PROMISE.pack_into(self._map, _OFF_PROMISE, math.inf)

    def anchor(self) -> tuple[float, float]:
        """The last (simulated s, due wall s) published; NaNs before the first."""
        while True:
            seq, sim_s, wall_s = _ANCHOR.unpack_from(self._map, _OFF_ANCHOR)
            if seq % 2 == 0 and _ANCHOR.unpack_from(self._map, _OFF_ANCHOR)[0] == seq:
                return sim_s, wall_s

    def gcs_now_s(self, own_now_s: float) -> float:
        """``fly``'s simulated time: the simulator's, once it publishes one.

        ``own_now_s`` is ``fly``'s own clock (wall time scaled by the speed-up); it is used
        before the first anchor and fixes the offset between the two at the switch, so the
        returned time is continuous and never decreases.
        """
        sim_s, due_wall_s = self.anchor()
        wall = time.monotonic()
        if math.isnan(sim_s):
            now = own_now_s
        else:
            if self._seen_anchor != (sim_s, due_wall_s):
                self._seen_anchor = (sim_s, due_wall_s)
                self._seen_at_wall = wall
            stub_now = sim_s
            silent = wall - self._seen_at_wall - self.stale_after_wall_s
            if silent > 0:  # the simulator is gone: let timeouts see it
                stub_now += silent * self.speedup
            if self._offset_s is None:
                self._offset_s = own_now_s - stub_now
            now = stub_now + self._offset_s
        self._last_now_s = max(self._last_now_s, now)
        return self._last_now_s

    def wall_until(self, deadline_s: float, now_s: float) -> float:
        """Wall seconds ``fly`` should sleep, at its time ``now_s``, for its clock to reach
        ``deadline_s``: scaled by the speed-up before the first anchor; until that step is
        due after it; and :data:`RELOOK_WALL_S` when the step is due but not published (the
        simulator is late; its reports usually wake ``fly`` first). 0.0 once reached."""
        if deadline_s <= now_s:
            return 0.0
        sim_s, due_wall_s = self.anchor()
        if math.isnan(sim_s) or self._offset_s is None:
            return (deadline_s - now_s) / self.speedup
        due_s = due_wall_s + (deadline_s - self._offset_s - sim_s) / self.speedup
        return max(RELOOK_WALL_S, due_s - time.monotonic())

    def counters(self) -> dict[str, float]:
        """Pauses for ``fly`` and slips of the simulator so far, with their wall seconds."""
        pauses, paused, slips, slipped = _COUNTERS.unpack_from(self._map, _OFF_COUNTERS)
        return {
            "paused_for_gcs": int(pauses),
            "paused_wall_s": round(paused, 4),
            "slipped": int(slips),
            "slipped_wall_s": round(slipped, 4),
        }
