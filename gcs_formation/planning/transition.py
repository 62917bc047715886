"""Formation transitions: CAPT assignment and synchronised straight-line trajectories.

Anchor: Turpin, Michael, Kumar, "CAPT: Concurrent assignment and planning of trajectories
for multiple robots", IJRR 33(1), 2014. With the assignment minimising the sum of squared
distances and every vehicle flying its straight line on one common time profile,
``x_i(t) = (1 - beta(t)) s_i + beta(t) g_phi(i)``, no two vehicles come closer than
``Delta / sqrt(2)``, Delta being the smallest start-start or goal-goal distance. So with
``d_min`` the required minimum centre distance the plan is collision-free whenever all
starts and all goals are pairwise more than ``sqrt(2) d_min`` apart (the *CAPT condition*).

Frames and units: every position is an **offset from the leader** in NED [m] (the
formation's moving frame; the leader's own motion is added by the caller), velocities are
rates of those offsets [m/s], times [s] from the start of the transition. Rows follow the
start array: row i flies from ``start_ned_m[i]`` to ``goal_ned_m[goal_of_start[i]]``.

Every plan is checked exactly (see :func:`_pair_min_distance`), whether or not the CAPT
condition holds. If the synchronised plan is not separated, the *altitude-layer* fallback
(:func:`_layers`) flies three synchronised segments: vertical to a layer, level transit,
vertical to the goal; the same along North, then East ("lanes") if altitude cannot work.
Pure numpy/scipy, no I/O, no clock.
"""

from __future__ import annotations

import heapq
import itertools
import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial.distance import cdist, pdist

# Layers are spaced this factor above the required separation (margin for round-off).
_LAYER_SPACING_FACTOR = 1.1
_EPS = 1e-12
# Fallbacks tried in order: (name, axis of the layers); altitude first, then lanes.
_FALLBACKS = (("altitude_layers", 2), ("north_lanes", 0), ("east_lanes", 1))


def assign_slots(start_ned_m: np.ndarray, goal_ned_m: np.ndarray) -> np.ndarray:
    """``goal_of_start`` (n,) int: the permutation minimising ``sum_i |g_phi(i) - s_i|^2`` [m^2]."""
    s, g = _check_shapes(start_ned_m, goal_ned_m)
    rows, cols = linear_sum_assignment(cdist(s, g, "sqeuclidean"))
    goal_of_start = np.empty(len(s), dtype=np.intp)
    goal_of_start[rows] = cols
    return goal_of_start


def min_time_s(distance_m: float, max_speed_m_s: float, max_accel_m_s2: float) -> float:
    """Rest-to-rest minimum time [s] over ``distance_m`` under a speed and acceleration limit.

    Trapezoid ``D / v + v / a`` when ``D > v^2 / a`` (the cruise speed is reached), else the
    triangle ``2 sqrt(D / a)``.
    """
    if max_speed_m_s <= 0.0 or max_accel_m_s2 <= 0.0:
        raise ValueError("max_speed_m_s and max_accel_m_s2 must be positive")
    if distance_m <= 0.0:
        return 0.0
    if distance_m > max_speed_m_s**2 / max_accel_m_s2:
        return distance_m / max_speed_m_s + max_speed_m_s / max_accel_m_s2
    return 2.0 * math.sqrt(distance_m / max_accel_m_s2)


