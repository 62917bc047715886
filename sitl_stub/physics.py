"""Vectorised physics of all stub vehicles: guidance -> velocity setpoint -> model -> ground.

Every row is one vehicle, in **its own** local NED frame about its home (the EKF origin),
metres and m/s, z down, ground at z = 0 (flat ground at the home's altitude).

Per axis the guidance is one of:

* ``IDLE``: velocity setpoint 0 (motors idle on the ground; hover in the air),
* ``VEL``: fly ``vel_t`` [m/s] (+ acceleration feed-forward ``acc_t`` [m/s^2]),
* ``POS``: a proportional position loop ``kp * (pos_t - pos)`` limited to the horizontal /
  climb / descent speeds, plus ``vel_t`` as velocity feed-forward,
* ``ACC``: acceleration only: the velocity setpoint integrates ``acc_t``.

The velocity setpoint is flown by :class:`gcs_formation.models.FirstOrderVelocityModel`
(exact zero-order-hold integration, per-axis time constants, the vehicle's velocity limits).
A time constant of 0 (perfect tracking) is represented by 1 ms, which is exact to < 1 mm.

Wind: an autopilot's velocity loop rejects wind with its own lag, so a *change* of wind
(onset, gust) shows as a ground-velocity disturbance ``e`` with ``de/dt = -e/tau + dw/dt``;
a steady wind has no steady effect on ground velocity (as with a real integrator). Gusts
are a first-order Gauss-Markov process, seeded.
"""

from __future__ import annotations

import math

import numpy as np

from gcs_formation.models import FirstOrderVelocityModel, VelocityLimits

IDLE, VEL, POS, ACC = 0, 1, 2, 3
_MIN_TAU_S = 1e-3
_FALL_SPEED_M_S = 10.0  # a disarmed vehicle in the air falls (no thrust)


