"""How each vehicle's reported horizontal velocity differs from the way its positions move.

Real ArduCopter 4.7 SITL reports velocities 2-2.5 % smaller than its own positions move,
and turned by about 10 mrad, the sign depending on how the vehicle is yawed to its track
(LOCAL_POSITION_NED over ``time_boot_ms`` on the diamond: the displacement over the integral
of the reported velocity is 1.020-1.027; the reported direction leads the positions' by
+11 mrad on the leader, which faces along its track, and trails by 9 mrad on followers
flown with a fixed yaw). A law feeds the leader's velocity forward, so a follower that flies
exactly what it is told trails its slot by that deficit over the law's position gain: on
the diamond 0.09 m along track and 0.06 m across it, behind a 0.2 1/s DES follower.
Positions are what a formation is made of, so velocities are put on their terms.

Per vehicle, horizontally, with exponential forgetting over ``memory_s``: the complex
least-squares factor ``z`` (a scale and a turn) of ``dp ~ z * integral(v dt)`` between
successive reports (North + i East; trapezoidal integral of the reported velocity), used
once the vehicle has flown ``min_travel_m`` within that memory and bounded to
``|z - 1| <= max_correction``. Position noise is uncorrelated with the integral and
averages out; a vehicle at rest keeps its last factor; vertical velocity is left as
reported (it averages zero in a formation and its noise would dominate).

On top of the factor, an **offset** that follows what no factor can: PX4 SIH SITL's reported
velocity differs from its positions' motion by a wandering 0.1-0.4 m/s (over 10 s windows
on the diamond, common to vehicles flying alike), which pinned the factor on its bound for
a third of the flight and left the followers 1.2-1.8 m off. It is a complementary filter:
between successive paired reports a predicted position ``p_hat`` moves with the corrected
velocity, and the offset is ``position_gain_1_s * (p - p_hat)``, bounded to
``max_offset_m_s``. A constant difference is followed exactly (``p - p_hat`` settles at
``offset / gain``). Replayed on the four vehicles' reports of a PX4 diamond, a vehicle
that flies the corrected velocity with a 0.2 1/s position loop keeps within 0.18-0.45 m
of the positions, where the factor alone leaves 1.2-2.2 m (gain 2 1/s; 1 1/s:
0.30-0.63 m). Reports that already agree (the stub; ArduCopter once its factor is
learnt) get an offset of the order of their position noise times the gain, smoothed over
``offset_smoothing_s``: with 5 mm of noise at 20 Hz, about 3 mm/s.

Frames: NED, positions [m], velocities [m/s], times [s].
"""

from __future__ import annotations

import numpy as np

__all__ = ["VelocityScale"]


