"""First-order per-axis velocity lag, laws.md (D2)/(D3) and the BAST plant (2.5).

Per NED axis ``tau * dv/dt = l - v`` and ``dp/dt = v``, with the command ``l`` held
constant over a step (zero-order hold). The step is integrated *exactly*, so any step
length gives the continuous-time answer for a held command; this is the limit of the
"fine inner step" laws.md asks for, at the cost of one step. The command is projected onto
Pi before use; Pi is convex and both the held command and the current velocity lie in it,
so the exact trajectory stays inside and the projection of V after the step is a no-op
except for round-off (we still apply it, as (D3) says).
"""

from __future__ import annotations

import numpy as np

from gcs_formation.models.limits import VelocityLimits


class FirstOrderVelocityModel:
    """k vehicles with per-axis velocity time constants ``tau_s`` (k, 3), in NED.

    An acceleration feed-forward ``a_ff`` is flown as an autopilot would: the effective
    command is ``l + tau * a_ff``.
    """

    def __init__(
        self,
        pos_ned_m: np.ndarray,
        vel_ned_m_s: np.ndarray,
        tau_s: np.ndarray,
        limits: VelocityLimits,
        project_state: bool = True,
    ) -> None:
        self.pos_ned_m = np.array(pos_ned_m, dtype=float).reshape(-1, 3)
        self.vel_ned_m_s = np.array(vel_ned_m_s, dtype=float).reshape(-1, 3)
        self.tau_s = np.array(tau_s, dtype=float).reshape(-1, 3)
        if np.any(self.tau_s <= 0):
            raise ValueError("time constants must be > 0")
        self.limits = limits
        self.project_state = project_state

    def step(
        self,
        vel_sp_ned_m_s: np.ndarray,
        dt_s: float,
        accel_ff_ned_m_s2: np.ndarray | None = None,
    ) -> None:
        command = np.asarray(vel_sp_ned_m_s, dtype=float)
        if accel_ff_ned_m_s2 is not None:
            command = command + self.tau_s * accel_ff_ned_m_s2
        command = self.limits.project(command)  # the held target stays in Pi (D3)
        decay = np.exp(-dt_s / self.tau_s)
        gap = self.vel_ned_m_s - command
        self.pos_ned_m = self.pos_ned_m + command * dt_s + gap * self.tau_s * (1.0 - decay)
        self.vel_ned_m_s = command + gap * decay
        if self.project_state:
            self.vel_ned_m_s = self.limits.project(self.vel_ned_m_s)