@dataclass(frozen=True)
class BetaProfile:
    """The common time profile beta(t) in [0, 1]: a trapezoidal (or triangular) rate profile.

    ``rate_max_per_s`` and ``accel_max_per_s2`` bound beta' [1/s] and beta'' [1/s^2]; a
    vehicle with path length D_i then flies at ``D_i beta'`` [m/s] and ``D_i beta''``
    [m/s^2]. Built by :meth:`for_paths`, whose binding vehicle is the one with the smallest
    ``v_i / D_i`` (for a common limit: the longest path), duration ``min_time_s(D, v, a)``.
    """

    rate_max_per_s: float
    accel_max_per_s2: float
    duration_s: float
    accel_time_s: float  # length of the acceleration (and of the deceleration) phase [s]
    peak_rate_per_s: float

    @staticmethod
    def for_paths(
        path_m: np.ndarray, max_speed_m_s: float | np.ndarray, max_accel_m_s2: float | np.ndarray
    ) -> BetaProfile:
        """The fastest profile keeping every ``|x_i'| = D_i beta' <= v_i`` and ``D_i beta'' <= a_i``.

        ``path_m`` (n,) straight-line lengths [m]; the limits are scalars or (n,) per vehicle.
        """
        v = np.broadcast_to(np.asarray(max_speed_m_s, dtype=float), path_m.shape)
        a = np.broadcast_to(np.asarray(max_accel_m_s2, dtype=float), path_m.shape)
        if np.any(v <= 0.0) or np.any(a <= 0.0):
            raise ValueError("max_speed_m_s and max_accel_m_s2 must be positive")
        moving = path_m > _EPS
        if not np.any(moving):
            return BetaProfile(math.inf, math.inf, 0.0, 0.0, 0.0)
        rate = float(np.min(v[moving] / path_m[moving]))
        accel = float(np.min(a[moving] / path_m[moving]))
        t_acc = min(rate / accel, math.sqrt(1.0 / accel))  # triangle when the cruise is not reached
        peak = accel * t_acc
        duration = 2.0 * t_acc + max(0.0, 1.0 - accel * t_acc**2) / peak
        return BetaProfile(rate, accel, duration, t_acc, peak)

    def accel_at(self, t_s: float) -> float:
        """beta'' [1/s^2] at ``t_s`` [s] from the segment's start (0 outside [0, T])."""
        T, ta, a = self.duration_s, self.accel_time_s, self.accel_max_per_s2
        if t_s <= 0.0 or t_s >= T:
            return 0.0
        if t_s < ta:
            return a
        return 0.0 if t_s <= T - ta else -a

    def at(self, t_s: float) -> tuple[float, float]:
        """(beta, beta' [1/s]) at ``t_s`` [s] from the segment's start; clamped outside [0, T]."""
        T, ta, a, vp = self.duration_s, self.accel_time_s, self.accel_max_per_s2, self.peak_rate_per_s
        if t_s >= T:
            return 1.0, 0.0
        if t_s <= 0.0:
            return 0.0, 0.0
        if t_s < ta:
            return 0.5 * a * t_s**2, a * t_s
        if t_s <= T - ta:
            return 0.5 * a * ta**2 + vp * (t_s - ta), vp
        left = T - t_s
        return 1.0 - 0.5 * a * left**2, a * left


@dataclass(frozen=True, eq=False)
class TransitionPlan:
    """A planned transition: segments of synchronised straight lines between waypoints.

    ``waypoints_ned_m`` (k + 1, n, 3) leader-frame offsets [m], segment m flown from
    waypoint m to m + 1 on ``profiles[m]``. ``min_separation_m`` is the exact smallest
    pairwise distance over the whole transition (``inf`` below two vehicles), ``closest_pair``
    the rows reaching it; ``separated`` says ``min_separation_m >= required_separation_m``.
    ``fallback`` is None for the plain CAPT plan, else the fallback's name.
    """

    goal_of_start: np.ndarray
    duration_s: float
    min_separation_m: float
    closest_pair: tuple[int, int] | None
    required_separation_m: float
    capt_condition_holds: bool
    separated: bool
    fallback: str | None
    waypoints_ned_m: np.ndarray
    profiles: tuple[BetaProfile, ...] = field(repr=False)

    def _segment(self, t_s: float) -> tuple[int, float]:
        start = 0.0
        for m, prof in enumerate(self.profiles):
            if t_s < start + prof.duration_s:
                return m, t_s - start
            start += prof.duration_s
        return len(self.profiles) - 1, math.inf

    def offsets_at(self, t_s: float) -> np.ndarray:
        """(n, 3) offsets from the leader, NED [m], at ``t_s`` [s] (start before 0, goal after T)."""
        m, tau = self._segment(t_s)
        beta, _ = self.profiles[m].at(tau)
        p0, p1 = self.waypoints_ned_m[m], self.waypoints_ned_m[m + 1]
        return p0 + beta * (p1 - p0)

    def velocities_at(self, t_s: float) -> np.ndarray:
        """(n, 3) rates of the offsets, NED [m/s], at ``t_s`` [s]: the feed-forward to add."""
        m, tau = self._segment(t_s)
        _, rate = self.profiles[m].at(tau)
        return rate * (self.waypoints_ned_m[m + 1] - self.waypoints_ned_m[m])

    def accelerations_at(self, t_s: float) -> np.ndarray:
        """(n, 3) accelerations of the offsets, NED [m/s^2], at ``t_s`` [s] (a feed-forward)."""
        m, tau = self._segment(t_s)
        return self.profiles[m].accel_at(tau) * (self.waypoints_ned_m[m + 1] - self.waypoints_ned_m[m])


def capt_min_time_s(
    start_ned_m: np.ndarray,
    goal_ned_m: np.ndarray,
    max_speed_m_s: float | np.ndarray,
    max_accel_m_s2: float | np.ndarray,
) -> float:
    """Duration [s] of the plain CAPT transition (optimal assignment, one synchronised segment)."""
    s, g = _check_shapes(start_ned_m, goal_ned_m)
    path = np.linalg.norm(g[assign_slots(s, g)] - s, axis=1)
    return BetaProfile.for_paths(path, max_speed_m_s, max_accel_m_s2).duration_s


