"""Safety layer over every law's output: pairwise separation, geofence, speed and
acceleration limits (pure math, no clock, no I/O).

Frames and units: positions NED [m] in the mission frame, velocities NED [m/s], setpoint
accelerations [m/s^2], times [s]. One call of :meth:`SetpointShaper.shape` is one law
sample; its setpoints are held for the law period T (zero-order hold).

Order, per sample: law -> geofence -> speed limits (Pi of laws.md D3) -> acceleration
limit (``|s_k - s_k-1| <= a_max T``) -> separation shield -> Pi again. The shield only ever
returns a point between two setpoints that already satisfy the speed and acceleration
limits, so nothing it does leaves them; the final Pi is a round-off guard.

Separation: a braking-backup barrier
------------------------------------
Why not the plain control barrier on setpoints that this module used to have
(``2 (p_i - p_j) . (v_i - v_j) >= -gamma (|p_i - p_j|^2 - d^2)``, solved by sweeps of
pairwise projections)? Three findings on back-stepping Z-T1 (missions/backstepping_3.yaml)
and the papers' vehicle models:

1. *Its solver was the cause of the Z-T1 divergence.* The sweeps added a correction for
   every constraint found violated and never released one (cyclic projections without the
   dual bookkeeping of Hildreth's or Dykstra's method), so with three coupled pairs they
   returned a feasible point far from the least-squares one: at t = 0 vehicle 2's law
   setpoint (142, 270, 70) m/s came back as (-27, -124, -4) m/s. The pairs then separated,
   the (L + B) consensus errors grew, the law's setpoints grew with them and so did the
   reversed corrections: exponential growth (1e11 m at 20 s). It is not wind-up of the
   laws' ``v + tau (...)`` form: with perfect-tracking vehicles and the 'accel_ff' inner
   loop (setpoint u, no measured velocity in it) it diverges the same way, and the same
   constraints solved exactly (Hildreth) converge. None of the three laws keeps a state
   driven by its own output (pigeon D5 and back-stepping Z9 are acceleration commands
   written about the measured velocity, rule S1; a persistent correction just acts as a
   counter-acceleration), so no anti-windup hook is needed; the shield below changes what
   is flown, and the laws see its effect through the measured states.
2. *Even solved exactly it changes the paper runs.* ``gamma h`` with h in m^2 lets a pair
   close only at ``gamma (d^2 - d_min^2) / (2 d)``, ~19 m/s at 38 m: the filter binds at
   40-120 m during Z-T1's 130 m/s transient, and Z-T1 then misses band (a) (49 m at 3 s
   for a 6 m band).
3. *It is not safe for lagged vehicles.* It constrains setpoints, but the vehicles follow
   them with a first-order lag tau (1 s for DENG): a pair closing at w m/s still travels
   about tau w after the setpoints stop, and an acceleration limit on the setpoints adds
   w^2 / (2 a_max) more.

The shield instead certifies, for each candidate setpoint, that a *braking manoeuvre* is
still possible afterwards. The backup: from the next sample on, every commanded vehicle
slews its setpoint in a straight line toward a common velocity c at its acceleration limit
(one step if a_max T covers it) and then holds c. c is the mean of the fleet's limited law
setpoints (so a formation cruising together needs no braking) or, with obstacles (rows we
do not command), their mean velocity (followers brake relative to an external leader),
constrained to every vehicle's Pi. For the first-order model (D2) the motion is closed-form: with
``q = p + tau v`` (position + tau * velocity) ``dq/dt = s`` exactly, the setpoint ramp
integrates to a parabola and the lag to exponentials, per axis. A candidate is *certified*
when, for every pair, the distance along the whole manoeuvre (the held sample, the ramp and
the settling, to t = inf) stays >= d_min. The distance is evaluated on a grid, and each
grid interval is charged half the path length both vehicles can cover in it (a point on a
curve of length L is within L/2 of an end), so the bound holds in continuous time, between
law samples too; the setpoint staircase of the real braking (steps of a_max T) differs
from the continuous ramp used in the formulas by at most a_max T^2 / 4 in position, charged
as a margin.

Why this design (against a relative-degree-2 / HOCBF on setpoints, or a margin): it is
safe by construction with lag *and* with the acceleration and speed limits - the backup is
itself an admissible setpoint sequence (it stays on the segment from an admissible setpoint
to c, inside the convex Pi, and moves at a_max), so *recursive feasibility* holds: if the
current state is certified, applying the backup's first step certifies the next state
(the remaining manoeuvre is the same), whatever the law asks. A HOCBF needs its extra
condition (closing speed <= gamma_1 h) to hold initially and has no answer when the limits
make its constraint infeasible; a fixed margin is either unsafe at speed or wasteful in
formation. And the shield never touches a pair whose manoeuvre is clear: the paper
missions, whose vehicles stay >= 6.4 m apart even when braking from their fastest
transients, fly bit-for-bit as with the shield off. It is still off by default: the pair
search costs 0.1 s (pigeon) to 1 s (back-stepping) per law sample at 250 vehicles.

Per sample, the shield tries the law's (limited) setpoint; for each vehicle of a pair that
fails the certificate it tries, in turn, that setpoint with the pair's closing component
removed (so vehicles may slide past each other), then blends of it with the backup's first
step (1/2, 1/4, 1/10), then the backup step itself (a vehicle that had to brake starts the
next sample's search one level lower, which only saves time). c follows the fleet only
while the law's setpoints certify as they are; once the shield has to act it keeps the
previous sample's c, under which the current state was certified, so the backup it
certified is still there. A pair far enough apart that no manoeuvre could bring it within
d_min (a path-length bound) is not even evaluated.

Limits of the guarantee (documented, not hidden): it is exact for the first-order and
perfect models with exact measurements. The 3-DOF point mass (Z1) is treated as a
first-order lag with its largest time constant plus a heuristic turning margin (it reaches
a new velocity by turning, see ``SeparationShield.turning``): tested, not proven. Vehicles
we do not command (an external leader, a lost vehicle) are obstacles predicted at constant
velocity over the braking horizon; nothing can be promised against one that steers into
us. A pair already closer than d_min (an unsafe initial state, or model error) may not get
closer than 90 % of its current distance. Symmetric head-on pairs can stop nose to nose
(safe, but the formation waits): the shield guarantees separation, not progress. The
orchestrator sends a law's acceleration feed-forward separately unless it folds it in as
``simulate`` does (``SetpointShaper.folds_feedforward``); the certificate assumes it is.

The geofence is a vertical cylinder (centre, radius) and an altitude band in the mission
frame; a setpoint that would carry a vehicle out within ``horizon_s`` is clamped to the
fence, and one outside is pointed back in. Separation has priority over the fence.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, cast

import numpy as np

from gcs_formation.mission.schema import (
    FirstOrderModelConfig,
    GeofenceConfig,
    Mission,
    PointMass3DOFModelConfig,
    VehicleConfig,
)
from gcs_formation.models import VelocityLimits, limits_from_config
from gcs_formation.models.limits import limit_rate

# Grid of the certificate: points over the held sample, points over the braking horizon
# (quadratic spacing: dense where the vehicles are fast), horizon in time constants past
# the end of the ramp, and a stand-in for "zero" time constants (perfect tracking).
_GRID_HOLD = 6
_GRID_BRAKE = 24
_SETTLE_TAUS = 6.0
_TAU_FLOOR_S = 1e-9
# Obstacles hold their velocity "for ever": a hold time no manoeuvre reaches.
_OBSTACLE_HOLD_S = 1e6
# Blend factors toward the backup, tried in order after the tangential candidate.
_BLENDS = (0.5, 0.25, 0.1, 0.0)
# Start of the fleet-size above which pairs are searched with a k-d tree.
_KDTREE_FROM = 64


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
class _Plan:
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


def _states(plan: _Plan, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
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


def _rest_position(plan: _Plan) -> np.ndarray:
    """(k, 3) where the manoeuvre ends in the c-frame (t = inf; meaningless if endless)."""
    et0 = np.exp(-plan.t0[:, None] / plan.tau)
    p1 = plan.p + plan.sh * plan.t0[:, None] + (plan.vh - plan.sh) * plan.tau * (1.0 - et0)
    v1 = plan.sh + (plan.vh - plan.sh) * et0
    return p1 + plan.tau * v1 + 0.5 * plan.sh * plan.ramp[:, None]


def _turn_excess(a: np.ndarray, b: np.ndarray) -> np.ndarray:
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
class _Tracks:
    """Every vehicle's manoeuvre sampled on one time grid ``t`` (G,) [s]: positions ``pos``
    (k, G, 3) [m] in the c-frame; ``speed`` (k, G) [m/s] bounds the speed on
    [t_g, t_g+1] (the lag keeps each velocity component between its value at t_g and the
    setpoints after it, which only shrink); ``rest`` (k, 3) the position at t = inf and
    ``tail`` (k,) [m] the path length after the last grid point; plus the plan's
    ``margin`` and ``endless``."""

    t: np.ndarray
    pos: np.ndarray
    speed: np.ndarray
    rest: np.ndarray
    tail: np.ndarray
    margin: np.ndarray
    endless: np.ndarray


def _tracks(plan: _Plan, period_s: float) -> _Tracks:
    horizon = max(float(plan.settle.max(initial=0.0)) - period_s, period_s)
    u = (np.arange(1, _GRID_BRAKE + 1) / _GRID_BRAKE) ** 2  # dense early, where it is fast
    t = np.concatenate([np.linspace(0.0, period_s, _GRID_HOLD), period_s + horizon * u])
    pos, vel, sp = _states(plan, t)
    speed = np.linalg.norm(np.maximum(np.abs(vel), np.abs(sp)), axis=-1)
    # Setpoints are at rest by then; |v| decays at least like e^(-t/tau_max): path <= tau_max |v|.
    tail = plan.tau.max(axis=1) * np.linalg.norm(vel[:, -1], axis=-1)
    return _Tracks(t, pos, speed, _rest_position(plan), tail, plan.margin, plan.endless)


def pair_clearance_m(tracks: _Tracks, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """(P,) lower bound [m] on the distance between vehicles i and j over the whole
    manoeuvre, in continuous time: each grid interval is charged half the path both can
    cover on it (a point of a curve of length L is within L/2 of an end), then margins."""
    gap = np.linalg.norm(tracks.pos[i] - tracks.pos[j], axis=-1)  # (P, G)
    dt = np.diff(tracks.t)
    reach = 0.5 * (tracks.speed[i, :-1] + tracks.speed[j, :-1]) * dt
    worst = (np.minimum(gap[:, :-1], gap[:, 1:]) - reach).min(axis=1)
    # The settling tail [t_G, inf) ends at rest (unless the pair never comes to rest).
    rest = ~(tracks.endless[i] | tracks.endless[j])
    if rest.any():
        end_gap = np.linalg.norm(tracks.rest[i] - tracks.rest[j], axis=-1)
        tail = np.minimum(gap[:, -1], end_gap) - 0.5 * (tracks.tail[i] + tracks.tail[j])
        worst = np.where(rest, np.minimum(worst, tail), worst)
    return worst - tracks.margin[i] - tracks.margin[j]


@dataclass(frozen=True)
class ShieldResult:
    """One shield call: ``setpoints`` (n, 3) [m/s] (rows we command), ``level`` (n,) per
    row (0 = the law's setpoint untouched, 1 = closing component removed, 2.. = blends
    toward the backup, last = the backup step), ``c_m_s`` (3,) the braking velocity used,
    ``certified`` False if some pair could not be certified even by braking."""

    setpoints: np.ndarray
    level: np.ndarray
    c_m_s: np.ndarray
    certified: bool


@dataclass(frozen=True)
class SeparationShield:
    """Braking-backup separation shield (see the module docstring).

    Attributes:
        min_separation_m: d_min, 3-D [m].
        period_s: law period T, the hold time of a setpoint [s].
        tau_s: (n, 3) first-order lag per vehicle and NED axis [s] (0 = perfect).
        max_accel_m_s2: (n,) setpoint acceleration limit [m/s^2] (inf = unbounded).
        limits: Pi of every vehicle (n rows).
        turning: (n,) True for vehicles that reach a setpoint by turning (the 3-DOF point
            mass, Z1: speed and direction lag separately) rather than along the straight
            line of the first-order lag: each is charged tau times how much longer the
            polar path from v to s and from s to c is than the straight one in velocity
            space (:func:`_turn_excess`). A heuristic margin, not a proof. None: none.
    """

    min_separation_m: float
    period_s: float
    tau_s: np.ndarray
    max_accel_m_s2: np.ndarray
    limits: VelocityLimits
    turning: np.ndarray | None = None

    if TYPE_CHECKING:  # set in __post_init__; declared for mypy only, not dataclass fields
        _uniform: bool = field(init=False)
        _first_limits: VelocityLimits = field(init=False)
        _tau_max: np.ndarray = field(init=False)
        _accel: np.ndarray = field(init=False)
        _accel_finite: np.ndarray = field(init=False)
        _triu: tuple[np.ndarray, np.ndarray] | None = field(init=False)
        _turn_gain: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        # Constants of the fast path (frozen dataclass: set through object.__setattr__).
        lim = self.limits
        uniform = all(
            np.array_equal(np.broadcast_to(a[:1], a.shape), a, equal_nan=True)
            for a in (
                lim.vel_min_ned_m_s,
                lim.vel_max_ned_m_s,
                lim.max_speed_m_s,
                lim.tan_max_sideslip,
                lim.forward_axis,
            )
        )
        n = lim.max_speed_m_s.size
        accel = np.asarray(self.max_accel_m_s2, dtype=float)
        const = {
            "_uniform": uniform,
            "_first_limits": lim.subset([0]) if n else lim,
            "_tau_max": np.asarray(self.tau_s, dtype=float).max(axis=1),
            "_accel": np.where(np.isfinite(accel), accel, 0.0),
            "_accel_finite": np.isfinite(accel),
            "_triu": np.triu_indices(n, k=1) if n <= _KDTREE_FROM else None,
            "_turn_gain": np.where(
                np.zeros(n, dtype=bool) if self.turning is None else np.asarray(self.turning, dtype=bool),
                np.asarray(self.tau_s, dtype=float).max(axis=1),
                0.0,
            ),
        }
        for key, value in const.items():
            object.__setattr__(self, key, value)

    # ------------------------------------------------------------------ pieces

    def braking_velocity(
        self,
        setpoints: np.ndarray,
        active: np.ndarray,
        vel_ned_m_s: np.ndarray | None = None,
    ) -> np.ndarray:
        """Common braking velocity c (3,) [m/s], inside every active vehicle's Pi: the mean
        of the active setpoints or, when there are obstacles (rows not commanded, with a
        known ``vel_ned_m_s``), of the obstacles' velocities: braking then means matching
        them (an external leader's followers brake relative to it)."""
        c = setpoints[active].mean(axis=0)
        if vel_ned_m_s is not None and not active.all():
            obstacles = ~active & np.isfinite(vel_ned_m_s).all(axis=1)
            if obstacles.any():
                c = vel_ned_m_s[obstacles].mean(axis=0)
        if self._uniform:  # one set: its projection is in every vehicle's Pi
            return self._first_limits.project(c[None, :])[0]
        lim = self.limits.subset(np.flatnonzero(active))
        k = lim.max_speed_m_s.size

        def outside(x: np.ndarray) -> bool:
            return bool(lim.violation(np.broadcast_to(x, (k, 3)), tol=1e-12).any())

        # Pull c toward a point common to every Pi (the slowest point of the boxes'
        # intersection), by bisection along the segment: the sets are convex.
        anchor = np.clip(np.zeros(3), lim.vel_min_ned_m_s.max(axis=0), lim.vel_max_ned_m_s.min(axis=0))
        if not outside(c) or outside(anchor):
            return c  # inside already, or no common point found (drift is then charged)
        lo, hi = 0.0, 1.0
        for _ in range(30):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if not outside(anchor + mid * (c - anchor)) else (lo, mid)
        return anchor + lo * (c - anchor)

    def backup_step(self, prev: np.ndarray, target: np.ndarray) -> np.ndarray:
        """First setpoint of the braking manoeuvre: ``prev`` moved toward ``target`` by at
        most a_max T (n, 3) [m/s]."""
        return limit_rate(prev, target, self.max_accel_m_s2 * self.period_s)

    def _plan(
        self,
        pos: np.ndarray,
        vel: np.ndarray,
        sp: np.ndarray,
        c: np.ndarray,
        target: np.ndarray,
        active: np.ndarray,
    ) -> _Plan:
        """Plans for all n rows: active rows hold ``sp`` then brake toward ``target``;
        obstacles keep their measured velocity."""
        T = self.period_s
        sh = np.where(active[:, None], sp - target, vel - c)
        vh = np.where(active[:, None], vel - target, vel - c)
        tau = np.where(active[:, None], np.maximum(self.tau_s, _TAU_FLOOR_S), _TAU_FLOOR_S)
        speed = np.linalg.norm(sh, axis=1)
        a_max = self._accel
        ramping = self._accel_finite & (a_max * T < speed)
        ramp = np.where(ramping, speed / np.where(ramping, a_max, 1.0), 0.0)
        # The real braking is a staircase (steps of a_max T at each sample from T on); the
        # continuous ramp from T/2 matches it in the mean, within a_max T^2 / 4 in position.
        t0 = np.where(ramping, 0.5 * T, T)
        margin = np.where(ramping, 0.25 * a_max * T * T, 0.0)
        if self._turn_gain.any():
            margin = margin + self._turn_gain * (
                _turn_excess(vel, sp) + _turn_excess(sp, np.where(active[:, None], target, vel))
            )
        drift = np.where(active[:, None], target - c, 0.0)
        moving_obstacle = ~active & (np.linalg.norm(vh, axis=1) > 1e-12)
        endless = moving_obstacle | (np.abs(drift).max(axis=1) > 1e-12)
        settle = np.where(active, t0 + ramp + _SETTLE_TAUS * tau.max(axis=1), 0.0)
        return _Plan(
            p=np.asarray(pos, dtype=float),
            vh=vh,
            sh=sh,
            tau=tau,
            t0=np.where(active, t0, _OBSTACLE_HOLD_S),
            ramp=np.where(active, ramp, 0.0),
            margin=np.where(active, margin, 0.0),
            drift=drift,
            settle=settle,
            endless=endless,
        )

    def _pairs(self, pos: np.ndarray, reach: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pairs (i < j) whose manoeuvres could come within d_min: |p_ij| < d + r_i + r_j."""
        if self._triu is not None:
            i, j = self._triu
        else:
            from scipy.spatial import cKDTree

            radius = self.min_separation_m + 2.0 * float(reach.max(initial=0.0))
            pairs = cKDTree(pos).query_pairs(radius, output_type="ndarray")
            if pairs.size == 0:
                return np.zeros(0, dtype=int), np.zeros(0, dtype=int)
            i, j = pairs[:, 0], pairs[:, 1]
        gap = pos[i] - pos[j]
        close = np.einsum("ij,ij->i", gap, gap) < (self.min_separation_m + reach[i] + reach[j]) ** 2
        return i[close], j[close]

    # ------------------------------------------------------------------ the shield

    def apply(
        self,
        pos_ned_m: np.ndarray,
        vel_ned_m_s: np.ndarray,
        nominal_ned_m_s: np.ndarray,
        previous_ned_m_s: np.ndarray,
        c_previous_m_s: np.ndarray | None,
        active: np.ndarray,
        start_level: np.ndarray | None = None,
    ) -> ShieldResult:
        """Certified setpoints for the ``active`` rows (n, 3) [m/s].

        ``nominal_ned_m_s`` are the law's setpoints already within each vehicle's speed
        and acceleration limits; ``previous_ned_m_s`` the setpoints applied over the last
        sample (the acceleration limit's reference); ``c_previous_m_s`` the braking
        velocity under which the current state was certified (None at the first call).
        Inactive rows are obstacles (their measured velocity, held). ``start_level`` (n,)
        is where each row's search starts (a warm start: the previous sample's level minus
        one, so a vehicle that had to brake relaxes one level per sample instead of being
        searched from the top; only a cost saving, the certificate is the same).
        """
        active = np.asarray(active, dtype=bool)
        c_new = self.braking_velocity(nominal_ned_m_s, active, vel_ned_m_s)
        if self._clear(pos_ned_m, vel_ned_m_s, nominal_ned_m_s, c_new, active):
            return ShieldResult(nominal_ned_m_s, np.zeros(active.size, dtype=int), c_new, True)
        args = (pos_ned_m, vel_ned_m_s, nominal_ned_m_s, previous_ned_m_s)
        if c_previous_m_s is None:
            return self._certify(*args, c_new, active, start_level)
        # c follows the fleet only while the law's setpoints certify as they are; once the
        # shield has to act, it keeps the c under which the current state was certified,
        # whose backup is still available (recursive feasibility).
        as_is = self._certify(*args, c_new, active, None, max_level=0)
        if as_is.certified:
            return as_is
        return self._certify(*args, c_previous_m_s, active, start_level)

    def _clear(
        self,
        pos: np.ndarray,
        vel: np.ndarray,
        nominal: np.ndarray,
        c: np.ndarray,
        active: np.ndarray,
    ) -> bool:
        """Fast path: True if no pair can come within d_min whatever the manoeuvre, by the
        path-length bound of :meth:`_Plan.reach_m` with the law's setpoints (every row
        commanded and one Pi for all; otherwise False and the full certificate runs)."""
        if not self._uniform or self._triu is None or not active.all():
            return False
        i, j = self._triu
        sh = nominal - c
        dv = vel - c
        # Hold for T then settle: |vmax| T + tau_max |vmax|, |vmax|^2 <= |v - c|^2 + |s - c|^2
        # (vmax: the larger of the two per axis). NaN anywhere fails the test below.
        reach = np.sqrt(np.einsum("ij,ij->i", dv, dv) + np.einsum("ij,ij->i", sh, sh)) * (
            self.period_s + self._tau_max
        )
        if self._accel_finite.any():
            speed = np.sqrt(np.einsum("ij,ij->i", sh, sh))
            a = self._accel
            ramping = self._accel_finite & (a * self.period_s < speed)
            safe_a = np.where(ramping, a, 1.0)
            reach = reach + np.where(ramping, 0.5 * speed * speed / safe_a + 0.25 * a * self.period_s**2, 0.0)
        if self._turn_gain.any():
            to_c = _turn_excess(nominal, np.broadcast_to(c, nominal.shape))
            reach = reach + self._turn_gain * (_turn_excess(vel, nominal) + to_c)
        gap = pos[i] - pos[j]
        # One bound for all pairs (the two largest reaches) first: the common case is cheap.
        far = np.einsum("ij,ij->i", gap, gap) >= (self.min_separation_m + 2.0 * reach.max()) ** 2
        if far.all():
            return True
        far = np.einsum("ij,ij->i", gap, gap) >= (self.min_separation_m + reach[i] + reach[j]) ** 2
        return bool(far.all())

    def _certify(
        self,
        pos: np.ndarray,
        vel: np.ndarray,
        nominal: np.ndarray,
        prev: np.ndarray,
        c: np.ndarray,
        active: np.ndarray,
        start_level: np.ndarray | None,
        max_level: int = 1 + len(_BLENDS),
    ) -> ShieldResult:
        """Search the candidates (levels) until every pair is certified under braking
        velocity ``c``; ``max_level`` = 0 only checks the law's setpoints."""
        n = pos.shape[0]
        target = np.where(active[:, None], self.limits.project(np.broadcast_to(c, (n, 3))), c)
        backup = self.backup_step(prev, target)
        factor = np.array((1.0, 1.0, *_BLENDS))  # per level; level 1 is the slide itself
        # Rows without a usable measurement (never heard) take no part.
        known = np.isfinite(pos).all(axis=1) & np.isfinite(vel).all(axis=1)
        pos = np.where(known[:, None], pos, 0.0)
        vel = np.where(known[:, None], vel, 0.0)
        sp = np.where(active[:, None], nominal, 0.0)
        slide = nominal.copy()  # level-1 candidate: closing components removed
        level = np.zeros(n, dtype=int)
        if start_level is not None:
            level = np.where(active, np.clip(start_level, 0, max_level), 0)
            warm = np.flatnonzero(level > 0)
            if warm.size:
                # Slide away from every pair that could come close with the law's setpoints.
                plan = self._plan(pos, vel, sp, c, target, active)
                i, j = self._pairs(pos, plan.reach_m(float(plan.settle.max(initial=0.0))))
                slide[warm] = self._slide(pos, nominal, prev, i, j, warm, active)
                sp[warm] = backup[warm] + factor[level[warm]][:, None] * (slide[warm] - backup[warm])
        certified = True
        for _ in range(max_level * n + 1):
            plan = self._plan(pos, vel, sp, c, target, active)
            i, j = self._pairs(pos, plan.reach_m(float(plan.settle.max(initial=0.0))))
            keep = (active[i] | active[j]) & known[i] & known[j]
            i, j = i[keep], j[keep]
            if i.size == 0:
                break
            clearance = pair_clearance_m(_tracks(plan, self.period_s), i, j)
            # A pair already inside d_min (unsafe start, model error) may only open up, or
            # close to no less than 90 % of its distance.
            now = np.linalg.norm(pos[i] - pos[j], axis=1)
            need = np.where(now >= self.min_separation_m, self.min_separation_m, 0.9 * now)
            bad = clearance < need
            if not bad.any():
                break
            bi, bj = i[bad], j[bad]
            members = np.unique(np.concatenate([bi[active[bi]], bj[active[bj]]]))
            k = members[level[members] < max_level]
            if k.size == 0:
                certified = False  # every vehicle of a failing pair already brakes
                break
            starting = k[level[k] == 0]
            if starting.size:
                slide[starting] = self._slide(pos, nominal, prev, bi, bj, starting, active)
            level[k] += 1
            sp[k] = backup[k] + factor[level[k]][:, None] * (slide[k] - backup[k])
        out = np.where(active[:, None], sp, nominal)
        return ShieldResult(out, level, np.asarray(c, dtype=float), certified)

    def _slide(
        self,
        pos: np.ndarray,
        nominal: np.ndarray,
        prev: np.ndarray,
        bi: np.ndarray,
        bj: np.ndarray,
        rows: np.ndarray,
        active: np.ndarray,
    ) -> np.ndarray:
        """Level-1 candidates for ``rows``: the nominal setpoint with the closing part of
        each failing pair's relative setpoint removed (shared by the active members), back
        inside Pi and the acceleration limit."""
        sp = nominal.copy()
        rel = pos[bi] - pos[bj]
        norm = np.linalg.norm(rel, axis=1, keepdims=True)
        unit = np.where(norm > 1e-9, rel / np.maximum(norm, 1e-9), np.array([1.0, 0.0, 0.0]))
        closing = np.einsum("ij,ij->i", unit, nominal[bi] - nominal[bj])
        fix = np.maximum(-closing, 0.0)[:, None] * unit  # add to i, subtract from j
        share_i = active[bi].astype(float)
        share_j = active[bj].astype(float)
        total = np.maximum(share_i + share_j, 1.0)
        np.add.at(sp, bi, fix * (share_i / total)[:, None])
        np.add.at(sp, bj, -fix * (share_j / total)[:, None])
        sub = self.limits.subset(rows)
        step = self.max_accel_m_s2[rows] * self.period_s
        return limit_rate(prev[rows], sub.project(sp[rows]), step)


@dataclass(frozen=True)
class CylinderFence:
    """Vertical cylinder and altitude band, mission frame.

    Attributes:
        center_ne_m: (North, East) of the axis [m].
        radius_m: horizontal radius [m].
        min_alt_m / max_alt_m: altitude band, height above the mission origin (-down) [m].
        horizon_s: look-ahead of the clamp [s].
        return_speed_m_s: speed toward the inside for a vehicle found outside.
    """

    center_ne_m: tuple[float, float]
    radius_m: float
    min_alt_m: float
    max_alt_m: float
    horizon_s: float = 2.0
    return_speed_m_s: float = 1.0

    def breached(self, pos_ned_m: np.ndarray) -> np.ndarray:
        """(n,) True where a vehicle is outside the fence."""
        ne = pos_ned_m[:, :2] - np.asarray(self.center_ne_m)
        return (np.hypot(ne[:, 0], ne[:, 1]) > self.radius_m) | _outside_band(
            pos_ned_m, self.min_alt_m, self.max_alt_m
        )

    def apply(self, pos_ned_m: np.ndarray, vel_sp_ned_m_s: np.ndarray) -> np.ndarray:
        """Setpoints (n, 3) that keep every vehicle inside within the horizon."""
        v = np.array(vel_sp_ned_m_s, dtype=float)
        t = self.horizon_s
        ne = pos_ned_m[:, :2] - np.asarray(self.center_ne_m)
        r = np.hypot(ne[:, 0], ne[:, 1])
        radial = ne / np.maximum(r, 1e-9)[:, None]
        v_out = np.einsum("ij,ij->i", v[:, :2], radial)
        # Horizontal: outward speed limited so that r + v_out * t <= R (inward if outside).
        max_out = (self.radius_m - r) / t
        max_out = np.where(r > self.radius_m, -self.return_speed_m_s, max_out)
        over = v_out > max_out
        v[over, :2] -= ((v_out - max_out)[over])[:, None] * radial[over]
        _clamp_altitude(pos_ned_m, v, self.min_alt_m, self.max_alt_m, t, self.return_speed_m_s)
        return v


def _outside_band(pos_ned_m: np.ndarray, min_alt_m: float, max_alt_m: float) -> np.ndarray:
    alt = -pos_ned_m[:, 2]
    return (alt < min_alt_m) | (alt > max_alt_m)


def _clamp_altitude(
    pos_ned_m: np.ndarray,
    v: np.ndarray,
    min_alt_m: float,
    max_alt_m: float,
    horizon_s: float,
    return_speed_m_s: float,
) -> None:
    """In place: the climb rate -vd keeps the altitude in [min, max] over the horizon (a
    vehicle outside the band is sent back at ``return_speed_m_s``)."""
    alt = -pos_ned_m[:, 2]
    climb = -v[:, 2]
    hi = np.where(alt > max_alt_m, -return_speed_m_s, (max_alt_m - alt) / horizon_s)
    lo = np.where(alt < min_alt_m, return_speed_m_s, (min_alt_m - alt) / horizon_s)
    v[:, 2] = -np.clip(climb, lo, np.maximum(lo, hi))


@dataclass(frozen=True)
class PolygonFence:
    """Convex polygon (vertices North, East [m], either winding) and altitude band, mission
    frame. Each edge is a half-plane; the outward speed toward an edge is limited so that
    the vehicle stays inside over ``horizon_s``, and a vehicle outside an edge is sent back
    across it at ``return_speed_m_s``. Edges are applied in turn (exact when only one
    binds; near a vertex two may, and the later one wins a little of the earlier back)."""

    vertices_ne_m: tuple[tuple[float, float], ...]
    min_alt_m: float
    max_alt_m: float
    horizon_s: float = 2.0
    return_speed_m_s: float = 1.0

    def _edges(self) -> tuple[np.ndarray, np.ndarray]:
        """Edge start points (k, 2) and inward unit normals (k, 2)."""
        pts = np.asarray(self.vertices_ne_m, dtype=float)
        d = np.roll(pts, -1, axis=0) - pts
        area2 = float(np.sum(pts[:, 0] * np.roll(pts[:, 1], -1) - np.roll(pts[:, 0], -1) * pts[:, 1]))
        normal = np.stack([-d[:, 1], d[:, 0]], axis=1) * (1.0 if area2 > 0 else -1.0)
        return pts, normal / np.linalg.norm(normal, axis=1)[:, None]

    def breached(self, pos_ned_m: np.ndarray) -> np.ndarray:
        """(n,) True where a vehicle is outside the fence."""
        start, normal = self._edges()
        dist = np.einsum("nkj,kj->nk", pos_ned_m[:, None, :2] - start[None], normal)
        return (dist < 0).any(axis=1) | _outside_band(pos_ned_m, self.min_alt_m, self.max_alt_m)

    def apply(self, pos_ned_m: np.ndarray, vel_sp_ned_m_s: np.ndarray) -> np.ndarray:
        """Setpoints (n, 3) that keep every vehicle inside within the horizon."""
        v = np.array(vel_sp_ned_m_s, dtype=float)
        t = self.horizon_s
        start, normal = self._edges()
        dist = np.einsum("nkj,kj->nk", pos_ned_m[:, None, :2] - start[None], normal)  # >= 0 inside
        min_in = np.where(dist < 0, self.return_speed_m_s, -dist / t)  # least inward speed
        for k in range(len(start)):
            v_in = v[:, :2] @ normal[k]
            short = v_in < min_in[:, k]
            v[short, :2] += (min_in[short, k] - v_in[short])[:, None] * normal[k]
        _clamp_altitude(pos_ned_m, v, self.min_alt_m, self.max_alt_m, t, self.return_speed_m_s)
        return v


def fence_from_config(g: GeofenceConfig | None) -> CylinderFence | PolygonFence | None:
    """The mission's geofence (cylinder or convex polygon, with its altitude band), or None."""
    if g is None:
        return None
    if g.polygon_ne_m is not None:
        vertices = cast("tuple[tuple[float, float], ...]", tuple(tuple(p) for p in g.polygon_ne_m))
        return PolygonFence(vertices, g.min_alt_m, g.max_alt_m, g.horizon_s)
    assert g.radius_m is not None
    return CylinderFence(g.center_ne_m, g.radius_m, g.min_alt_m, g.max_alt_m, g.horizon_s)


class SetpointShaper:
    """Law output -> what may be sent (see the module docstring for the order).

    ``simulate`` and the orchestrator both shape through this, once per law sample. State
    between samples: the setpoints applied last (the acceleration limit's reference), the
    braking velocity of the last certificate and each row's shield level (a warm start).
    Counters: ``separation_corrections`` (vehicle-samples the shield changed),
    ``separation_uncertified`` (samples where some pair could not be certified even by
    braking), ``fence_clamps``.

    Acceleration feed-forward: when the shield or an acceleration limit is active
    (``folds_feedforward``), a law's feed-forward is folded into the velocity setpoint
    with the vehicle's lag, ``v_sp + tau a_ff`` (rule S1 of laws.md: what a first-order
    velocity loop does with it), so that the limits and the certificate apply to what is
    flown; the caller then sends no feed-forward.
    """

    def __init__(self, mission: Mission, *, hold_s: float | None = None) -> None:
        """``hold_s``: how long a shaped setpoint is really held before the next one reaches
        the vehicle [s] (``fly`` streams at 1/stream_rate, so it can be longer than the law
        period called here); the shield certifies that hold. Default: the law period."""
        n = len(mission.vehicles)
        self.limits = VelocityLimits.stack([limits_from_config(v.limits) for v in mission.vehicles])
        self.period_s = mission.timing.law_period_s
        shield_hold_s = max(self.period_s, hold_s or 0.0)
        self.max_accel_m_s2 = np.array(
            [
                np.inf if v.limits.max_accel_m_s2 is None else v.limits.max_accel_m_s2
                for v in mission.vehicles
            ],
            dtype=float,
        )
        self._rate_limited = bool(np.isfinite(self.max_accel_m_s2).any())
        cfg = mission.safety
        self.separation = (
            SeparationShield(
                cfg.min_separation_m,
                shield_hold_s,
                np.array([shield_lag_s(v) for v in mission.vehicles]).reshape(n, 3),
                self.max_accel_m_s2,
                self.limits,
                np.array([isinstance(v.model, PointMass3DOFModelConfig) for v in mission.vehicles]),
            )
            if cfg.min_separation_m is not None
            else None
        )
        self.fence = fence_from_config(cfg.geofence)
        #: True when feed-forward is folded into the setpoints (then send none).
        self.folds_feedforward = self.separation is not None or self._rate_limited
        # Lag that turns a feed-forward into a setpoint offset: the first-order model's
        # tau (the models that ignore feed-forward get 0, so folding changes nothing).
        self._ff_lag = np.array(
            [
                v.model.tau_s if isinstance(v.model, FirstOrderModelConfig) else (0.0, 0.0, 0.0)
                for v in mission.vehicles
            ],
            dtype=float,
        ).reshape(n, 3)
        self.separation_corrections = 0
        self.separation_uncertified = 0
        self.fence_clamps = 0
        self._previous: np.ndarray | None = None
        self._c: np.ndarray | None = None
        self._level = np.zeros(n, dtype=int)
        self._rows_key: bytes | None = None
        self._rows_limits = self.limits

    def _limits_of(self, rows: np.ndarray) -> VelocityLimits:
        key = rows.tobytes()
        if key != self._rows_key:
            self._rows_key, self._rows_limits = key, self.limits.subset(rows)
        return self._rows_limits

    def shape(
        self,
        pos_ned_m: np.ndarray,
        command: np.ndarray,
        rows: np.ndarray,
        vel_ned_m_s: np.ndarray | None = None,
        accel_ff_ned_m_s2: np.ndarray | None = None,
    ) -> np.ndarray:
        """Shape the setpoints of ``rows`` (the vehicles we command) in place and return them.

        ``command`` is (n, 3) NED [m/s]; rows outside ``rows`` (an external leader) are
        obstacles only. ``vel_ned_m_s`` (n, 3) is the measured fleet velocity [m/s];
        without it the vehicles are assumed to fly their previous setpoints.
        ``accel_ff_ned_m_s2`` (n, 3) is the law's feed-forward [m/s^2], folded in when
        ``folds_feedforward``.
        """
        n = command.shape[0]
        rows = np.asarray(rows, dtype=int)
        if vel_ned_m_s is not None:
            vel = np.asarray(vel_ned_m_s, dtype=float)
        elif self._previous is not None:
            vel = self._previous
        else:
            vel = np.where(np.isfinite(command), command, 0.0)
        lim = self._limits_of(rows)
        if self._previous is None:  # reference of the first step: the velocity flown now
            previous = self.limits.project(np.where(np.isfinite(vel), vel, 0.0))
        else:
            previous = self._previous
        if accel_ff_ned_m_s2 is not None and self.folds_feedforward:
            ff = np.asarray(accel_ff_ned_m_s2, dtype=float)[rows]
            command[rows] += self._ff_lag[rows] * np.where(np.isfinite(ff), ff, 0.0)
        if self.fence is not None:
            fenced = self.fence.apply(pos_ned_m[rows], command[rows])
            self.fence_clamps += int(np.any(np.abs(fenced - command[rows]) > 1e-12, axis=1).sum())
            command[rows] = fenced
        wanted = lim.project(command[rows])
        if self._rate_limited:  # on the segment from the previous setpoint: stays in Pi
            wanted = limit_rate(previous[rows], wanted, self.max_accel_m_s2[rows] * self.period_s)
        command[rows] = wanted
        if self.separation is not None:
            active = np.zeros(n, dtype=bool)
            active[rows] = True
            if self._c is None:  # the state flown now is certified (or not) braking to this
                self._c = self.separation.braking_velocity(previous, active, vel)
            nominal = np.where(active[:, None], command, 0.0)
            result = self.separation.apply(
                pos_ned_m, vel, nominal, previous, self._c, active, self._level - 1
            )
            self._c = result.c_m_s
            self._level = result.level
            self.separation_uncertified += int(not result.certified)
            changed = active & (result.level > 0)
            if changed.any():
                self.separation_corrections += int(changed.sum())
                # last: nothing leaves Pi (a round-off guard; the shield stays inside)
                command[rows] = lim.project(result.setpoints[rows])
        stored = previous.copy()
        stored[rows] = command[rows]
        self._previous = stored
        return command
