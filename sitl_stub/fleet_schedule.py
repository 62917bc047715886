"""The fleet's schedules in simulated time: message streams and one-shot timers.

:class:`FleetSchedule` is the part of :class:`sitl_stub.fleet.Fleet` that decides when each
vehicle's telemetry is due, and runs the timers vehicles set (``call_at``, e.g. an arming
that completes later).

Streams are scheduled per (vehicle, message) in simulated time; a vehicle's streams of
equal rate share one phase, and the phases are spread over the fleet (a GCS that sets the
rates of 500 vehicles at once gets 500 staggered streams, not one burst per period).
Each message is built, and stamped (``time_boot_ms``), at the step it is sent on. A change
of interval bumps the stream's generation: entries of older generations are dropped.
"""

from __future__ import annotations

import heapq
from collections.abc import Callable

from sitl_stub.vehicle_core import VehicleCore
from sitl_stub.vehicle_handlers import SimVehicle

_GOLDEN = 0.6180339887


class FleetSchedule:
    """Stream and timer half of :class:`sitl_stub.fleet.Fleet` (a base class: the fleet sets the state)."""

    t: float
    vehicles: list[SimVehicle]
    _timers: list[tuple[float, int, Callable[[float], None]]]
    _tseq: int
    #: (due [s], sequence, row, message id, generation)
    _streams: list[tuple[float, int, int, int, int]]
    _sseq: int
    _gen: dict[tuple[int, int], int]

    # ------------------------------------------------------------------ timers
    def _call_at(self, t_s: float, fn: Callable[[float], None]) -> None:
        """Run ``fn(now)`` at the first step at or after simulated time ``t_s``."""
        self._tseq += 1
        heapq.heappush(self._timers, (t_s, self._tseq, fn))

    def _run_timers(self, t: float) -> None:
        """Run the timers due by simulated time ``t``."""
        timers = self._timers
        while timers and timers[0][0] <= t + 1e-9:
            heapq.heappop(timers)[2](t)

    # ------------------------------------------------------------------ streams
    def _start_streams(self) -> None:
        """Schedule every vehicle's default streams (at construction)."""
        for v in self.vehicles:
            for mid in sorted(v.intervals):
                self._push_stream(self._first_due(v.row, v.intervals[mid]), v.row, mid)

    def _first_due(self, row: int, interval_s: float) -> float:
        """This vehicle's phase for a stream of this interval, from now: rows spread over
        the period, all streams of one vehicle and rate together."""
        return self.t + ((row * _GOLDEN) % 1.0) * min(interval_s, 1.0)

    def _push_stream(self, due: float, row: int, msg_id: int) -> None:
        self._sseq += 1
        gen = self._gen.get((row, msg_id), 0)
        heapq.heappush(self._streams, (due, self._sseq, row, msg_id, gen))

    def _interval_changed(self, v: VehicleCore, msg_id: int) -> None:
        key = (v.row, msg_id)
        self._gen[key] = self._gen.get(key, 0) + 1
        iv = v.intervals.get(msg_id)
        if iv is not None:
            self._push_stream(self._first_due(v.row, iv), v.row, msg_id)

    def _run_streams(self) -> None:
        heap = self._streams
        t = self.t + 1e-9
        gens = self._gen
        vehicles = self.vehicles
        while heap and heap[0][0] <= t:
            due, _, row, mid, gen = heapq.heappop(heap)
            if gens.get((row, mid), 0) != gen:
                continue  # interval changed since this entry was scheduled
            v = vehicles[row]
            iv = v.intervals.get(mid)
            if iv is None:
                continue
            if v.alive:
                v.now = self.t  # telemetry is stamped with the time it describes
                msg = v.build(mid)
                if msg is not None:
                    v.send_msg(msg)
            nxt = due + iv
            if nxt <= self.t:
                nxt = self.t + iv  # we fell behind: do not burst to catch up
            self._sseq += 1
            heapq.heappush(heap, (nxt, self._sseq, row, mid, gen))
