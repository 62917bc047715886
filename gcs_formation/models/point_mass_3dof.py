"""3-DOF point mass with first-order speed, flight-path and course responses, laws.md (Z1).

State per vehicle: NED position, speed v [m/s], flight-path angle gamma [rad, + climbing],
course chi [rad, from North toward East]. The command arrives as a NED velocity setpoint
and is read as ``v_c = |v_sp|``, ``gamma_c``, ``chi_c`` (laws.md 3.7: exact when the law was
written for this model's time constants). Integrated with RK4 at the given step.
"""

from __future__ import annotations

import numpy as np

from gcs_formation.frames import (
    speed_course_fpa_to_vel_ned,
    vel_ned_to_speed_course_fpa,
    wrap_angle,
)
from gcs_formation.models.limits import VelocityLimits


class PointMass3DOFModel:
    """k vehicles; ``tau_s`` is (k, 3) = (tau_v, tau_gamma, tau_chi) in seconds."""

    def __init__(
        self,
        pos_ned_m: np.ndarray,
        vel_ned_m_s: np.ndarray,
        tau_s: np.ndarray,
        limits: VelocityLimits,
    ) -> None:
        self.pos_ned_m = np.array(pos_ned_m, dtype=float).reshape(-1, 3)
        speed, course, fpa = vel_ned_to_speed_course_fpa(np.asarray(vel_ned_m_s, float).reshape(-1, 3))
        self.speed_m_s, self.course_rad, self.flight_path_rad = speed, course, fpa
        self.tau_s = np.array(tau_s, dtype=float).reshape(-1, 3)
        if np.any(self.tau_s <= 0):
            raise ValueError("time constants must be > 0")
        self.limits = limits

    @property
    def vel_ned_m_s(self) -> np.ndarray:
        return speed_course_fpa_to_vel_ned(self.speed_m_s, self.course_rad, self.flight_path_rad)

    def _derivative(self, state: np.ndarray, command: np.ndarray) -> np.ndarray:
        v, gamma, chi = state[:, 3], state[:, 4], state[:, 5]
        d = np.empty_like(state)
        d[:, 0:3] = speed_course_fpa_to_vel_ned(v, chi, gamma)
        d[:, 3] = (command[:, 0] - v) / self.tau_s[:, 0]
        d[:, 4] = (command[:, 1] - gamma) / self.tau_s[:, 1]
        d[:, 5] = wrap_angle(command[:, 2] - chi) / self.tau_s[:, 2]
        return d

    def step(
        self,
        vel_sp_ned_m_s: np.ndarray,
        dt_s: float,
        accel_ff_ned_m_s2: np.ndarray | None = None,
    ) -> None:
        sp = self.limits.project(np.asarray(vel_sp_ned_m_s, dtype=float).reshape(-1, 3))
        speed_c, course_c, fpa_c = vel_ned_to_speed_course_fpa(sp)
        command = np.stack([speed_c, fpa_c, course_c], axis=1)
        state = np.column_stack([self.pos_ned_m, self.speed_m_s, self.flight_path_rad, self.course_rad])
        k1 = self._derivative(state, command)
        k2 = self._derivative(state + 0.5 * dt_s * k1, command)
        k3 = self._derivative(state + 0.5 * dt_s * k2, command)
        k4 = self._derivative(state + dt_s * k3, command)
        state = state + dt_s / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        self.pos_ned_m = state[:, 0:3]
        self.speed_m_s = state[:, 3]
        self.flight_path_rad = state[:, 4]
        self.course_rad = wrap_angle(state[:, 5])
