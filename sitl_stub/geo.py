"""Geodetic <-> local NED around a vehicle's home, on the WGS-84 ellipsoid.

A local tangent plane with the ellipsoid's meridian and prime-vertical radii at the home
latitude: the error is about (d/R)^2, i.e. millimetres at 1 km, which is well inside GPS
noise and fine for formation distances. Altitudes are metres above mean sea level (AMSL);
NED z is down, so ``alt_amsl = home_alt - z``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

_A = 6378137.0                 # WGS-84 semi-major axis [m]
_E2 = 6.69437999014e-3         # first eccentricity squared


@dataclass(frozen=True)
class GeoPoint:
    """Latitude and longitude [deg], altitude [m AMSL]."""

    lat_deg: float
    lon_deg: float
    alt_m: float


def _radii(lat_deg: float) -> tuple[float, float]:
    s = math.sin(math.radians(lat_deg))
    w = math.sqrt(1.0 - _E2 * s * s)
    meridian = _A * (1.0 - _E2) / (w * w * w)
    prime_vertical = _A / w
    return meridian, prime_vertical


def ned_to_geodetic(home: GeoPoint, n_m: float, e_m: float, d_m: float) -> GeoPoint:
    """Point at NED offset (n, e, d) [m] from ``home``."""
    m, pv = _radii(home.lat_deg)
    lat = home.lat_deg + math.degrees(n_m / m)
    lon = home.lon_deg + math.degrees(e_m / (pv * math.cos(math.radians(home.lat_deg))))
    return GeoPoint(lat, lon, home.alt_m - d_m)


def geodetic_to_ned(
    home: GeoPoint, lat_deg: float, lon_deg: float, alt_m: float
) -> tuple[float, float, float]:
    """NED offset [m] of a geodetic point from ``home`` (inverse of :func:`ned_to_geodetic`)."""
    m, pv = _radii(home.lat_deg)
    n = math.radians(lat_deg - home.lat_deg) * m
    e = math.radians(lon_deg - home.lon_deg) * pv * math.cos(math.radians(home.lat_deg))
    return n, e, home.alt_m - alt_m
