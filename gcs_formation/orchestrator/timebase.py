"""Our clock for vehicles that keep their own time: it runs at their rate.

Why: a SITL asked for a speed-up K does not run at exactly K. PX4 SIH asked for 2x ran at
1.95x here; ArduCopter asked for 5x ran at 5.015x, and slower when the machine is busy. On
a clock of wall time times K, every vehicle then moves 2.5 % slower than it says it does
(its reported velocity is in its own time), the law's time steps are not the vehicles', and
``BootClock`` (gcs_formation.mavlink.boot_clock) must follow an offset that grows by 25 ms
each second (before it followed drift at all, positions were read as up to a second old and
every link looked lost once a minute: PX4's ``link_lost`` pairs "with 1.01 s silences").
Real vehicles at 1x drift by parts per million, which this leaves alone.

:class:`FollowingClock` is simulated seconds, ``rate`` per wall second, starting at the
asked speed-up. The runner feeds it, about once a second, each vehicle's newest position
stamp (``time_boot_ms``) with the time we received it on this clock; over windows of
``window_wall_s`` wall seconds (a receive jitter of 10 ms is then 0.1 %, inside the deadband,
at any speed-up: windows of 10 simulated seconds at 5x swung the rate by 0.3 % back and
forth on ArduCopter SITL) it measures how fast each vehicle's time runs against ours, and when the
median vehicle runs more than ``deadband`` off, it scales its rate by that ratio. It stays
continuous and monotonic (a rate change rebases it at the current time). The embedded stub
needs none of this: it shares its simulated clock with us (:mod:`gcs_formation.simclock`).
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable, Iterable

#: a vehicle whose time ran this far off ours over a window rebooted or stalled: ignored
_PLAUSIBLE = (0.5, 2.0)


class FollowingClock:
    """Simulated seconds since creation, at the rate of the vehicles' own clocks.

    Args:
        speedup: the rate to start from (simulated seconds per wall second).
        window_wall_s: how long each rate measurement spans [s, wall].
        deadband: relative rate error below which nothing changes.
        monotonic: the wall clock [s] (injected in tests).
    """

    def __init__(
        self,
        speedup: float,
        *,
        window_wall_s: float = 10.0,
        deadband: float = 0.002,
        monotonic: Callable[[], float] = time.monotonic,
    ) -> None:
        self.rate = float(speedup)
        self.window_wall_s = window_wall_s
        self.deadband = deadband
        self._monotonic = monotonic
        self._base_wall = monotonic()
        self._base_s = 0.0
        self._windows: dict[int, tuple[float, float]] = {}  # key -> (vehicle s, our s) at start
        self._ratios: dict[int, float] = {}
        self.adjustments = 0

    def __call__(self) -> float:
        return self._base_s + (self._monotonic() - self._base_wall) * self.rate

    def observe(self, stamps: Iterable[tuple[int, float, float]]) -> float | None:
        """Take each vehicle's newest (key, vehicle time [s], our receive time [s]); returns
        the new rate when it changed, else None."""
        for key, vehicle_s, ours_s in stamps:
            start = self._windows.get(key)
            if start is None or vehicle_s < start[0]:  # first word, or a reboot
                self._windows[key] = (vehicle_s, ours_s)
                continue
            span = ours_s - start[1]
            if span >= self.window_wall_s * self.rate:
                ratio = (vehicle_s - start[0]) / span
                if _PLAUSIBLE[0] <= ratio <= _PLAUSIBLE[1]:
                    self._ratios[key] = ratio
                self._windows[key] = (vehicle_s, ours_s)
        if not self._ratios or len(self._ratios) * 2 < len(self._windows):
            return None  # wait for at least half the fleet
        ratio = statistics.median(self._ratios.values())
        self._ratios.clear()
        if abs(ratio - 1.0) <= self.deadband:
            return None
        now_wall = self._monotonic()
        self._base_s += (now_wall - self._base_wall) * self.rate
        self._base_wall = now_wall
        self.rate *= ratio
        self.adjustments += 1
        # the windows measured against the old rate: start again
        self._windows.clear()
        return self.rate