class VelocityScale:
    """Per-row factor from reported to position-consistent horizontal velocity.

    Args:
        n: number of rows (vehicles).
        memory_s: time constant of the forgetting [s].
        min_travel_m: distance flown within the memory before a factor is used [m].
        max_correction: largest correction, ``|z - 1|`` (no unit).
        max_gap_s: reports further apart than this are not paired [s].
        position_gain_1_s: gain of the offset on the positions' difference from where the
            corrected velocity took them [1/s]; 0 = no offset.
        max_offset_m_s: largest offset [m/s].
        offset_smoothing_s: time constant of a first-order filter on the offset [s] (it
            would otherwise carry the reports' position noise times the gain).
    """

    def __init__(
        self,
        n: int,
        memory_s: float = 10.0,
        min_travel_m: float = 3.0,
        max_correction: float = 0.1,
        max_gap_s: float = 0.5,
        position_gain_1_s: float = 2.0,
        max_offset_m_s: float = 0.5,
        offset_smoothing_s: float = 0.25,
    ) -> None:
        self.memory_s = memory_s
        self.min_travel_m = min_travel_m
        self.max_correction = max_correction
        self.max_gap_s = max_gap_s
        self.position_gain_1_s = position_gain_1_s
        self.max_offset_m_s = max_offset_m_s
        self.offset_smoothing_s = offset_smoothing_s
        #: the factor in use per row, North + i East (1 until enough travel)
        self.factor = np.ones(n, dtype=complex)
        #: the offset in use per row [m/s], North + i East, added after the factor
        self.offset_m_s = np.zeros(n, dtype=complex)
        self._pos_hat = np.full(n, np.nan + 0j)
        self._pos = np.full(n, np.nan + 0j)
        self._vel = np.full(n, np.nan + 0j)
        self._at_s = np.full(n, np.nan)
        self._s_pv = np.zeros(n, dtype=complex)
        self._s_vv = np.zeros(n)
        self._travel_m = np.zeros(n)

    def correct(self, pos_ned_m: np.ndarray, vel_ned_m_s: np.ndarray, sampled_s: np.ndarray) -> None:
        """Learn from each row's latest report (n, 3), (n, 3), (n,) (``-inf``/NaN: none; a
        report already seen changes nothing), then put ``vel_ned_m_s`` (changed in place)
        on its positions' terms."""
        new = np.isfinite(sampled_s) & (sampled_s != self._at_s)
        if new.any():
            self._learn(new, pos_ned_m, vel_ned_m_s, sampled_s)
        if (self.factor != 1.0).any() or self.offset_m_s.any():
            v = (vel_ned_m_s[:, 0] + 1j * vel_ned_m_s[:, 1]) * self.factor + self.offset_m_s
            vel_ned_m_s[:, 0] = v.real
            vel_ned_m_s[:, 1] = v.imag

    def to_reported(self, rows: np.ndarray, vel_ned_m_s: np.ndarray) -> np.ndarray:
        """The velocities (m, 3) [m/s] to command ``rows`` (m,) so that their positions move
        at ``vel_ned_m_s`` (m, 3): the inverse of :meth:`correct`, ``(v - offset) / factor``
        horizontally (a new array; vertical as given).

        An autopilot's velocity loop flies its own velocity estimate, which is what it
        reports; where that estimate is off the way its positions move (PX4 SIH: a wandering
        0.1-0.4 m/s), a vehicle told ``v`` moves at ``factor * v + offset`` and its position
        loop pulls it back only as far as its gain allows. Told this, it moves as commanded.
        Both terms are undone: the offset is learnt after the factor, so the offset alone
        leaves ``(factor - 1) v``, and a factor on its bound (a wander the factor tried to
        follow) is 0.1 m/s at 1 m/s."""
        out = np.array(vel_ned_m_s, dtype=float)
        factor, offset = self.factor[rows], self.offset_m_s[rows]
        if (factor != 1.0).any() or offset.any():
            v = (out[:, 0] + 1j * out[:, 1] - offset) / factor
            out[:, 0] = v.real
            out[:, 1] = v.imag
        return out

    def _learn(self, new: np.ndarray, pos: np.ndarray, vel: np.ndarray, sampled_s: np.ndarray) -> None:
        p = pos[:, 0] + 1j * pos[:, 1]
        v = vel[:, 0] + 1j * vel[:, 1]
        dt = sampled_s - self._at_s
        paired = new & (dt > 0.0) & (dt <= self.max_gap_s)
        if paired.any():
            r = np.flatnonzero(paired)
            d = dt[r]
            dp = p[r] - self._pos[r]
            iv = 0.5 * (v[r] + self._vel[r]) * d
            keep = np.exp(-d / self.memory_s)
            self._s_pv[r] = keep * self._s_pv[r] + dp * np.conj(iv)
            self._s_vv[r] = keep * self._s_vv[r] + (iv * np.conj(iv)).real
            self._travel_m[r] = keep * self._travel_m[r] + np.abs(iv)
            ready = r[(self._travel_m[r] >= self.min_travel_m) & (self._s_vv[r] > 0.0)]
            if ready.size:
                z = self._s_pv[ready] / self._s_vv[ready] - 1.0
                big = np.abs(z) > self.max_correction
                z[big] *= self.max_correction / np.abs(z[big])
                self.factor[ready] = 1.0 + z
        if self.position_gain_1_s > 0.0:
            self._follow_positions(new, paired, p, v, dt)
        self._pos[new] = p[new]
        self._vel[new] = v[new]
        self._at_s[new] = sampled_s[new]

    def _follow_positions(
        self, new: np.ndarray, paired: np.ndarray, p: np.ndarray, v: np.ndarray, dt: np.ndarray
    ) -> None:
        """The offset from the newest reports (complex North + i East): ``p_hat`` moves on
        with the velocity corrected at the previous report (trapezoid with the newest,
        corrected by the new factor and the old offset); a row not paired starts again at
        its position with no offset."""
        r = np.flatnonzero(paired)
        if r.size:
            prev = self._vel[r] * self.factor[r] + self.offset_m_s[r]
            now = v[r] * self.factor[r] + self.offset_m_s[r]
            self._pos_hat[r] += 0.5 * (prev + now) * dt[r]
            target = self.position_gain_1_s * (p[r] - self._pos_hat[r])
            offset = self.offset_m_s[r]
            offset += (target - offset) * -np.expm1(-dt[r] / self.offset_smoothing_s)
            big = np.abs(offset) > self.max_offset_m_s
            offset[big] *= self.max_offset_m_s / np.abs(offset[big])
            self.offset_m_s[r] = offset
        restart = new & ~paired
        self._pos_hat[restart] = p[restart]
        self.offset_m_s[restart] = 0.0
