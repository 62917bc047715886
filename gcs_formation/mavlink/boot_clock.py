"""A vehicle's own clock (``time_boot_ms``) mapped onto ours, free of receive jitter."""

from __future__ import annotations

import statistics
from collections import deque


class BootClock:
    """Maps a vehicle's ``time_boot_ms`` stamps onto our clock [s].

    ``offset = our receive time - vehicle time`` is smallest for the report that met the
    least delay, so the smallest offset of the last one to two blocks of ``block_s`` (our
    seconds), moved along the offset's drift, turns each stamp into the time the sample was
    taken, free of the receive jitter (a 10 ms scheduler stall at 1 m/s is a 1 cm error the
    law would see). Never later than the receive time.

    Why a window and a drift, not a running minimum: a SITL on a busy host loses time
    against ours and against its neighbours, in steps (a process not scheduled for 0.4 s)
    and in slopes (4 % slow for 10 s), and does not catch up. A running minimum that may
    creep up by 0.2 % per second kept such a vehicle's reports 0.4 s "older" than they were
    for minutes: extrapolated 1.2 m ahead at 3 m/s, flown 1.2 m behind its slot while we
    saw it in it. Here a step is taken within two blocks and a slope is followed: the drift
    is the median of the last ``drift_blocks`` block-to-block slopes of the block minima (a
    step shows in one slope only, so the median passes it by).

    ``lost_s`` sums the steps by which the vehicle's clock fell behind ours (each over
    ``step_s`` beyond the drift, or a restart upwards): real vehicles never lose time, a
    simulator on a starved host does, and its vehicles then stood still while ours ran on.

    A clock that jumps by more than ``reset_s`` against ours (a reboot, a wrap, a stall that
    long) restarts the estimate; a clock that does not advance while reports keep coming
    (a device that leaves the field at 0) falls back to receive times.
    """

    def __init__(
        self,
        block_s: float = 0.5,
        drift_blocks: int = 5,
        max_drift: float = 0.5,
        step_s: float = 0.05,
        reset_s: float = 1.0,
        frozen_s: float = 0.5,
    ) -> None:
        self.block_s = block_s
        self.step_s = step_s
        self.max_drift = max_drift
        self.reset_s = reset_s
        self.frozen_s = frozen_s
        self.offset_s: float | None = None
        #: how fast the offset grows [s/s]: our clock against the vehicle's, less one
        self.drift = 0.0
        #: vehicle seconds lost against ours in steps [s] (see above)
        self.lost_s = 0.0
        self._slopes: deque[float] = deque(maxlen=drift_blocks)
        self._block_start_s = 0.0
        self._block_min_s = 0.0  # smallest offset of the open block, and when it came
        self._block_min_at_s = 0.0
        self._prev_min_s: float | None = None  # the same of the block before
        self._prev_min_at_s = 0.0
        self._prev_start_s = 0.0
        self._last_stamp_ms: float = -1
        self._stamp_changed_at_s = 0.0

    def sampled_at(self, time_boot_ms: float, now_s: float) -> float:
        """Our-clock time [s] at which a report stamped ``time_boot_ms`` was taken."""
        if time_boot_ms != self._last_stamp_ms:
            self._last_stamp_ms = time_boot_ms
            self._stamp_changed_at_s = now_s
        elif now_s - self._stamp_changed_at_s > self.frozen_s:
            self.offset_s = None
            return now_s
        vehicle_s = time_boot_ms * 1e-3
        sample = now_s - vehicle_s
        est = self.offset_s
        if est is None or abs(sample - est) > self.reset_s:
            if est is not None and sample > est:
                self.lost_s += sample - est
            self._restart(sample, now_s)
            return vehicle_s + sample
        if now_s - self._block_start_s >= self.block_s:
            self._close_block(sample, now_s)
        elif sample < self._block_min_s:
            self._block_min_s, self._block_min_at_s = sample, now_s
        drift = self.drift
        est = self._block_min_s + drift * (now_s - self._block_min_at_s)
        prev = self._prev_min_s
        if prev is not None:
            prev += drift * (now_s - self._prev_min_at_s)
            if prev < est:
                est = prev
        if sample < est:  # comparisons, not min(): this runs for every position report
            est = sample
        self.offset_s = est
        return vehicle_s + est

    def _restart(self, sample: float, now_s: float) -> None:
        self.offset_s = sample
        self.drift = 0.0
        self._slopes.clear()
        self._prev_min_s = None
        self._block_start_s = now_s
        self._block_min_s, self._block_min_at_s = sample, now_s

    def _close_block(self, sample: float, now_s: float) -> None:
        """The open block becomes the previous one; its slope from the one before joins the
        drift's median; ``sample`` opens the next block."""
        prev = self._prev_min_s
        if prev is not None:
            # over the blocks' starts, not their minima's times: those can be one report apart
            span_s = self._block_start_s - self._prev_start_s
            rise_s = self._block_min_s - prev
            self._slopes.append(rise_s / span_s)
            if rise_s - self.drift * span_s > self.step_s:
                self.lost_s += rise_s - self.drift * span_s
            if len(self._slopes) >= 3:
                drift = statistics.median(self._slopes)
                self.drift = max(-self.max_drift, min(self.max_drift, drift))
        self._prev_min_s, self._prev_min_at_s = self._block_min_s, self._block_min_at_s
        self._prev_start_s, self._block_start_s = self._block_start_s, now_s
        self._block_min_s, self._block_min_at_s = sample, now_s
