"""WGS-84 geodetic <-> local NED about an origin (pure math).

Each autopilot reports LOCAL_POSITION_NED about its *own* home; the fleet shares one NED
frame about the mission origin, built from GLOBAL_POSITION_INT / HOME_POSITION through
these functions. Conversions go through ECEF, so they are exact (to round-off) at any
distance, not a flat-earth approximation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

_A = 6378137.0  # WGS-84 semi-major axis [m]
_F = 1.0 / 298.257223563  # flattening
_E2 = _F * (2.0 - _F)  # first eccentricity squared


@dataclass(frozen=True)
class GeoPoint:
    """Latitude and longitude [deg], altitude above the WGS-84 ellipsoid or MSL [m].

    Altitudes must all use the same datum; MAVLink's ``alt`` fields are AMSL, and the
    difference to the ellipsoid cancels for points a few km apart.
    """

    lat_deg: float
    lon_deg: float
    alt_m: float


def geodetic_to_ecef(p: GeoPoint) -> np.ndarray:
    lat, lon = math.radians(p.lat_deg), math.radians(p.lon_deg)
    n = _A / math.sqrt(1.0 - _E2 * math.sin(lat) ** 2)
    return np.array(
        [
            (n + p.alt_m) * math.cos(lat) * math.cos(lon),
            (n + p.alt_m) * math.cos(lat) * math.sin(lon),
            (n * (1.0 - _E2) + p.alt_m) * math.sin(lat),
        ]
    )


def ecef_to_geodetic(xyz: np.ndarray) -> GeoPoint:
    x, y, z = (float(c) for c in xyz)
    lon = math.atan2(y, x)
    r = math.hypot(x, y)
    lat = math.atan2(z, r * (1.0 - _E2))
    for _ in range(6):  # Bowring-style fixed point; converges to < 1e-12 rad in a few steps
        n = _A / math.sqrt(1.0 - _E2 * math.sin(lat) ** 2)
        alt = r / math.cos(lat) - n if abs(lat) < math.radians(89.0) else z / math.sin(lat) - n * (1 - _E2)
        lat = math.atan2(z, r * (1.0 - _E2 * n / (n + alt)))
    n = _A / math.sqrt(1.0 - _E2 * math.sin(lat) ** 2)
    alt = r / math.cos(lat) - n if abs(lat) < math.radians(89.0) else z / math.sin(lat) - n * (1 - _E2)
    return GeoPoint(math.degrees(lat), math.degrees(lon), alt)


def _ecef_to_ned_rotation(origin: GeoPoint) -> np.ndarray:
    lat, lon = math.radians(origin.lat_deg), math.radians(origin.lon_deg)
    sl, cl, so, co = math.sin(lat), math.cos(lat), math.sin(lon), math.cos(lon)
    return np.array(
        [
            [-sl * co, -sl * so, cl],
            [-so, co, 0.0],
            [-cl * co, -cl * so, -sl],
        ]
    )


def geodetic_to_ned(p: GeoPoint, origin: GeoPoint) -> np.ndarray:
    """Position of ``p`` in the NED frame about ``origin`` [m]."""
    return _ecef_to_ned_rotation(origin) @ (geodetic_to_ecef(p) - geodetic_to_ecef(origin))


def ned_to_geodetic(ned_m: npt.ArrayLike, origin: GeoPoint) -> GeoPoint:
    """Inverse of :func:`geodetic_to_ned`."""
    xyz = geodetic_to_ecef(origin) + _ecef_to_ned_rotation(origin).T @ np.asarray(ned_m, dtype=float)
    return ecef_to_geodetic(xyz)
