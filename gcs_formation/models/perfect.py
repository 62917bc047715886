"""Perfect tracking: the vehicle flies its (projected) velocity setpoint instantly.

Used for the BAST leader (``dP_L/dt = V_L(t)``) and as an oracle, as in Crazyswarm2's
"none" backend.
"""

from __future__ import annotations

import numpy as np

from gcs_formation.models.limits import VelocityLimits


class PerfectTrackingModel:
    """k vehicles whose NED velocity equals the command; positions integrate it exactly."""

    def __init__(self, pos_ned_m: np.ndarray, vel_ned_m_s: np.ndarray, limits: VelocityLimits) -> None:
        self.pos_ned_m = np.array(pos_ned_m, dtype=float).reshape(-1, 3)
        self.vel_ned_m_s = np.array(vel_ned_m_s, dtype=float).reshape(-1, 3)
        self.limits = limits

    def step(
        self,
        vel_sp_ned_m_s: np.ndarray,
        dt_s: float,
        accel_ff_ned_m_s2: np.ndarray | None = None,
    ) -> None:
        command = self.limits.project(np.asarray(vel_sp_ned_m_s, dtype=float))
        self.vel_ned_m_s = command
        self.pos_ned_m = self.pos_ned_m + command * dt_s
