"""Geofences (pure math): a vertical cylinder (centre, radius) or a convex polygon, each with
an altitude band, in the mission frame. A setpoint that would carry a vehicle out within
``horizon_s`` is clamped to the fence, and one outside is pointed back in. Separation has
priority over the fence (:class:`~gcs_formation.safety.shaper.SetpointShaper` applies the
shield after it).

Frames and units: positions NED [m] in the mission frame, velocities [m/s], times [s].
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import numpy as np

from gcs_formation.mission.schema import GeofenceConfig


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
