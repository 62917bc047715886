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
(exact zero-order-hold integration, per-axis time constants). A time constant of 0 (perfect
tracking) is represented by 1 ms, which is exact to < 1 mm.

Speed limits. The position loop is bounded by ``xy_max_m_s`` / ``up_max_m_s`` /
``dn_max_m_s`` (the autopilot's position-control speeds). The *airframe* bounds the 3-D
speed of whatever it flies at ``speed_max_m_s`` (the flavour's ``SIM_SPEED_MAX``; +inf = no
airframe limit): the effective command ``setpoint + tau * feed-forward`` is scaled onto
that ball, which is exactly the ``max_speed_m_s`` projection of the mission's model, so the
velocity stays inside it too. On top, :data:`SANITY_SPEED_M_S` bounds any command (absurd
but finite inputs are never flown as is).

Wind (``SIM_WIND_*`` parameters, or :class:`sitl_stub.faults.Wind` per vehicle): a mean
wind ``w_mean`` [m/s] (a speed and the direction it blows *from*) plus gusts ``g``, a
first-order Gauss-Markov process per vehicle and axis: standard deviation ``gust_std``
[m/s] horizontally (30 % of it vertically: turbulence near the ground is weaker vertically),
correlation time ``gust_tau`` [s], exact discretisation ``g' = a g + sqrt(1 - a^2) std n``
with ``a = exp(-dt / gust_tau)`` and ``n`` standard normal from the fleet's seeded RNG.
Gusts are independent between vehicles: the worst case for a formation (real gusts are
correlated over tens of metres).

How the wind ``w = w_mean + g`` moves a vehicle. The stub flies *ground-velocity*
setpoints through a closed velocity loop, as the autopilots do; that loop has integral
action, so a steady wind leaves no steady ground-velocity error, and a *change* of wind
shows as a ground-velocity disturbance ``e`` that the loop rejects with its own lag:
``de/dt = -e / tau + dw/dt``, the same first-order lag ``tau`` that tracks commands. We do
not add the wind to the velocity (a vehicle drifting with the wind, which no position- or
velocity-controlled multicopter does), nor feed it as a force through the lag (a
proportional loop: a steady-state ground-speed error equal to the wind). Consequences:
a wind change ``dw`` displaces a vehicle by ``tau * dw`` in total (a 5 m/s gust front moves
a tau = 0.2 s vehicle 1 m, then its position loop or the formation law brings it back); a
``perfect`` vehicle (tau -> 0) is not moved. Within a step the change of wind is applied at
its start and ``e`` decays exactly (``(e + dw) exp(-dt / tau)``, displacement
``(e + dw) tau (1 - exp(-dt / tau))``). A vehicle on the ground does not drift (friction),
and the loop starts from no disturbance when it lifts off. Wind off (the default) costs
nothing: the wind step runs only while a row has wind, gusts or a decaying disturbance.

A step allocates little: the guidance arrays are updated in place, and work that is
rarely needed (acceleration-only axes, wind, yaw, ground contact) is skipped when no row
needs it. The last step's acceleration is computed only when asked (ATTITUDE).
"""

from __future__ import annotations

import math

import numpy as np

from gcs_formation.models import FirstOrderVelocityModel, VelocityLimits

IDLE, VEL, POS, ACC = 0, 1, 2, 3
_MIN_TAU_S = 1e-3
_FALL_SPEED_M_S = 10.0  # a disarmed vehicle in the air falls (no thrust)
#: Bound on any commanded speed [m/s], whatever the airframe: far above what the paper
#: scenarios command (~130 m/s transients), low enough that positions and MAVLink fields
#: stay finite and representable under absurd inputs.
SANITY_SPEED_M_S = 1000.0
#: Gusts per NED axis, relative to the horizontal standard deviation.
_GUST_AXES = np.array([1.0, 1.0, 0.3])


class _Unbounded(VelocityLimits):
    """The shared model's constraint set, left open: the airframe's bound is applied by
    :meth:`FleetPhysics.step` before the model (one norm per row instead of the general
    box/cone/ball projection, which the stub does not need)."""

    def project(self, vel_ned_m_s: np.ndarray) -> np.ndarray:
        return vel_ned_m_s


class FleetPhysics:
    """State and guidance arrays of ``n`` vehicles. Rows are vehicle indices.

    ``vel_ned_m_s`` is the ground velocity (the model's velocity plus the wind disturbance)
    after the last step; ``pos_ned_m`` the position.
    """

    def __init__(self, n: int, tau_s: np.ndarray, pos_ned_m: np.ndarray | None = None, seed: int = 0) -> None:
        self.n = n
        pos = np.zeros((n, 3)) if pos_ned_m is None else np.array(pos_ned_m, dtype=float)
        # The airframe's speed bound is applied here (see the module docstring), so the
        # shared model runs unbounded and does not project its state.
        self.model = FirstOrderVelocityModel(
            pos,
            np.zeros((n, 3)),
            np.maximum(np.asarray(tau_s, dtype=float), _MIN_TAU_S),
            _Unbounded(*vars(VelocityLimits.unbounded(n)).values()),
            project_state=False,
        )
        self.axis_mode = np.zeros((n, 3), dtype=np.int8)
        self.pos_t = pos.copy()
        self.vel_t = np.zeros((n, 3))
        self.acc_t = np.zeros((n, 3))
        self.kp_1_s = np.full(n, 0.4)
        #: rows whose position target moves on by its velocity target between setpoints
        #: (ArduCopter's GUIDED position+velocity: AC_PosControl advances the target)
        self.pos_t_moves = np.zeros(n, dtype=bool)
        self.xy_max_m_s = np.full(n, 10.0)
        self.up_max_m_s = np.full(n, 2.5)
        self.dn_max_m_s = np.full(n, 1.5)
        self.speed_max_m_s = np.full(n, SANITY_SPEED_M_S)  # airframe bound, <= the sanity bound
        self._cap2 = self.speed_max_m_s**2
        self.armed = np.zeros(n, dtype=bool)
        self.hold_ground = np.ones(n, dtype=bool)  # autopilot keeps it on the ground (landed)
        self.on_ground = pos[:, 2] >= 0.0
        self.yaw_rad = np.zeros(n)
        self.yaw_mode = np.zeros(n, dtype=np.int8)  # 0 hold, 1 target, 2 rate
        self.yaw_t_rad = np.zeros(n)
        self.yaw_rate_t = np.zeros(n)
        self.yaw_rate_max = np.full(n, math.radians(90.0))
        self.vel_sp = np.zeros((n, 3))
        self.vel_ned_m_s = np.zeros((n, 3))
        self._vel_prev = np.zeros((n, 3))
        self._dt_s = 1.0
        # wind
        self.wind_mean = np.zeros((n, 3))
        self.gust_std = np.zeros(n)
        self.gust_tau_s = np.full(n, 3.0)
        self._gust = np.zeros((n, 3))
        self._wind_prev = np.zeros((n, 3))
        self.dist = np.zeros((n, 3))
        self._wind_on = False
        self._rng = np.random.default_rng(seed)
        self.steps = 0

    # ---------------------------------------------------------------- views
    @property
    def pos_ned_m(self) -> np.ndarray:
        return self.model.pos_ned_m

    @property
    def accel_ned(self) -> np.ndarray:
        """Ground acceleration over the last step [m/s^2] (n, 3)."""
        return (self.vel_ned_m_s - self._vel_prev) / self._dt_s

    def set_tau(self, row: int, tau_s: tuple[float, float, float]) -> None:
        self.model.tau_s[row] = np.maximum(np.asarray(tau_s, dtype=float), _MIN_TAU_S)

    def set_speed_max(self, row: int, speed_m_s: float) -> None:
        """Airframe speed bound of ``row`` [m/s]; 0, inf or NaN: none (the sanity bound only)."""
        ok = math.isfinite(speed_m_s) and speed_m_s > 0.0
        self.speed_max_m_s[row] = min(speed_m_s, SANITY_SPEED_M_S) if ok else SANITY_SPEED_M_S
        self._cap2[row] = self.speed_max_m_s[row] ** 2

    def set_wind(
        self, row: int, speed_m_s: float, from_deg: float, gust_std_m_s: float, gust_tau_s: float
    ) -> None:
        """Wind of ``row`` from now on: mean ``speed_m_s`` [m/s] blowing *from* ``from_deg``
        [deg, 0 = North, 90 = East], gusts of std ``gust_std_m_s`` [m/s] and correlation time
        ``gust_tau_s`` [s] (see the module docstring). The change itself is a disturbance."""
        d = math.radians(from_deg)
        self.wind_mean[row] = (-speed_m_s * math.cos(d), -speed_m_s * math.sin(d), 0.0)
        self.gust_std[row] = gust_std_m_s
        self.gust_tau_s[row] = max(gust_tau_s, 1e-3)
        if gust_std_m_s == 0.0:
            self._gust[row] = 0.0  # gusts off now, not after a slow exponential fade
        self._wind_on = bool(
            self.gust_std.any() or self.wind_mean.any() or self.dist.any() or self._wind_prev.any()
        )

    # ---------------------------------------------------------------- step
    def step(self, dt_s: float) -> None:
        """Advance every vehicle by ``dt_s`` [s] holding the current guidance."""
        nz = np.count_nonzero  # (much cheaper than ndarray.any on small arrays)
        m = self.axis_mode
        model = self.model
        np.copyto(self._vel_prev, self.vel_ned_m_s)
        self._dt_s = dt_s
        acc_axes = m == ACC
        if nz(acc_axes):
            self.vel_t[acc_axes] += self.acc_t[acc_axes] * dt_s
        if nz(self.pos_t_moves):
            moving = (m == POS) & self.pos_t_moves[:, None]
            self.pos_t[moving] += self.vel_t[moving] * dt_s
        # no thrust when disarmed; an autopilot that holds the vehicle landed
        off = ~self.armed
        falling = off & ~self.on_ground
        off |= self.hold_ground & self.on_ground
        n_off = nz(off)
        if n_off == self.n and not nz(falling) and not self._wind_on and not nz(model.vel_ned_m_s):
            # every vehicle at rest on the ground: the exact step is the identity
            self.vel_sp = np.zeros((self.n, 3))
            self.steps += 1
            return
        pos_axes = m == POS
        if nz(pos_axes):
            # position loop, limited to the position-control speeds, on POS axes only
            sp = self.pos_t - model.pos_ned_m
            sp *= self.kp_1_s[:, None]
            h = np.hypot(sp[:, 0], sp[:, 1])
            over = h > self.xy_max_m_s
            if nz(over):
                sp[over, :2] *= (self.xy_max_m_s[over] / h[over])[:, None]
            np.clip(sp[:, 2], -self.up_max_m_s, self.dn_max_m_s, out=sp[:, 2])
            sp *= pos_axes
            sp += self.vel_t
        else:
            sp = self.vel_t.copy()
        sp *= m != IDLE
        # acceleration feed-forward (VEL and POS axes) flown as setpoint + tau * a_ff
        if nz(self.acc_t):
            sp += np.where(pos_axes | (m == VEL), self.acc_t, 0.0) * model.tau_s
        if n_off:
            sp[off] = 0.0
            if nz(falling):
                sp[falling, 2] = _FALL_SPEED_M_S
        # the airframe's (and the sanity) speed bound on the effective command
        speed2 = np.einsum("ij,ij->i", sp, sp)
        big = speed2 > self._cap2
        if nz(big):
            sp[big] *= np.sqrt(self._cap2[big] / speed2[big])[:, None]
        self.vel_sp = sp
        model.step(sp, dt_s)
        if self._wind_on:
            self._wind_step(dt_s)
        if nz(self.yaw_mode):
            self._yaw_step(dt_s)
        self._ground()
        np.add(model.vel_ned_m_s, self.dist, out=self.vel_ned_m_s)
        self.steps += 1

    def _wind_step(self, dt_s: float) -> None:
        """Advance the gusts and the wind disturbance ``dist``; move positions by it (see the
        module docstring)."""
        a = np.exp(-dt_s / self.gust_tau_s)[:, None]
        noise = self._rng.standard_normal((self.n, 3)) * _GUST_AXES
        self._gust = a * self._gust + np.sqrt(1.0 - a * a) * self.gust_std[:, None] * noise
        wind = self.wind_mean + self._gust
        tau = self.model.tau_s
        e = self.dist + (wind - self._wind_prev)
        e[self.on_ground] = 0.0  # on its legs: friction, no drift (and no disturbance at lift-off)
        self._wind_prev = wind
        decay = np.exp(-dt_s / tau)
        self.model.pos_ned_m += e * tau * (1.0 - decay)
        e *= decay
        e[np.abs(e) < 1e-12] = 0.0  # let a disturbance die out, so the wind step can stop
        self.dist = e
        self._wind_on = bool(self.gust_std.any() or self.wind_mean.any() or e.any() or wind.any())

    def _yaw_step(self, dt_s: float) -> None:
        ym = self.yaw_mode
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
        if np.count_nonzero(below):
            pos[below, 2] = 0.0
            v = self.model.vel_ned_m_s
            v[below, 2] = np.minimum(v[below, 2], 0.0)
            still = below & (self.vel_sp[:, 2] >= 0.0)
            v[still] = 0.0  # friction: a copter on its legs does not slide
            self.dist[below] = 0.0
        self.on_ground = below
