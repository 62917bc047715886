"""Safety layer over every law's output: pairwise separation and a geofence (pure math).

Separation is a control-barrier-function (CBF) filter. For each pair (i, j) with
``h_ij = |p_i - p_j|^2 - d_min^2`` the velocity setpoints must satisfy
``dh/dt + gamma * h >= 0``, i.e. ``2 (p_i - p_j) . (v_i - v_j) >= -gamma h_ij``: a pair may
close in only as fast as its remaining margin allows, so it never gets nearer than d_min
(when the vehicles track the setpoints). We solve ``min sum |v_i - v_law,i|^2`` under those
linear constraints approximately, by a few sweeps of reciprocal pairwise projections (each
vehicle of a violating pair takes half the correction, as in ORCA). Why a CBF rather than
velocity obstacles: it leaves setpoints untouched while the margin is large, so the papers'
formations (7.5 m and more apart) fly exactly as offline, and it is one linear constraint
per pair, cheap to vectorise.

The geofence is a vertical cylinder (centre, radius) and an altitude band in the mission
frame; a setpoint that would carry a vehicle out within ``horizon_s`` is clamped to the
fence, and one outside is pointed back in.

All positions are NED [m] in the mission frame, velocities NED [m/s].

Known limitation (why ``safety.min_separation_m`` is off by default): laws that write their
setpoint relative to the *measured* velocity (pigeon (D5) ``l = V + tau F``, back-stepping
(Z9) ``v_c = v + tau (...)``) integrate whatever the filter removes, so a correction that
persists winds the law up; on back-stepping Z-T1 (130 m/s transients 15-50 m apart) the
loop diverges. Anti-windup (feeding the shaped setpoint back to the law) comes before this
is switched on by default.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gcs_formation.mission.schema import Mission
from gcs_formation.models import VelocityLimits, limits_from_config


@dataclass(frozen=True)
class SeparationFilter:
    """CBF separation filter.

    Attributes:
        min_separation_m: d_min, 3-D.
        gamma_1_s: barrier rate; larger lets pairs approach the limit faster.
        sweeps: projection sweeps per call (more = closer to the exact QP).
    """

    min_separation_m: float
    gamma_1_s: float = 1.0
    sweeps: int = 6

    def apply(
        self, pos_ned_m: np.ndarray, vel_sp_ned_m_s: np.ndarray, active: np.ndarray | None = None
    ) -> tuple[np.ndarray, int]:
        """Filtered setpoints (n, 3) and the number of pair corrections made.

        ``active`` (n,) marks rows we command; inactive rows (an external leader, a lost
        vehicle) are obstacles that take no share of a correction.
        """
        n = pos_ned_m.shape[0]
        v = np.array(vel_sp_ned_m_s, dtype=float)
        if n < 2:
            return v, 0
        movable = np.ones(n, dtype=bool) if active is None else np.asarray(active, dtype=bool)
        # A pair can only bind when 2 d |dv| > gamma (d^2 - d_min^2), i.e. within about
        # d_min + 4 v_max / gamma: search only those (a k-d tree past 50 vehicles).
        v_max = float(np.linalg.norm(v, axis=1).max())
        radius = self.min_separation_m + 4.0 * v_max / max(self.gamma_1_s, 1e-9) + 1.0
        if n > 50:
            from scipy.spatial import cKDTree

            pairs = cKDTree(pos_ned_m).query_pairs(radius, output_type="ndarray")
            if pairs.size == 0:
                return v, 0
            i, j = pairs[:, 0], pairs[:, 1]
        else:
            i, j = np.triu_indices(n, k=1)
        rel = pos_ned_m[i] - pos_ned_m[j]
        h = np.einsum("ij,ij->i", rel, rel) - self.min_separation_m**2
        share_i = movable[i].astype(float)
        share_j = movable[j].astype(float)
        total = share_i + share_j
        keep = total > 0
        i, j, rel, h, share_i, share_j, total = (
            i[keep],
            j[keep],
            rel[keep],
            h[keep],
            share_i[keep],
            share_j[keep],
            total[keep],
        )
        if i.size == 0:
            return v, 0
        a = 2.0 * rel  # constraint a . (v_i - v_j) >= b
        b = -self.gamma_1_s * h
        aa = np.einsum("ij,ij->i", a, a)
        corrections = 0
        for _ in range(self.sweeps):
            slack = np.einsum("ij,ij->i", a, v[i] - v[j]) - b
            bad = slack < -1e-9
            if not bad.any():
                break
            corrections += int(bad.sum())
            # Move (v_i - v_j) along a by the missing amount, split by the movable shares.
            step = (-slack[bad] / np.maximum(aa[bad], 1e-12))[:, None] * a[bad]
            wi = (share_i[bad] / total[bad])[:, None]
            wj = (share_j[bad] / total[bad])[:, None]
            np.add.at(v, i[bad], step * wi)
            np.add.at(v, j[bad], -step * wj)
        return v, corrections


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
        alt = -pos_ned_m[:, 2]
        return (
            (np.hypot(ne[:, 0], ne[:, 1]) > self.radius_m) | (alt < self.min_alt_m) | (alt > self.max_alt_m)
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
        # Vertical: climb rate -vd keeps the altitude in [min, max] over the horizon.
        alt = -pos_ned_m[:, 2]
        climb = -v[:, 2]
        hi = np.where(alt > self.max_alt_m, -self.return_speed_m_s, (self.max_alt_m - alt) / t)
        lo = np.where(alt < self.min_alt_m, self.return_speed_m_s, (self.min_alt_m - alt) / t)
        v[:, 2] = -np.clip(climb, lo, np.maximum(lo, hi))
        return v


class SetpointShaper:
    """Law output -> what may be sent: separation, then geofence, then each vehicle's
    velocity limits (Pi of laws.md D3), applied last so nothing leaves the limits.

    ``simulate`` and the orchestrator both shape through this. Counters say how often the
    separation filter and the fence had to act.
    """

    def __init__(self, mission: Mission) -> None:
        self.limits = VelocityLimits.stack([limits_from_config(v.limits) for v in mission.vehicles])
        cfg = mission.safety
        self.separation = (
            SeparationFilter(cfg.min_separation_m, cfg.separation_gamma_1_s)
            if cfg.min_separation_m is not None
            else None
        )
        g = cfg.geofence
        self.fence = (
            CylinderFence(g.center_ne_m, g.radius_m, g.min_alt_m, g.max_alt_m, g.horizon_s)
            if g is not None
            else None
        )
        self.separation_corrections = 0
        self.fence_clamps = 0

    def shape(self, pos_ned_m: np.ndarray, command: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """Shape the setpoints of ``rows`` (the vehicles we command) in place and return them.

        ``command`` is (n, 3); rows outside ``rows`` (an external leader) are obstacles only.
        """
        if self.separation is not None:
            active = np.zeros(command.shape[0], dtype=bool)
            active[rows] = True
            safe = np.where(active[:, None], command, 0.0)
            safe, fixes = self.separation.apply(pos_ned_m, safe, active)
            self.separation_corrections += fixes
            command[rows] = safe[rows]
        if self.fence is not None:
            fenced = self.fence.apply(pos_ned_m[rows], command[rows])
            self.fence_clamps += int(np.any(np.abs(fenced - command[rows]) > 1e-12, axis=1).sum())
            command[rows] = fenced
        command[rows] = self.limits.subset(rows).project(command[rows])
        return command