def plan_transition(
    start_ned_m: np.ndarray,
    goal_ned_m: np.ndarray,
    min_separation_m: float,
    max_speed_m_s: float | np.ndarray,
    max_accel_m_s2: float | np.ndarray,
) -> TransitionPlan:
    """Plan the transition from ``start_ned_m`` (n, 3) to the slots ``goal_ned_m`` (n, 3).

    Offsets from the leader, NED [m]; ``min_separation_m`` the required centre distance [m];
    speed [m/s] and acceleration [m/s^2] limits scalar or (n,) per start row. Returns the
    CAPT plan when it is separated (exact check), else the first layer fallback that is
    (``fallback``: "altitude_layers", "north_lanes" or "east_lanes"). Raises ValueError when
    the starts or goals themselves are closer than ``min_separation_m``, or when no plan tried
    is separated (naming the closest pair).
    """
    s, g = _check_shapes(start_ned_m, goal_ned_m)
    if min_separation_m < 0.0:
        raise ValueError("min_separation_m must be >= 0")
    spacing = []
    i, j = np.triu_indices(len(s), k=1)
    for name, pts in (("starts", s), ("goals", g)):
        d = pdist(pts)
        k = int(np.argmin(d)) if d.size else -1
        spacing.append(float(d[k]) if d.size else math.inf)
        if spacing[-1] < min_separation_m:
            raise ValueError(
                f"{name} {i[k]} and {j[k]} are {d[k]:.3f} m apart, closer than "
                f"min_separation_m {min_separation_m} m: no transition can be separated"
            )
    goal_of_start = assign_slots(s, g)
    g_phi = g[goal_of_start]
    capt = min(spacing) > math.sqrt(2.0) * min_separation_m
    common = (goal_of_start, min_separation_m, capt, max_speed_m_s, max_accel_m_s2)
    plain = _build(np.stack([s, g_phi]), None, *common)
    if plain.separated:
        return plain
    notes = []
    for name, axis in _FALLBACKS:
        layers = _layers(s, g_phi, min_separation_m, axis)
        if layers is None:
            notes.append(f"{name}: contradictory layer orders")
            continue
        fallback = _build(layers, name, *common)
        if fallback.separated:
            return fallback
        notes.append(f"{name}: {fallback.min_separation_m:.3f} m")
    ci, cj = plain.closest_pair or (0, 0)
    raise ValueError(
        f"no separated transition: on the synchronised CAPT plan start rows {ci} and {cj} come "
        f"within {plain.min_separation_m:.3f} m (< {min_separation_m} m); fallbacks: {'; '.join(notes)}"
    )


def _build(
    waypoints: np.ndarray,
    fallback: str | None,
    goal_of_start: np.ndarray,
    required_m: float,
    capt: bool,
    max_speed_m_s: float | np.ndarray,
    max_accel_m_s2: float | np.ndarray,
) -> TransitionPlan:
    """A plan over ``waypoints`` (k + 1, n, 3), every segment checked exactly."""
    profiles = []
    best, pair = math.inf, None
    for p0, p1 in itertools.pairwise(waypoints):
        path = np.linalg.norm(p1 - p0, axis=1)
        profiles.append(BetaProfile.for_paths(path, max_speed_m_s, max_accel_m_s2))
        d, i, j = _pair_min_distance(p0, p1)
        if d.size and d.min() < best:
            k = int(np.argmin(d))
            best, pair = float(d[k]), (int(i[k]), int(j[k]))
    waypoints = waypoints.copy()
    waypoints.setflags(write=False)
    gos = goal_of_start.copy()
    gos.setflags(write=False)
    return TransitionPlan(
        goal_of_start=gos,
        duration_s=float(sum(p.duration_s for p in profiles)),
        min_separation_m=best,
        closest_pair=pair,
        required_separation_m=required_m,
        capt_condition_holds=capt,
        separated=best >= required_m,
        fallback=fallback,
        waypoints_ned_m=waypoints,
        profiles=tuple(profiles),
    )


