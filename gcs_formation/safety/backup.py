"""The shield's braking manoeuvre in closed form: per-vehicle plans (the held sample, the
setpoint ramp toward the common braking velocity, the settling), their states on the
certificate's time grid and the pairwise clearance along them (see
:mod:`gcs_formation.safety.shield` for why and how they are used).

Frames and units: NED [m], [m/s], [m/s^2], times [s].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gcs_formation.mission.schema import FirstOrderModelConfig, PointMass3DOFModelConfig, VehicleConfig

# Grid of the certificate: points over the held sample, points over the braking horizon
# (quadratic spacing: dense where the vehicles are fast), horizon in time constants past
# the end of the ramp, and a stand-in for "zero" time constants (perfect tracking).
_GRID_HOLD = 6
_GRID_BRAKE = 24
SETTLE_TAUS = 6.0
TAU_FLOOR_S = 1e-9
# Obstacles hold their velocity "for ever": a hold time no manoeuvre reaches.
OBSTACLE_HOLD_S = 1e6


def norm3(x: np.ndarray) -> np.ndarray:
    """``np.linalg.norm(x, axis=-1)`` of vectors (..., 3), bit for bit the same (the same
    sums in the same order), without its generic reduction: 5x quicker on the (pairs,
    grid, 3) arrays of the pair test."""
    total = x[..., 0] * x[..., 0]
    total += x[..., 1] * x[..., 1]
    total += x[..., 2] * x[..., 2]
    return np.sqrt(total, out=total)


def shield_lag_s(vehicle: VehicleConfig) -> np.ndarray:
    """Per-axis first-order lag (3,) [s] the shield assumes for a vehicle (0 = perfect).

    The 3-DOF point mass uses its largest time constant on every axis (approximate)."""
    m = vehicle.model
    if isinstance(m, FirstOrderModelConfig):
        return np.asarray(m.tau_s, dtype=float)
    if isinstance(m, PointMass3DOFModelConfig):
        return np.full(3, max(m.tau_speed_s, m.tau_flight_path_s, m.tau_course_s))
    return np.zeros(3)


@dataclass(frozen=True)
class BrakingPlan:
    """Per-vehicle description of "hold s for t0, then brake toward the target" in the frame
    that moves at the common braking velocity c (arrays over k vehicles).

    Attributes: ``p`` (k, 3) position [m]; ``vh``/``sh`` (k, 3) velocity and held setpoint
    relative to the vehicle's braking target [m/s]; ``tau`` (k, 3) lag [s] (floored);
    ``t0`` (k,) time the braking ramp starts [s]; ``ramp`` (k,) ramp duration sigma* [s]
    (0 = one step); ``margin`` (k,) staircase-vs-ramp margin [m]; ``drift`` (k, 3) braking
    target minus c [m/s] (non-zero only when c is outside that vehicle's Pi); ``settle``
    (k,) end of the manoeuvre's significant part [s] (0 for obstacles); ``endless`` (k,)
    True where the motion does not come to rest in the c-frame (obstacles, drift).
    """

    p: np.ndarray
    vh: np.ndarray
    sh: np.ndarray
    tau: np.ndarray
    t0: np.ndarray
    ramp: np.ndarray
    margin: np.ndarray
    drift: np.ndarray
    settle: np.ndarray
    endless: np.ndarray

    def reach_m(self, horizon_s: float) -> np.ndarray:
        """(k,) bound on the path length of the manoeuvre [m] (the pair prefilter), in the
        c-frame; obstacles and drifting vehicles are counted over ``horizon_s``."""
        vmax = np.maximum(np.abs(self.vh), np.abs(self.sh))
        speed = np.linalg.norm(vmax, axis=1)
        hold = np.minimum(self.t0, self.settle) * speed
        lag = self.tau.max(axis=1) * speed  # every axis decays at least at 1/tau_max
        ramp = 0.5 * np.linalg.norm(self.sh, axis=1) * self.ramp
        obstacle = self.settle == 0.0
        endless = horizon_s * np.where(obstacle, np.linalg.norm(self.vh, axis=1), 0.0)
        drift = horizon_s * np.linalg.norm(self.drift, axis=1)
        return hold + lag + ramp + self.margin + endless + drift


def plan_states(plan: BrakingPlan, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Positions, velocities and setpoints (k, G, 3) in the c-frame at times ``t`` (G,).

    Held setpoint on [0, t0]: ``p + s t + (v - s) tau (1 - e^(-t/tau))``. From t0 the
    setpoint ramps linearly to 0 over sigma*: with eta = t - t0, the lag's response to
    the ramp is ``s Y(eta)``, Y = (1 - E) - (eta - tau (1 - E)) / sigma* while ramping
    (E = e^(-eta/tau)), then Y(sigma*) e^(-(eta - sigma*)/tau); the position adds
    ``s (R - tau Y)`` with R = int of the ramp (q = p + tau v integrates the setpoint).
    """
    tt = t[None, :, None]
    tau = plan.tau[:, None, :]
    t0 = plan.t0[:, None, None]
    ss = plan.ramp[:, None, None]
    p, vh, sh = plan.p[:, None, :], plan.vh[:, None, :], plan.sh[:, None, :]
    hold = tt <= t0
    e1 = np.exp(-np.minimum(tt, t0) / tau)
    pos_hold = p + sh * tt + (vh - sh) * tau * (1.0 - e1)
    vel_hold = sh + (vh - sh) * e1
    et0 = np.exp(-t0 / tau)
    p1 = p + sh * t0 + (vh - sh) * tau * (1.0 - et0)
    v1 = sh + (vh - sh) * et0
    eta = np.maximum(tt - t0, 0.0)
    e = np.exp(-eta / tau)
    ramping = ss > 0.0
    s_safe = np.where(ramping, ss, 1.0)
    within = eta <= ss
    y_in = (1.0 - e) - (eta - tau * (1.0 - e)) / s_safe
    es = np.exp(-ss / tau)
    y_end = (1.0 - es) - (ss - tau * (1.0 - es)) / s_safe
    y_out = y_end * np.exp(-np.maximum(eta - ss, 0.0) / tau)
    y = np.where(ramping, np.where(within, y_in, y_out), 0.0)
    r = np.where(ramping, np.where(within, eta - eta**2 / (2.0 * s_safe), 0.5 * ss), 0.0)
    pos_brake = p1 + tau * (1.0 - e) * v1 + sh * (r - tau * y)
    vel_brake = v1 * e + sh * y
    set_brake = sh * np.where(ramping, np.maximum(1.0 - eta / s_safe, 0.0), 0.0)
    drift = plan.drift[:, None, :]
    pos = np.where(hold, pos_hold, pos_brake) + drift * tt
    vel = np.where(hold, vel_hold, vel_brake) + drift
    sp = np.where(hold, sh, set_brake) + drift
    return pos, vel, sp


def rest_position(plan: BrakingPlan) -> np.ndarray:
    """(k, 3) where the manoeuvre ends in the c-frame (t = inf; meaningless if endless)."""
    et0 = np.exp(-plan.t0[:, None] / plan.tau)
    p1 = plan.p + plan.sh * plan.t0[:, None] + (plan.vh - plan.sh) * plan.tau * (1.0 - et0)
    v1 = plan.sh + (plan.vh - plan.sh) * et0
    return p1 + plan.tau * v1 + 0.5 * plan.sh * plan.ramp[:, None]


def turn_excess(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(k,) how much longer [m/s] the path from velocity a to b (k, 3) is when speed and
    direction change separately (| |a| - |b| | + max(|a|, |b|) * angle) than the straight
    segment |a - b| the first-order lag follows."""
    na = np.sqrt(np.einsum("ij,ij->i", a, a))
    nb = np.sqrt(np.einsum("ij,ij->i", b, b))
    cos = np.einsum("ij,ij->i", a, b) / np.maximum(na * nb, 1e-12)
    angle = np.arccos(np.clip(cos, -1.0, 1.0))
    chord = np.sqrt(np.einsum("ij,ij->i", a - b, a - b))
    return np.maximum(np.abs(na - nb) + np.maximum(na, nb) * angle - chord, 0.0)


@dataclass(frozen=True)
class Tracks:
    """Every vehicle's manoeuvre sampled on one time grid ``t`` (G,) [s]: positions ``pos``
    (3, k, G) [m] in the c-frame, one plane per axis (the pair test gathers a pair's rows
    from contiguous planes: 5x quicker than from (k, G, 3)); ``speed`` (k, G) [m/s] bounds the speed on
    [t_g, t_g+1] (:func:`interval_speed_m_s`); ``rest`` (k, 3) the position at t = inf and
    ``tail`` (k,) [m] the path length after the last grid point; plus the plan's
    ``margin`` and ``endless``."""

    t: np.ndarray
    pos: np.ndarray
    speed: np.ndarray
    rest: np.ndarray
    tail: np.ndarray
    margin: np.ndarray
    endless: np.ndarray


def interval_speed_m_s(vel: np.ndarray, sp: np.ndarray) -> np.ndarray:
    """(k, G) bound on the speed [m/s] on each grid interval [t_g, t_g+1], from the
    velocities and setpoints (k, G, 3) at the grid points: the lag keeps each velocity
    component between its value at t_g and the setpoints on the interval, and a setpoint
    component is linear there (or constant), so its size peaks at an end. Both ends count:
    at t_g alone a ramp toward a drift of the other sign (-0.2 -> +0.5 m/s) would be
    bounded by 0.3 m/s where the vehicle reaches 0.5."""
    sp_abs = np.abs(sp)
    sp_next = np.concatenate([sp_abs[:, 1:], sp_abs[:, -1:]], axis=1)
    return norm3(np.maximum(np.abs(vel), np.maximum(sp_abs, sp_next)))


def tracks_of(plan: BrakingPlan, period_s: float) -> Tracks:
    horizon = max(float(plan.settle.max(initial=0.0)) - period_s, period_s)
    u = (np.arange(1, _GRID_BRAKE + 1) / _GRID_BRAKE) ** 2  # dense early, where it is fast
    t = np.concatenate([np.linspace(0.0, period_s, _GRID_HOLD), period_s + horizon * u])
    pos, vel, sp = plan_states(plan, t)
    speed = interval_speed_m_s(vel, sp)
    # Setpoints are at rest by then; |v| decays at least like e^(-t/tau_max): path <= tau_max |v|.
    tail = plan.tau.max(axis=1) * norm3(vel[:, -1])
    planes = np.ascontiguousarray(np.moveaxis(pos, -1, 0))
    return Tracks(t, planes, speed, rest_position(plan), tail, plan.margin, plan.endless)


def _pair_distance_m(planes: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """(P, G) distances [m] between rows i and j (P,) of positions (3, k, G), the sums in
    :func:`norm3`'s order."""
    d = planes[0][i] - planes[0][j]
    total = d * d
    for axis in (1, 2):
        d = planes[axis][i] - planes[axis][j]
        total += d * d
    return np.sqrt(total, out=total)


def pair_clearance_m(tracks: Tracks, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """(P,) lower bound [m] on the distance between vehicles i and j over the whole
    manoeuvre, in continuous time: each grid interval is charged half the path both can
    cover on it (a point of a curve of length L is within L/2 of an end), then margins."""
    gap = _pair_distance_m(tracks.pos, i, j)  # (P, G)
    dt = np.diff(tracks.t)
    reach = 0.5 * (tracks.speed[i, :-1] + tracks.speed[j, :-1]) * dt
    worst = (np.minimum(gap[:, :-1], gap[:, 1:]) - reach).min(axis=1)
    # The settling tail [t_G, inf) ends at rest (unless the pair never comes to rest).
    rest = ~(tracks.endless[i] | tracks.endless[j])
    if rest.any():
        end_gap = norm3(tracks.rest[i] - tracks.rest[j])
        tail = np.minimum(gap[:, -1], end_gap) - 0.5 * (tracks.tail[i] + tracks.tail[j])
        worst = np.where(rest, np.minimum(worst, tail), worst)
    return worst - tracks.margin[i] - tracks.margin[j]
