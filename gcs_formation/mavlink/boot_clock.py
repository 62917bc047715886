"""A vehicle's own clock (``time_boot_ms``) mapped onto ours, free of receive jitter."""

from __future__ import annotations

import statistics
from collections import deque


class BootClock:
    """Maps a vehicle's ``time_boot_ms`` stamps onto our clock [s].

    ``offset = our receive time - vehicle time`` is smallest for the report that met the
    least delay, so a running minimum of it turns each stamp into the time the sample was
    taken, free of the receive jitter (a 10 ms scheduler stall at 1 m/s is a 1 cm error the
    law would see). Never later than the receive time. The minimum may creep up by
    ``relax_s_per_s`` (a crystal's drift) plus the drift measured, and takes a step up that
    every report of ``step_blocks`` blocks of ``block_s`` (our seconds) shows: any step
    while the clock drifts, over ``step_s`` when it does not.

    Why the drift and the steps: a SITL on a busy host loses time against ours and against
    its neighbours, in steps (a process not scheduled for 0.4 s) and in slopes (4 % slow
    for 10 s), and does not catch up. A running minimum that could only creep up by 0.2 %
    per second kept such a vehicle's reports 0.4 s "older" than they were for minutes:
    extrapolated 1.2 m ahead at 3 m/s, flown 1.2 m behind its slot while we saw it in it.
    The drift is the median of the last ``drift_blocks`` block-to-block slopes of the block
    minima (a step shows in one slope only, so the median passes it by), taken as zero
    under ``drift_deadband`` or unless every slope has its sign: the embedded stub's shared
    clock is exact, and there a long memory of the smallest offset is what keeps its steps'
    10 ms out of the law.

    ``lost_s`` sums the steps by which the vehicle's clock fell behind ours (each over
    ``step_s``, or a restart upwards; less one that came back, :meth:`_count_step`): real
    vehicles never lose time; a simulator on a starved host does, and its vehicles then
    stood still while ours ran on.

    A clock that jumps by more than ``reset_s`` against ours (a reboot, a wrap, a stall that
    long) restarts the estimate; a clock that does not advance while reports keep coming
    (a device that leaves the field at 0) falls back to receive times.
    """

    def __init__(
        self,
        relax_s_per_s: float = 2e-3,
        block_s: float = 0.5,
        drift_blocks: int = 5,
        drift_deadband: float = 5e-3,
        max_drift: float = 0.5,
        step_blocks: int = 2,
        step_s: float = 0.05,
        reset_s: float = 1.0,
        frozen_s: float = 0.5,
        undo_within_s: float = 5.0,
    ) -> None:
        self.relax_s_per_s = relax_s_per_s
        self.block_s = block_s
        self.drift_deadband = drift_deadband
        self.max_drift = max_drift
        self.step_s = step_s
        self.reset_s = reset_s
        self.frozen_s = frozen_s
        self.undo_within_s = undo_within_s
        self.offset_s: float | None = None
        #: how fast the offset grows [s/s] (our clock against the vehicle's, less one)
        self.drift = 0.0
        #: vehicle seconds lost against ours in steps [s] (see above)
        self.lost_s = 0.0
        # the last step counted lost: its size, the offset after it, how much came back, when
        self._step_s = 0.0
        self._step_top_s = 0.0
        self._step_undone_s = 0.0
        self._step_at_s = -1e9
        self._creep = relax_s_per_s  # relax plus the drift, when it grows
        self._at_s = 0.0
        self._slopes: deque[float] = deque(maxlen=drift_blocks)
        # (smallest offset, when) of the last closed blocks, and of the open one
        self._minima: deque[tuple[float, float]] = deque(maxlen=step_blocks)
        self._block_start_s = 0.0
        self._block_min_s = 0.0
        self._block_min_at_s = 0.0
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
                self._count_step(sample - est, now_s, sample)
            elif est is not None and self._step_s > 0.0:
                self._came_back(sample, now_s)
            self._restart(sample, now_s)
            return vehicle_s + sample
        est += self._creep * (now_s - self._at_s)
        if now_s - self._block_start_s >= self.block_s:
            est = self._close_block(est, now_s)
            self._block_min_s, self._block_min_at_s = sample, now_s
        elif sample < self._block_min_s:
            self._block_min_s, self._block_min_at_s = sample, now_s
        if sample < est:  # comparisons, not min(): this runs for every position report
            if self._step_s > 0.0:
                self._came_back(sample, now_s)
            est = sample
        self.offset_s = est
        self._at_s = now_s
        return vehicle_s + est

    def _restart(self, sample: float, now_s: float) -> None:
        self.offset_s = sample
        self._at_s = now_s
        self.drift = 0.0
        self._creep = self.relax_s_per_s
        self._slopes.clear()
        self._minima.clear()
        self._block_start_s = now_s
        self._block_min_s, self._block_min_at_s = sample, now_s

    def _close_block(self, est: float, now_s: float) -> float:
        """Closes the open block: its minimum's slope from the block before joins the
        drift's median, and a step up every report of the last blocks shows is taken.
        Returns the estimate [s] after the step."""
        minima = self._minima
        block_min = self._block_min_s
        if minima:
            self._slopes.append((block_min - minima[-1][0]) / (now_s - self._block_start_s))
            slopes = self._slopes
            if len(slopes) >= 3:
                drift = statistics.median(slopes)
                # a drift shows in every slope; receive noise (a late step's 10 ms in a block
                # of the shared clock is 0.02 s/s) changes sign or is 0 from block to block
                same_sign = min(slopes) > 0.0 or max(slopes) < 0.0
                if not same_sign or abs(drift) < self.drift_deadband:
                    drift = 0.0
                self.drift = max(-self.max_drift, min(self.max_drift, drift))
                self._creep = self.relax_s_per_s + max(self.drift, 0.0)
        minima.append((block_min, self._block_min_at_s))
        self._block_start_s = now_s
        if len(minima) == minima.maxlen:
            drift = self.drift
            rise_s = min(m + drift * (now_s - at) for m, at in minima) - est
            if rise_s > 0.0 and drift > 0.0:  # a drift, and what it lost before it was seen
                return est + rise_s
            if rise_s > self.step_s:  # a stall
                self._count_step(rise_s, now_s, est + rise_s)
                return est + rise_s
        return est

    def _count_step(self, step_s: float, now_s: float, top_s: float) -> None:
        """A step of the offset up by ``step_s`` [s] to ``top_s`` [s]: the vehicle lost
        time (counted), unless it comes back (:meth:`_came_back`)."""
        self.lost_s += step_s
        self._step_s, self._step_top_s, self._step_undone_s, self._step_at_s = step_s, top_s, 0.0, now_s

    def _came_back(self, offset_s: float, now_s: float) -> None:
        """The offset fell to ``offset_s`` [s]: back under a step counted within
        ``undo_within_s``, that much of it is undone. Not the vehicle but our own loop stood
        still (every report read late, then the backlog), which moves every vehicle's offset
        up and back."""
        if now_s - self._step_at_s > self.undo_within_s:
            self._step_s = 0.0
            return
        undone = min(self._step_s, max(0.0, self._step_top_s - offset_s))
        self.lost_s -= undone - self._step_undone_s
        self._step_undone_s = undone