class FleetPhysics:
    """State and guidance arrays of ``n`` vehicles. Rows are vehicle indices."""

    def __init__(self, n: int, limits: VelocityLimits, tau_s: np.ndarray,
                 pos_ned_m: np.ndarray | None = None, seed: int = 0) -> None:
        self.n = n
        pos = np.zeros((n, 3)) if pos_ned_m is None else np.array(pos_ned_m, dtype=float)
        self.model = FirstOrderVelocityModel(
            pos, np.zeros((n, 3)), np.maximum(np.asarray(tau_s, dtype=float), _MIN_TAU_S), limits
        )
        self.axis_mode = np.zeros((n, 3), dtype=np.int8)
        self.pos_t = pos.copy()
        self.vel_t = np.zeros((n, 3))
        self.acc_t = np.zeros((n, 3))
        self.kp_1_s = np.full(n, 0.4)
        self.xy_max_m_s = np.full(n, 10.0)
        self.up_max_m_s = np.full(n, 2.5)
        self.dn_max_m_s = np.full(n, 1.5)
        self.vel_cmd_max_m_s = np.full(n, 50.0)  # absolute sanity bound on any velocity command
        self.armed = np.zeros(n, dtype=bool)
        self.hold_ground = np.ones(n, dtype=bool)  # autopilot keeps it on the ground (landed)
        self.on_ground = pos[:, 2] >= 0.0
        self.yaw_rad = np.zeros(n)
        self.yaw_mode = np.zeros(n, dtype=np.int8)  # 0 hold, 1 target, 2 rate
        self.yaw_t_rad = np.zeros(n)
        self.yaw_rate_t = np.zeros(n)
        self.yaw_rate_max = np.full(n, math.radians(90.0))
        self.accel_ned = np.zeros((n, 3))  # last step's ground acceleration [m/s^2]
        self.vel_sp = np.zeros((n, 3))
        # wind
        self.wind_mean = np.zeros((n, 3))
        self.gust_std = np.zeros(n)
        self.gust_tau_s = np.full(n, 3.0)
        self._gust = np.zeros((n, 3))
        self._wind_prev = np.zeros((n, 3))
        self.dist = np.zeros((n, 3))
        self._rng = np.random.default_rng(seed)
        self.steps = 0

    # ---------------------------------------------------------------- views
    @property
    def pos_ned_m(self) -> np.ndarray:
        return self.model.pos_ned_m

    @property
    def vel_ned_m_s(self) -> np.ndarray:
        """Ground velocity: the model's velocity plus the wind disturbance."""
        return self.model.vel_ned_m_s + self.dist

    def set_tau(self, row: int, tau_s: tuple[float, float, float]) -> None:
        self.model.tau_s[row] = np.maximum(np.asarray(tau_s, dtype=float), _MIN_TAU_S)

    def set_wind(self, row: int, speed_m_s: float, from_deg: float, gust_std_m_s: float,
                 gust_tau_s: float) -> None:
        d = math.radians(from_deg)
        self.wind_mean[row] = (-speed_m_s * math.cos(d), -speed_m_s * math.sin(d), 0.0)
        self.gust_std[row] = gust_std_m_s
        self.gust_tau_s[row] = max(gust_tau_s, 1e-3)

    # ---------------------------------------------------------------- step
    def step(self, dt_s: float) -> None:
        """Advance every vehicle by ``dt_s`` [s] holding the current guidance."""
        m = self.axis_mode
        pos = self.model.pos_ned_m
        vel_before = self.vel_ned_m_s.copy()
        acc_axes = m == ACC
        if acc_axes.any():
            self.vel_t[acc_axes] += self.acc_t[acc_axes] * dt_s
        pc = self.kp_1_s[:, None] * (self.pos_t - pos)
        h = np.hypot(pc[:, 0], pc[:, 1])
        scale = np.minimum(1.0, self.xy_max_m_s / np.maximum(h, 1e-9))
        pc[:, :2] *= scale[:, None]
        pc[:, 2] = np.clip(pc[:, 2], -self.up_max_m_s, self.dn_max_m_s)
        sp = np.where(m == POS, pc + self.vel_t, np.where(m == IDLE, 0.0, self.vel_t))
        ff = np.where((m == VEL) | (m == POS), self.acc_t, 0.0)
        # sanity bound on any command (absurd but finite inputs)
        speed = np.linalg.norm(sp, axis=1)
        big = speed > self.vel_cmd_max_m_s
        if big.any():
            sp[big] *= (self.vel_cmd_max_m_s[big] / speed[big])[:, None]
        # no thrust when disarmed; an autopilot that holds the vehicle landed
        falling = ~self.armed & ~self.on_ground
        sp[~self.armed] = 0.0
        sp[falling, 2] = _FALL_SPEED_M_S
        held = self.hold_ground & self.on_ground
        sp[held] = 0.0
        ff[~self.armed | held] = 0.0
        self.vel_sp = sp
        self.model.step(sp, dt_s, ff)
        self._wind_step(dt_s)
        self._yaw_step(dt_s)
        self._ground()
        self.accel_ned = (self.vel_ned_m_s - vel_before) / dt_s
        self.steps += 1

    def _wind_step(self, dt_s: float) -> None:
        if not (self.gust_std.any() or self.wind_mean.any() or self.dist.any()):
            return
        a = np.exp(-dt_s / self.gust_tau_s)[:, None]
        noise = self._rng.standard_normal((self.n, 3)) * np.array([1.0, 1.0, 0.3])
        self._gust = a * self._gust + np.sqrt(1.0 - a * a) * self.gust_std[:, None] * noise
        wind = self.wind_mean + self._gust
        decay = np.exp(-dt_s / self.model.tau_s)
        self.dist = self.dist * decay + (wind - self._wind_prev)
        self._wind_prev = wind
        self.model.pos_ned_m = self.model.pos_ned_m + self.dist * dt_s

    def _yaw_step(self, dt_s: float) -> None:
        ym = self.yaw_mode
        if not ym.any():
            return
        err = np.arctan2(np.sin(self.yaw_t_rad - self.yaw_rad), np.cos(self.yaw_t_rad - self.yaw_rad))
        step_t = np.clip(err, -self.yaw_rate_max * dt_s, self.yaw_rate_max * dt_s)
        rate = np.clip(self.yaw_rate_t, -self.yaw_rate_max, self.yaw_rate_max) * dt_s
        dy = np.where(ym == 1, step_t, np.where(ym == 2, rate, 0.0))
        dy[~self.armed | (self.hold_ground & self.on_ground)] = 0.0
        y = self.yaw_rad + dy
        self.yaw_rad = np.arctan2(np.sin(y), np.cos(y))

    def _ground(self) -> None:
        pos = self.model.pos_ned_m
        below = pos[:, 2] >= 0.0
        if below.any():
            pos[below, 2] = 0.0
            v = self.model.vel_ned_m_s
            v[below, 2] = np.minimum(v[below, 2], 0.0)
            still = below & (self.vel_sp[:, 2] >= 0.0)
            v[still] = 0.0  # friction: a copter on its legs does not slide
            self.dist[below] = 0.0
        self.on_ground = below
