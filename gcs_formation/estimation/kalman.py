"""Constant-velocity Kalman estimator of the leader, the alternative to the leader model of
laws.md §2.4 for the DES-vs-Kalman comparison (``DesFormation.estimator = 'kalman'``).

Each follower tracks the leader's horizontal NED position from its camera (own position plus
the rotated camera-relative vector, as in (B12) but unsmoothed), with a constant-velocity
model per NED axis: state ``[p, v]`` [m, m/s], transition ``[[1, T], [0, 1]]``, measurement
``p``. The process noise is filterpy's ``Q_discrete_white_noise`` (piecewise-constant white
acceleration of std ``accel_sigma_m_s2`` over each sample) and the measurement noise is
``position_sigma_m`` on each axis. With no measurement the filter predicts, so it carries a
constant-velocity leader through a camera gap.

Every follower-axis pair is one column of a single filterpy :class:`KalmanFilter` whose
state is (2, k): all columns share F, Q, H, R and the same measurement schedule, so they
share one covariance and one gain, and one predict/update serves the whole fleet at the
cost of a 2x2 filter. (The same filter run column by column gives the same numbers; the
unit tests check it.) A column whose measurement is missing while others have one coasts on
its prediction (exact for the mean; its covariance is not inflated for the gap).
"""

from __future__ import annotations

import numpy as np
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter


def constant_velocity_filter(
    period_s: float,
    accel_sigma_m_s2: float,
    position_sigma_m: float,
    columns: int = 1,
) -> KalmanFilter:
    """A filterpy CV filter for one axis, with ``columns`` signals sharing its covariance.

    State x is (2, columns) = (position [m], velocity [m/s]) per column. The initial
    covariance is large (1e4 m^2, 1e2 m^2/s^2): the first measurement sets the position.
    """
    kf = KalmanFilter(dim_x=2, dim_z=1)
    kf.F = np.array([[1.0, period_s], [0.0, 1.0]])
    kf.H = np.array([[1.0, 0.0]])
    kf.Q = Q_discrete_white_noise(dim=2, dt=period_s, var=accel_sigma_m_s2**2)
    kf.R = np.array([[position_sigma_m**2]])
    kf.P = np.diag([1e4, 1e2])
    kf.x = np.zeros((2, columns))
    return kf


class KalmanLeaderEstimator:
    """``k`` followers' constant-velocity Kalman estimates of the leader, NED horizontal.

    Args:
        period_s: sample time T [s].
        accel_sigma_m_s2: std of the leader's white acceleration over a sample [m/s^2].
        position_sigma_m: std of each camera-derived leader position axis [m].
        k: number of followers.
    """

    def __init__(self, period_s: float, accel_sigma_m_s2: float, position_sigma_m: float, k: int) -> None:
        self.k = k
        self.kf = constant_velocity_filter(period_s, accel_sigma_m_s2, position_sigma_m, 2 * k)
        self.initialised = False

    @property
    def pos_ned_m(self) -> np.ndarray:
        """(k, 2) estimated leader position, NED [m]."""
        return self.kf.x[0].reshape(self.k, 2)

    @property
    def vel_ned_m_s(self) -> np.ndarray:
        """(k, 2) estimated leader velocity, NED [m/s]."""
        return self.kf.x[1].reshape(self.k, 2)

    def step(self, leader_pos_meas_ned_m: np.ndarray) -> np.ndarray:
        """Predict to this sample and fuse the measurements (k, 2) NED [m] (NaN = missing).

        Returns the updated leader velocity estimate (k, 2), NED [m/s]. Until a first
        measurement arrives the estimate stays at zero.
        """
        z = np.asarray(leader_pos_meas_ned_m, dtype=float).reshape(1, 2 * self.k)
        seen = ~np.isnan(z)
        if not self.initialised:
            if not seen.all():
                return self.vel_ned_m_s.copy()
            self.kf.x = np.vstack([z, np.zeros_like(z)])
            self.kf.P = np.diag([self.kf.R[0, 0], self.kf.P[1, 1]])
            self.initialised = True
            return self.vel_ned_m_s.copy()
        self.kf.predict()
        if seen.any():
            # Missing columns take their prediction as the measurement: zero innovation.
            z = np.where(seen, z, self.kf.x[0:1])
            self.kf.update(z, H=self.kf.H)  # H given: filterpy takes z as (1, columns)
        return self.vel_ned_m_s.copy()
