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
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from gcs_formation.models import VelocityLimits
from gcs_formation.models.limits import limit_rate
from gcs_formation.safety.backup import (
    OBSTACLE_HOLD_S,
    SETTLE_TAUS,
    TAU_FLOOR_S,
    BrakingPlan,
    pair_clearance_m,
    tracks_of,
    turn_excess,
)

# Blend factors toward the backup, tried in order after the tangential candidate.
BLENDS = (0.5, 0.25, 0.1, 0.0)
# Start of the fleet-size above which pairs are searched with a k-d tree.
KDTREE_FROM = 64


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
    ) -> BrakingPlan:
        """Plans for all n rows: active rows hold ``sp`` then brake toward ``target``;
        obstacles keep their measured velocity."""
        T = self.period_s
        sh = np.where(active[:, None], sp - target, vel - c)
        vh = np.where(active[:, None], vel - target, vel - c)
        tau = np.where(active[:, None], np.maximum(self.tau_s, TAU_FLOOR_S), TAU_FLOOR_S)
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
                turn_excess(vel, sp) + turn_excess(sp, np.where(active[:, None], target, vel))
            )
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
        path-length bound of :meth:`BrakingPlan.reach_m` with the law's setpoints (every row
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
            to_c = turn_excess(nominal, np.broadcast_to(c, nominal.shape))
            reach = reach + self._turn_gain * (turn_excess(vel, nominal) + to_c)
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
        max_level: int = 1 + len(BLENDS),
    ) -> ShieldResult:
        """Search the candidates (levels) until every pair is certified under braking
        velocity ``c``; ``max_level`` = 0 only checks the law's setpoints."""
        n = pos.shape[0]
        target = np.where(active[:, None], self.limits.project(np.broadcast_to(c, (n, 3))), c)
        backup = self.backup_step(prev, target)
        factor = np.array((1.0, 1.0, *BLENDS))  # per level; level 1 is the slide itself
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
            clearance = pair_clearance_m(tracks_of(plan, self.period_s), i, j)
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
