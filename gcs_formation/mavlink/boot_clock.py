"""A vehicle's own clock (``time_boot_ms``) mapped onto ours, free of receive jitter."""

from __future__ import annotations


class BootClock:
    """Maps a vehicle's ``time_boot_ms`` stamps onto our clock [s].

    ``offset = our receive time - vehicle time`` is smallest for the report that met the
    least delay, so a running minimum of it (allowed to creep up by ``relax_s_per_s`` to
    follow clock drift) turns each stamp into the time the sample was taken, free of the
    receive jitter (a 10 ms scheduler stall at 1 m/s is a 1 cm error the law would see).
    Never later than the receive time. A clock that jumps back by more than ``reset_s``
    (a reboot, a wrap) restarts the estimate; a clock that does not advance while reports
    keep coming (a device that leaves the field at 0) falls back to receive times.
    """

    def __init__(self, relax_s_per_s: float = 2e-3, reset_s: float = 1.0, frozen_s: float = 0.5) -> None:
        self.relax_s_per_s = relax_s_per_s
        self.reset_s = reset_s
        self.frozen_s = frozen_s
        self.offset_s: float | None = None
        self._at_s = 0.0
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
        if est is None or sample - est > self.reset_s:
            est = sample
        else:
            est = min(sample, est + self.relax_s_per_s * (now_s - self._at_s))
        self.offset_s = est
        self._at_s = now_s
        return vehicle_s + est
