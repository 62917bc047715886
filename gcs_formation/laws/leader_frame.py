"""The frame a leader-follower formation is held in: fixed, or turning with the leader's
course or heading.

Pure numpy, no clock. Angles are yaws from North toward East [rad]; a horizontal NED vector
(North, East) is the complex number North + i East, so ``R(psi) v`` is ``exp(i psi) v``.

``fixed`` (the papers' scenarios): slots keep the pre-agreed leader yaw for the whole flight.
``course``: slots turn with the leader's course over ground, ``psi = atan2(v_E, v_N)`` of
the leader velocity the law believes (received, or its estimator's while the link is lost, so
the frame turns on through a loss). Below ``min_speed_m_s`` the course is undefined and the
frame holds its last yaw. A slot at offset ``o`` (leader FRD) is then at ``R(psi) o`` from
the leader and moves with ``omega x R(psi) o`` (``i omega R(psi) o``) relative to it, the
rotational feed-forward a follower needs to stay in its slot on a turn; ``omega`` is the
course rate, smoothed by a first-order filter of ``rate_filter_s`` because a course taken
from measured velocities is noisy. A planned leader (back-stepping's virtual one) has an
exact velocity and acceleration: :func:`turning_offsets` takes the rate, and its derivative,
from them without a filter.

``heading``: slots turn with the heading the leader reports (GLOBAL_POSITION_INT ``hdg``),
and with its rate (both from the fleet estimate, which learns the rate from successive
reports), so a leader that flies sideways or turns on the spot takes its slots with it, and a
steady turn needs no differentiated course. While the leader's data is lost the frame turns
on at the last rate (the leader model's turn). Where a leader reports no heading (the
offline models) the frame falls back to the course.
"""

from __future__ import annotations

import math

import numpy as np

_TWO_PI = 2.0 * math.pi


def wrap_rad(angle_rad: np.ndarray) -> np.ndarray:
    """Angles wrapped into [-pi, pi) [rad]."""
    return (angle_rad + math.pi) % _TWO_PI - math.pi


class LeaderFrame:
    """The leader's frame (its course, or its reported heading) as each of ``n`` followers
    estimates it.

    Args:
        initial_yaw_rad: the frame's yaw before the leader moves (the mission's leader yaw).
        n: number of followers (one frame estimate each: each has its own leader estimate).
        period_s: the law period T [s].
        min_speed_m_s: below this leader speed the frame holds its yaw [m/s].
        rate_filter_s: time constant of the course-rate filter [s].
    """

    def __init__(
        self, initial_yaw_rad: float, n: int, period_s: float, min_speed_m_s: float, rate_filter_s: float
    ) -> None:
        self.yaw_rad = np.full(n, float(initial_yaw_rad))
        self.rate_rad_s = np.zeros(n)
        self._period_s = period_s
        self._min_speed_sq = min_speed_m_s * min_speed_m_s
        self._blend = period_s / (rate_filter_s + period_s)
        self._started = np.zeros(n, dtype=bool)

    def update(self, leader_vel_ne: np.ndarray) -> None:
        """Move each follower's frame to the course of its leader velocity estimate (n,)
        complex, North + i East [m/s]. The first course taken sets the yaw without a rate."""
        moving = leader_vel_ne.real**2 + leader_vel_ne.imag**2 >= self._min_speed_sq
        if not moving.any():
            self.rate_rad_s[:] = 0.0  # holding: the frame does not turn
            return
        course = np.angle(leader_vel_ne)
        step = np.where(moving, wrap_rad(course - self.yaw_rad), 0.0)
        turning = moving & self._started
        raw_rate = np.where(turning, step / self._period_s, 0.0)
        self.rate_rad_s += self._blend * (raw_rate - self.rate_rad_s)
        self.rate_rad_s[~moving] = 0.0
        self.yaw_rad = wrap_rad(self.yaw_rad + step)
        self._started |= moving

    def follow_heading(self, yaw_rad: float, rate_rad_s: float, heard: np.ndarray) -> None:
        """Move the frame to the leader's reported heading ``yaw_rad`` [rad] and rate
        ``rate_rad_s`` [rad/s], predicted one law period on (the frame is flown at the next
        sample), on the rows that heard the leader this sample (``heard`` (n,) bool); the
        others turn on at their last rate."""
        self.rate_rad_s = np.where(heard, rate_rad_s, self.rate_rad_s)
        ahead = self.yaw_rad + self.rate_rad_s * self._period_s
        self.yaw_rad = wrap_rad(np.where(heard, yaw_rad + rate_rad_s * self._period_s, ahead))
        self._started |= heard


def course_yaw_rad(
    leader_vel_ned_m_s: np.ndarray, initial_yaw_rad: float, min_speed_m_s: float
) -> np.ndarray:
    """The course frame's yaw per sample (K,) [rad] of a recorded leader velocity (K, 3) NED
    [m/s]: the course where the leader moves at ``min_speed_m_s`` or more, else the last one
    (``initial_yaw_rad`` before the first). Evaluation's truth, without the rate filter."""
    v = np.asarray(leader_vel_ned_m_s, dtype=float)
    moving = np.hypot(v[:, 0], v[:, 1]) >= min_speed_m_s
    course = np.where(moving, np.arctan2(v[:, 1], v[:, 0]), np.nan)
    idx = np.where(moving, np.arange(len(v)), -1)
    last = np.maximum.accumulate(idx) if len(v) else idx
    return np.where(last >= 0, course[np.maximum(last, 0)], float(initial_yaw_rad))


def turning_offsets(
    body_ne_m: np.ndarray,
    leader_vel_ne_m_s: np.ndarray,
    leader_acc_ne_m_s2: np.ndarray,
    held_yaw_rad: np.ndarray,
    min_speed_m_s: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Offsets that turn with a leader's course, from its exact velocity and acceleration
    (a planned leader: no filter). All (n,) complex North + i East, one per row.

    ``body_ne_m`` [m] is each offset in the leader's frame (at yaw 0); ``held_yaw_rad`` the
    yaw each row holds while the leader is slower than ``min_speed_m_s``. Returns the yaw
    psi [rad], the offsets ``R(psi) b`` [m], their rates ``i omega R(psi) b`` [m/s] and
    accelerations ``(i domega - omega^2) R(psi) b`` [m/s^2], with the course rate
    ``omega = (v_N a_E - v_E a_N) / |v|^2`` and ``domega = -omega (v . a) / |v|^2``: exact
    for a leader whose acceleration across its track is constant (the Z2 virtual leader's
    a_chi), the turn tightening as it slows.
    """
    v, a = leader_vel_ne_m_s, leader_acc_ne_m_s2
    speed_sq = v.real**2 + v.imag**2
    moving = speed_sq >= min_speed_m_s * min_speed_m_s
    safe_sq = np.where(moving, speed_sq, 1.0)
    cross = np.conj(v) * a  # real part v . a, imaginary part v_N a_E - v_E a_N
    omega = np.where(moving, cross.imag / safe_sq, 0.0)
    omega_dot = np.where(moving, -omega * cross.real / safe_sq, 0.0)
    yaw = np.where(moving, np.angle(v), held_yaw_rad)
    offsets = body_ne_m * np.exp(1j * yaw)
    return yaw, offsets, 1j * omega * offsets, (1j * omega_dot - omega * omega) * offsets