def _pair_min_distance(p0: np.ndarray, p1: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact minimum distance [m] of every pair i < j flying p0 -> p1 on one common beta.

    The pair's separation is ``a + beta b`` with ``a = p0_i - p0_j`` and
    ``b = (p1_i - p1_j) - a``; ``|a + beta b|`` is smallest at ``beta* = clip(-a.b / b.b, 0, 1)``
    whatever the (monotone) profile. The dot products come from Gram matrices of the
    (centred) positions and the displacements: O(n^2) with matrix products, exact up to
    round-off (~1e-12 m at 100 m offsets). Returns (distances, i, j) in ``pdist`` order.
    """
    i, j = np.triu_indices(len(p0), k=1)
    pos = p0 - p0.mean(axis=0)
    disp = p1 - p0
    g_pp, g_dd, g_pd = pos @ pos.T, disp @ disp.T, pos @ disp.T
    n_pp, n_dd, n_pd = np.diag(g_pp), np.diag(g_dd), np.diag(g_pd)
    aa = n_pp[:, None] + n_pp[None, :] - 2.0 * g_pp  # (n, n), symmetric
    bb = n_dd[:, None] + n_dd[None, :] - 2.0 * g_dd
    ab = n_pd[:, None] + n_pd[None, :] - g_pd - g_pd.T
    beta = np.zeros_like(bb)
    np.divide(-ab, bb, out=beta, where=bb > _EPS)
    np.clip(beta, 0.0, 1.0, out=beta)
    d2 = (aa + beta * (2.0 * ab + beta * bb))[i, j]
    return np.sqrt(np.maximum(d2, 0.0)), i, j


def _layers(s: np.ndarray, g: np.ndarray, d_min: float, axis: int) -> np.ndarray | None:
    """Waypoints (4, n, 3) of the layer fallback along ``axis`` (2: down) for s_i -> g_i, or None.

    Each vehicle moves along ``axis`` to its layer, transits across it (the other two axes),
    then moves along ``axis`` to its goal. Layers are ``_LAYER_SPACING_FACTOR d_min`` apart,
    the first at the smallest start/goal coordinate (for ``axis`` 2: the highest altitude),
    stacking towards negative (upwards). Two vehicles share a layer only if their transits
    (the cross parts, one common beta) stay ``d_min`` apart. Why it is separated: in the
    transit vehicles on different layers are a layer spacing apart; in a segment along
    ``axis`` the cross distance of a pair is constant, so only pairs closer than ``d_min``
    across matter, and for those the layer order follows their start (first segment) and
    goal (last segment) order along ``axis``, so the gap along it interpolates between two
    values of one sign and the distance stays >= min(endpoint distance, layer spacing).
    None when those orders contradict each other (a cycle). The caller checks exactly anyway.
    """
    n = len(s)
    cross = [c for c in range(3) if c != axis]
    d_x, pi, pj = _pair_min_distance(s[:, cross], g[:, cross])
    conflict = np.zeros((n, n), dtype=bool)
    close = d_x < d_min * (1.0 + 1e-9)
    conflict[pi[close], pj[close]] = True
    conflict |= conflict.T
    below: list[set[int]] = [set() for _ in range(n)]  # below[j]: rows whose layer must be lower
    for pts in (s, g):
        h = pdist(pts[:, cross])
        for i, j in zip(pi[h < d_min], pj[h < d_min], strict=True):
            if pts[i, axis] > pts[j, axis]:  # i nearer the positive end: i's layer is lower
                below[j].add(int(i))
            elif pts[j, axis] > pts[i, axis]:
                below[i].add(int(j))
    above: list[list[int]] = [[] for _ in range(n)]
    waiting = [len(b) for b in below]
    for j, bs in enumerate(below):
        for i in bs:
            above[i].append(j)
    heap = [(-float(s[k, axis]), k) for k in range(n) if waiting[k] == 0]
    heapq.heapify(heap)
    layer = np.full(n, -1)
    members: list[list[int]] = []
    while heap:  # Kahn's order, positive-most starts first; greedy lowest admissible layer
        _, k = heapq.heappop(heap)
        m = max((int(layer[b]) + 1 for b in below[k]), default=0)
        while m < len(members) and conflict[k, members[m]].any():
            m += 1
        if m == len(members):
            members.append([])
        members[m].append(k)
        layer[k] = m
        for up in above[k]:
            waiting[up] -= 1
            if waiting[up] == 0:
                heapq.heappush(heap, (-float(s[up, axis]), up))
    if np.any(layer < 0):
        return None
    level = min(s[:, axis].min(), g[:, axis].min()) - _LAYER_SPACING_FACTOR * d_min * layer
    w1, w2 = s.copy(), g.copy()
    w1[:, axis] = level
    w2[:, axis] = level
    return np.stack([s, w1, w2, g])


def _check_shapes(start_ned_m: np.ndarray, goal_ned_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    s = np.asarray(start_ned_m, dtype=float)
    g = np.asarray(goal_ned_m, dtype=float)
    if s.ndim != 2 or s.shape[1] != 3 or s.shape != g.shape:
        raise ValueError(f"start and goal must both be (n, 3), got {s.shape} and {g.shape}")
    if not (np.isfinite(s).all() and np.isfinite(g).all()):
        raise ValueError("start and goal must be finite")
    return s, g
