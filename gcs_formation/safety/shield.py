"""Separation: a braking-backup barrier.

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
transients, fly bit-for-bit as with the shield off, which is why it is on by default
(``safety.min_separation_m`` 2 m). Its cost (bench/shield_cost.py, one core of a 2-core AMD
EPYC, 50 samples): 0.06 ms p50 for 4 vehicles cruising, 0.26 ms p99 for 250 and 1.0 ms for
2,000; converging on one point p99 1.2 ms at 4, 4.5 ms at 250, 7.7 ms at 2,000 (22 ms at 250
over 200 samples, as the fleet piles up). The level search below runs several rounds of
numpy calls per sample, and small fleets pay their fixed cost at every sample that the
path-length fast path cannot clear.

Per sample, the shield tries the law's (limited) setpoint; for each vehicle of a pair that
fails the certificate it tries, in turn, that setpoint with the pair's closing component
removed (so vehicles may slide past each other), then blends of it with the backup's first
step (1/2, 1/4, 1/10), then the backup step itself (a vehicle that had to brake starts the
next sample's search one level lower, which only saves time). c follows the fleet only
while the law's setpoints certify as they are; once the shield has to act it keeps the
previous sample's c, under which the current state was certified, so the backup it
certified is still there. A pair far enough apart that no manoeuvre could bring it within
d_min (a path-length bound, per vehicle: |p_ij| >= d_min + L_i + L_j) is not even
evaluated; the candidates come from one k-d tree query per call (above ``KDTREE_FROM``
vehicles) and are filtered with those per-pair radii. A candidate pair is then cleared
without the grid when a cheaper bound already proves it: a manoeuvre of path length L from
p to its rest point r, so the pair's relative position x runs from a = p_i - p_j to
b = r_i - r_j along a path no longer than L_i + L_j: |x| >= (|a| + |b| - L_i - L_j) / 2
(minus the staircase and turning margins) suffices (vehicles we command whose motion comes
to rest; obstacles and drifting vehicles always take the grid). During the
level search only what a change can affect is recomputed: the plans and reaches of the
rows whose candidate changed, their sampled manoeuvres and the pairs they belong to (the
grid only grows during a search, which keeps it valid); a pair of unchanged rows keeps its
clearance. Against checking every pair on the grid each round the results are the same
(in the bench and property fleets: the same levels, setpoints equal to ~1e-16 m/s, a
vehicle sliding away from several pairs sums them in sorted pair order), except where the
path bound clears a pair the grid's coarser charge would not, or the slowest braking got
quicker during the search (the longer grid is kept): both still certify.

Limits of the guarantee (documented, not hidden): it is exact for the first-order and
perfect models with exact measurements. The 3-DOF point mass (Z1) is treated as a
first-order lag with its largest time constant plus a heuristic turning margin (it reaches
a new velocity by turning, see ``SeparationShield.turning``): tested, not proven. Vehicles
we do not command (an external leader, a lost vehicle) are obstacles predicted at constant
velocity over the braking horizon; nothing can be promised against one that steers into
us. A pair already closer than d_min (an unsafe initial state, or model error) may not get
closer than 90 % of its current distance. Symmetric head-on pairs can stop nose to nose
(safe, but the formation waits): the shield guarantees separation, not progress. The
orchestrator (``fly``) sends a law's acceleration feed-forward beside the setpoint and a
position target with it; the certificate counts them as flown (``v + tau a``, and the
position loop's largest correction over the hold, ``loop_m``), and a vehicle whose setpoint
the shield changes gets its certified velocity alone. ``fly`` certifies only the law sample
each stream tick sends (several DES samples run per tick), from the setpoint flown before
it. On the wire the certificate is on reported states up to a telemetry period old,
extrapolated at constant velocity: it charges each vehicle what it may have flown
meanwhile (``state_m``, :meth:`SeparationShield.report_age_m`: |s - v| times the age, plus
the position loop's share), at every level. Behind a diamond's leader turning 90 degrees
on the stub that took the closest pair from 1.17-2.55 m (12 flights, 1.17 m once with 14
samples it could not certify) to 2.02-2.38 m (15 flights at 2-8x). Not charged: the
setpoint's own way to the vehicle (link latency, beyond the hold).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import TYPE_CHECKING

import numpy as np

from gcs_formation.models import VelocityLimits
from gcs_formation.models.limits import limit_rate
from gcs_formation.safety.backup import (
    _GRID_BRAKE,
    _GRID_HOLD,
    OBSTACLE_HOLD_S,
    SETTLE_TAUS,
    TAU_FLOOR_S,
    BrakingPlan,
    Tracks,
    interval_speed_m_s,
    norm3,
    pair_clearance_m,
    plan_states,
    rest_position,
    turn_excess,
)

# Blend factors toward the backup, tried in order after the tangential candidate.
BLENDS = (0.5, 0.25, 0.1, 0.0)
# Start of the fleet-size above which pairs are searched with a k-d tree.
KDTREE_FROM = 64
# Pairs checked first (the closest) when only the law's setpoints are being checked.
_FIRST_CHUNK = 32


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
            space (:func:`turn_excess`). A heuristic margin, not a proof. None: none.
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
            "_triu": np.triu_indices(n, k=1) if n <= KDTREE_FROM else None,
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
        loop_m: np.ndarray | None = None,
        rows: np.ndarray | None = None,
    ) -> BrakingPlan:
        """Plans for all n rows (or only ``rows``, row by row the same values): active
        rows hold ``sp`` then brake toward ``target``; obstacles keep their measured
        velocity. ``loop_m`` (n,) [m]: extra path a row may stray from its plan (see
        :meth:`apply`'s ``loop_m`` and ``state_m``), charged as margin."""
        T = self.period_s
        tau_s, a_max, a_finite, turn_gain = self.tau_s, self._accel, self._accel_finite, self._turn_gain
        if rows is not None:
            pos, vel, sp, target, active = pos[rows], vel[rows], sp[rows], target[rows], active[rows]
            loop_m = None if loop_m is None else loop_m[rows]
            tau_s, a_max, a_finite, turn_gain = tau_s[rows], a_max[rows], a_finite[rows], turn_gain[rows]
        sh = np.where(active[:, None], sp - target, vel - c)
        vh = np.where(active[:, None], vel - target, vel - c)
        tau = np.where(active[:, None], np.maximum(tau_s, TAU_FLOOR_S), TAU_FLOOR_S)
        speed = np.linalg.norm(sh, axis=1)
        ramping = a_finite & (a_max * T < speed)
        ramp = np.where(ramping, speed / np.where(ramping, a_max, 1.0), 0.0)
        # The real braking is a staircase (steps of a_max T at each sample from T on); the
        # continuous ramp from T/2 matches it in the mean, within a_max T^2 / 4 in position.
        t0 = np.where(ramping, 0.5 * T, T)
        margin = np.where(ramping, 0.25 * a_max * T * T, 0.0)
        if turn_gain.any():
            margin = margin + turn_gain * (
                turn_excess(vel, sp) + turn_excess(sp, np.where(active[:, None], target, vel))
            )
        if loop_m is not None:
            margin = margin + loop_m
        drift = np.where(active[:, None], target - c, 0.0)
        moving_obstacle = ~active & (np.linalg.norm(vh, axis=1) > 1e-12)
        endless = moving_obstacle | (np.abs(drift).max(axis=1) > 1e-12)
        settle = np.where(active, t0 + ramp + SETTLE_TAUS * tau.max(axis=1), 0.0)
        return BrakingPlan(
            p=np.asarray(pos, dtype=float),
            vh=vh,
            sh=sh,
            tau=tau,
            t0=np.where(active, t0, OBSTACLE_HOLD_S),
            ramp=np.where(active, ramp, 0.0),
            margin=np.where(active, margin, 0.0),
            drift=drift,
            settle=settle,
            endless=endless,
        )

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
        loop_m: np.ndarray | None = None,
        state_m: np.ndarray | None = None,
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

        ``loop_m`` (n,) [m]: how far a row kept at its law setpoint (level 0) may stray
        from that setpoint's motion during the hold, charged as a margin: an autopilot's
        position loop on a target sent with it adds a velocity of at most delta, which
        moves q = p + tau v by at most delta T, and p, a lagged q, no further (the caller
        sends a row the shield changes velocity only, so it is not charged there, nor on
        the braking, which is velocity only too).

        ``state_m`` (n,) [m]: how far an active row's true future path may lie from the one
        predicted from the state given, whatever it is sent (:meth:`report_age_m`: reports
        extrapolated over their age); charged at every level.
        """
        active = np.asarray(active, dtype=bool)
        c_new = self.braking_velocity(nominal_ned_m_s, active, vel_ned_m_s)
        known = np.isfinite(pos_ned_m).all(axis=1) & np.isfinite(vel_ned_m_s).all(axis=1)
        # One pair search per call (positions do not change while the shield searches).
        cand = _Candidates(np.where(known[:, None], pos_ned_m, 0.0), self._triu)
        if known.all() and self._clear(
            pos_ned_m, vel_ned_m_s, nominal_ned_m_s, c_new, active, cand, _sum_of(loop_m, state_m)
        ):
            return ShieldResult(nominal_ned_m_s, np.zeros(active.size, dtype=int), c_new, True)
        args = (pos_ned_m, vel_ned_m_s, nominal_ned_m_s, previous_ned_m_s)
        if c_previous_m_s is None:
            return self._certify(*args, c_new, active, start_level, cand=cand, loop_m=loop_m, state_m=state_m)
        # c follows the fleet only while the law's setpoints certify as they are; once the
        # shield has to act, it keeps the c under which the current state was certified,
        # whose backup is still available (recursive feasibility).
        as_is = self._certify(
            *args, c_new, active, None, max_level=0, cand=cand, loop_m=loop_m, state_m=state_m
        )
        if as_is.certified:
            return as_is
        return self._certify(
            *args, c_previous_m_s, active, start_level, cand=cand, loop_m=loop_m, state_m=state_m
        )

    @staticmethod
    def report_age_m(vel_ned_m_s: np.ndarray, flown_ned_m_s: np.ndarray, age_s: np.ndarray) -> np.ndarray:
        """How far each row's future path may lie from the one predicted from a report
        extrapolated at constant velocity over its age (n,) [m] (:meth:`apply`'s ``state_m``).

        In the first-order model q = p + tau v moves at the setpoint s, whatever tau, so
        over the age the true q leaves the extrapolated one by (s - v) age; afterwards the
        two paths differ by that minus a velocity error's decaying share, never more. Per
        axis: |s - v| age. ``vel_ned_m_s`` (n, 3) reported [m/s], ``flown_ned_m_s`` (n, 3)
        the setpoint flown meanwhile [m/s], ``age_s`` (n,) [s]. Rows with no finite value
        are charged 0 (they take no part)."""
        per_axis = np.abs(flown_ned_m_s - vel_ned_m_s) * np.asarray(age_s, dtype=float)[:, None]
        charge = np.sqrt(np.einsum("ij,ij->i", per_axis, per_axis))
        return np.where(np.isfinite(charge), charge, 0.0)

    def _clear(
        self,
        pos: np.ndarray,
        vel: np.ndarray,
        nominal: np.ndarray,
        c: np.ndarray,
        active: np.ndarray,
        cand: _Candidates,
        loop_m: np.ndarray | None = None,
    ) -> bool:
        """Fast path: True if no pair can come within d_min whatever the manoeuvre, by the
        path-length bound of :meth:`BrakingPlan.reach_m` with the law's setpoints (every row
        commanded and one Pi for all; otherwise False and the full certificate runs).
        Pairs from ``cand`` (all pairs, or the k-d tree's within d_min + twice the largest
        reach, then the per-pair test)."""
        if not self._uniform or not active.all():
            return False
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
            to_c = turn_excess(nominal, np.broadcast_to(c, nominal.shape))
            reach = reach + self._turn_gain * (turn_excess(vel, nominal) + to_c)
        if loop_m is not None:
            reach = reach + loop_m
        if not np.isfinite(reach).all():
            return False  # NaN or unbounded: the full certificate decides
        return cand.close(self.min_separation_m, reach).size == 0

    def _certify(
        self,
        pos: np.ndarray,
        vel: np.ndarray,
        nominal: np.ndarray,
        prev: np.ndarray,
        c: np.ndarray,
        active: np.ndarray,
        start_level: np.ndarray | None,
        max_level: int = 1 + len(BLENDS),
        cand: _Candidates | None = None,
        loop_m: np.ndarray | None = None,
        state_m: np.ndarray | None = None,
    ) -> ShieldResult:
        """Search the candidates (levels) until every pair is certified under braking
        velocity ``c``; ``max_level`` = 0 only checks the law's setpoints.

        Same search as checking every pair on every iteration, at a fraction of the cost:
        the pair candidates come from one spatial query per call (positions do not change
        during the search; per-pair radii filter them each iteration), each vehicle's
        manoeuvre is sampled only when it is in a pair to check and its plan or the time
        grid changed, and a pair's clearance is kept until one of its two rows changes."""
        n = pos.shape[0]
        if self._uniform and n:  # one Pi for all: project once (the same value on each row)
            inside = np.broadcast_to(self._first_limits.project(np.asarray(c, dtype=float)[None, :]), (n, 3))
        else:
            inside = self.limits.project(np.broadcast_to(c, (n, 3)))
        target = np.where(active[:, None], inside, c)
        backup = self.backup_step(prev, target)
        factor = np.array((1.0, 1.0, *BLENDS))  # per level; level 1 is the slide itself
        # Rows without a usable measurement (never heard) take no part.
        known = np.isfinite(pos).all(axis=1) & np.isfinite(vel).all(axis=1)
        pos = np.where(known[:, None], pos, 0.0)
        vel = np.where(known[:, None], vel, 0.0)
        if cand is None:
            cand = _Candidates(pos, self._triu)
        sp = np.where(active[:, None], nominal, 0.0)
        slide = nominal.copy()  # level-1 candidate: closing components removed
        level = np.zeros(n, dtype=int)
        # loop_m is charged while a row keeps level 0 (changed rows are sent velocity
        # only), state_m at every level: ``extra_m`` is what a row is charged now.
        state = np.zeros(n) if state_m is None else np.asarray(state_m, dtype=float)
        extra_m = _sum_of(loop_m, state_m)
        if extra_m is not None and loop_m is not None and start_level is not None:
            warm_rows = np.where(active, np.clip(start_level, 0, max_level), 0) > 0
            extra_m[warm_rows] = state[warm_rows]
        plan = self._plan(pos, vel, sp, c, target, active, extra_m)
        settle = float(plan.settle.max(initial=0.0))
        reach = plan.reach_m(settle)
        if start_level is not None:
            level = np.where(active, np.clip(start_level, 0, max_level), 0)
            warm = np.flatnonzero(level > 0)
            if warm.size:
                # Slide away from every pair that could come close with the law's setpoints.
                sel = cand.close(self.min_separation_m, reach)
                i, j = cand.i[sel], cand.j[sel]
                slide[warm] = self._slide(pos, nominal, prev, i, j, warm, active)
                sp[warm] = backup[warm] + factor[level[warm]][:, None] * (slide[warm] - backup[warm])
                settle, reach = self._replan(
                    plan, settle, reach, (pos, vel, sp, c, target, active, extra_m), warm
                )
        certified = True
        version = -1
        cache = _TrackCache(n)
        for _ in range(max_level * n + 1):
            sel = cand.close(self.min_separation_m, reach)
            if cand.version != version:  # new candidate list: per-pair state restarts
                version = cand.version
                usable = (active[cand.i] | active[cand.j]) & known[cand.i] & known[cand.j]
                clearance = np.full(cand.i.size, -np.inf)
                checked = np.zeros(cand.i.size, dtype=bool)  # clearance[p] is current
            sel = sel[usable[sel]]
            if sel.size == 0:
                break
            if cache.regrid(settle, self.period_s):
                checked[:] = False
            todo = sel[~checked[sel]]
            if max_level == 0 and todo.size > _FIRST_CHUNK:
                # Only "do the law's setpoints certify?" is asked, and a failed answer is
                # thrown away: check the closest pairs first and stop at the first failure.
                todo = todo[np.argsort(cand.gap2[todo], kind="stable")]
                first = todo[:_FIRST_CHUNK]
                self._check(plan, reach, active, cand, cache, first, clearance, checked)
                if (clearance[first] < cand.need(self.min_separation_m)[first]).any():
                    certified = False
                    break
                todo = todo[_FIRST_CHUNK:]
            if todo.size:
                self._check(plan, reach, active, cand, cache, todo, clearance, checked)
            # A pair already inside d_min (unsafe start, model error) may only open up, or
            # close to no less than 90 % of its distance.
            bad = sel[clearance[sel] < cand.need(self.min_separation_m)[sel]]
            if bad.size == 0:
                break
            bi, bj = cand.i[bad], cand.j[bad]
            members = np.unique(np.concatenate([bi[active[bi]], bj[active[bj]]]))
            k = members[level[members] < max_level]
            if k.size == 0:
                certified = False  # every vehicle of a failing pair already brakes
                break
            starting = k[level[k] == 0]
            if starting.size:
                slide[starting] = self._slide(pos, nominal, prev, bi, bj, starting, active)
            level[k] += 1
            if extra_m is not None and loop_m is not None:
                extra_m[k] = state[k]
            sp[k] = backup[k] + factor[level[k]][:, None] * (slide[k] - backup[k])
            settle, reach = self._replan(plan, settle, reach, (pos, vel, sp, c, target, active, extra_m), k)
            cache.invalidate(k)
            changed = np.zeros(n, dtype=bool)
            changed[k] = True
            checked &= ~(changed[cand.i] | changed[cand.j])
        out = np.where(active[:, None], sp, nominal)
        return ShieldResult(out, level, np.asarray(c, dtype=float), certified)

    def _check(
        self,
        plan: BrakingPlan,
        reach: np.ndarray,
        active: np.ndarray,
        cand: _Candidates,
        cache: _TrackCache,
        todo: np.ndarray,
        clearance: np.ndarray,
        checked: np.ndarray,
    ) -> None:
        """Clearances of the candidates ``todo`` into ``clearance`` (marked ``checked``)."""
        ti, tj = cand.i[todo], cand.j[todo]
        # Cheap bound first: the relative motion x(t) runs from a = p_i - p_j to
        # b = r_i - r_j (rest points) along a path no longer than L = L_i + L_j,
        # so |x - a| + |x - b| <= L and |x| >= (|a| + |b| - L) / 2; then margins.
        ball = active & ~plan.endless
        ends = np.concatenate([ti, tj])
        rest = rest_position(_rows_of(plan, ends))
        b = rest[: ti.size] - rest[ti.size :]
        path = reach[ends] + plan.margin[ends]  # (L' + m) + m: path L' plus 2 margins
        lower = 0.5 * (
            np.sqrt(cand.gap2[todo])
            + np.sqrt(np.einsum("ij,ij->i", b, b))
            - path[: ti.size]
            - path[ti.size :]
        )
        easy = ball[ti] & ball[tj] & (lower >= cand.need(self.min_separation_m)[todo])
        clearance[todo[easy]] = lower[easy]
        checked[todo] = True
        hard = ~easy
        if hard.any():
            todo, ti, tj = todo[hard], ti[hard], tj[hard]
            cache.fill(plan, np.concatenate([ti, tj]))
            clearance[todo] = pair_clearance_m(cache.tracks, ti, tj)

    def _replan(
        self,
        plan: BrakingPlan,
        settle: float,
        reach: np.ndarray,
        state: tuple[
            np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray | None
        ],
        rows: np.ndarray,
    ) -> tuple[float, np.ndarray]:
        """Only ``rows`` changed their setpoint: update their plans in place (the same
        values as planning every row again) and the reaches (all of them only if the
        horizon moved); returns the new horizon and reaches."""
        sub = self._plan(*state, rows=rows)
        for f in fields(BrakingPlan):
            getattr(plan, f.name)[rows] = getattr(sub, f.name)
        new_settle = float(plan.settle.max(initial=0.0))
        if new_settle != settle:
            return new_settle, plan.reach_m(new_settle)
        reach[rows] = sub.reach_m(settle)
        return settle, reach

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


class _Candidates:
    """Pairs (i < j, sorted) that may need the certificate during one shield call: one
    spatial query (k-d tree above ``KDTREE_FROM`` rows, all pairs below) within 1.25 times
    d_min + twice the largest reach, repeated only if a later candidate needs more;
    :meth:`close` filters them with per-pair radii (a superset, so nothing is dropped).
    Positions are fixed during a call, so distances are computed once."""

    def __init__(self, pos: np.ndarray, triu: tuple[np.ndarray, np.ndarray] | None) -> None:
        self.pos = pos
        self.version = -1  # bumped whenever the candidate list changes
        self.radius = np.inf if triu is not None else -1.0
        self._tree: object | None = None
        self._need: np.ndarray | None = None
        if triu is not None:
            self._set(*triu)
        else:
            self._set(np.zeros(0, dtype=np.intp), np.zeros(0, dtype=np.intp))

    def _set(self, i: np.ndarray, j: np.ndarray) -> None:
        self.version += 1
        self.i, self.j = i, j
        gap = self.pos[i] - self.pos[j]
        self.gap2 = np.einsum("ij,ij->i", gap, gap)
        self._gap = gap
        self._need = None

    def _query(self, radius: float) -> None:
        from scipy.spatial import cKDTree

        if self._tree is None:
            self._tree = cKDTree(self.pos, balanced_tree=False, compact_nodes=False)  # quicker to build
        tree = self._tree
        assert isinstance(tree, cKDTree)
        pairs = tree.query_pairs(radius, output_type="ndarray")
        if pairs.size:
            n = self.pos.shape[0]
            key = np.sort(pairs[:, 0].astype(np.int64) * n + pairs[:, 1])
            self._set(key // n, key % n)
        else:
            self._set(np.zeros(0, dtype=np.intp), np.zeros(0, dtype=np.intp))
        self.radius = radius

    def close(self, d_min: float, reach: np.ndarray) -> np.ndarray:
        """Indices of the candidates with |p_ij| < d + r_i + r_j (the same test and order
        as over all pairs)."""
        needed = d_min + 2.0 * float(reach.max(initial=0.0))
        if not np.isfinite(needed):  # inf or NaN somewhere: all pairs, the test decides
            if np.isfinite(self.radius):
                self._set(*np.triu_indices(self.pos.shape[0], k=1))
                self.radius = np.inf
        elif needed > self.radius:
            self._query(needed * 1.25)
        return np.flatnonzero(self.gap2 < (d_min + reach[self.i] + reach[self.j]) ** 2)

    def need(self, d_min: float) -> np.ndarray:
        """(P,) the clearance each candidate must keep: d_min, or 90 % of its distance for
        a pair already inside d_min."""
        if self._need is None:
            now = np.linalg.norm(self._gap, axis=1)
            self._need = np.where(now >= d_min, d_min, 0.9 * now)
        return self._need


class _TrackCache:
    """Manoeuvres sampled on the certificate's grid (as :func:`tracks_of`), row by row on
    demand; rows are refilled when their plan changes (:meth:`invalidate`) or the grid
    does (:meth:`regrid`)."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.horizon: float | None = None
        self.valid = np.zeros(n, dtype=bool)
        self.t = np.zeros(0)
        self.tracks: Tracks = Tracks(
            self.t,
            np.zeros((3, n, 0)),
            np.zeros((n, 0)),
            np.zeros((n, 3)),
            np.zeros(n),
            np.zeros(n),
            np.zeros(n, bool),
        )

    def regrid(self, settle: float, period_s: float) -> bool:
        """Grid for the manoeuvres' end ``settle``: the first one as :func:`tracks_of`'s; it
        only grows during a search (a longer grid is as valid: it still ends after every
        ramp), so rows are not resampled each time the slowest braking gets quicker."""
        horizon = max(settle - period_s, period_s)
        if self.horizon is not None and horizon <= self.horizon:
            return False
        self.horizon = horizon
        u = (np.arange(1, _GRID_BRAKE + 1) / _GRID_BRAKE) ** 2
        self.t = np.concatenate([np.linspace(0.0, period_s, _GRID_HOLD), period_s + horizon * u])
        g, n = self.t.size, self.n
        self.tracks = Tracks(  # rows are filled before use (``valid``)
            self.t,
            np.empty((3, n, g)),
            np.empty((n, g)),
            np.empty((n, 3)),
            np.empty(n),
            np.empty(n),
            np.zeros(n, dtype=bool),
        )
        self.valid[:] = False
        return True

    def invalidate(self, rows: np.ndarray) -> None:
        self.valid[rows] = False

    def fill(self, plan: BrakingPlan, rows: np.ndarray) -> None:
        want = np.zeros(self.n, dtype=bool)
        want[rows] = True
        rows = np.flatnonzero(want & ~self.valid)
        if rows.size == 0:
            return
        sub = _rows_of(plan, rows)
        pos, vel, sp = plan_states(sub, self.t)
        tr = self.tracks
        tr.pos[:, rows] = np.moveaxis(pos, -1, 0)
        tr.speed[rows] = interval_speed_m_s(vel, sp)
        tr.rest[rows] = rest_position(sub)
        tr.tail[rows] = sub.tau.max(axis=1) * norm3(vel[:, -1])
        tr.margin[rows] = sub.margin
        tr.endless[rows] = sub.endless
        self.valid[rows] = True


def _sum_of(*margins_m: np.ndarray | None) -> np.ndarray | None:
    """The sum of the margins given (n,) [m], a new array; None if none is."""
    given = [np.asarray(m, dtype=float) for m in margins_m if m is not None]
    if not given:
        return None
    total = given[0].copy()
    for m in given[1:]:
        total += m
    return total


def _rows_of(plan: BrakingPlan, rows: np.ndarray) -> BrakingPlan:
    """The plans of ``rows`` (copies)."""
    return BrakingPlan(**{f.name: getattr(plan, f.name)[rows] for f in fields(BrakingPlan)})
