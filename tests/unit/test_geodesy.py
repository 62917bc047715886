"""Geodetic <-> NED conversions."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from gcs_formation.geodesy import GeoPoint, geodetic_to_ned, ned_to_geodetic

ORIGIN = GeoPoint(-35.363261, 149.165230, 584.0)  # ArduPilot SITL's default home (CMAC)


@pytest.mark.parametrize("ned", [(0.0, 0.0, 0.0), (100.0, -50.0, -10.0), (-2500.0, 4000.0, 30.0)])
def test_round_trip(ned: tuple[float, float, float]) -> None:
    p = ned_to_geodetic(np.array(ned), ORIGIN)
    assert_allclose(geodetic_to_ned(p, ORIGIN), ned, atol=1e-6)


def test_one_degree_of_latitude_and_metres_of_longitude() -> None:
    north = geodetic_to_ned(GeoPoint(ORIGIN.lat_deg + 0.001, ORIGIN.lon_deg, ORIGIN.alt_m), ORIGIN)
    assert north[0] == pytest.approx(110.94, abs=0.05)  # ~111 m per 0.001 deg at 35 S
    east = geodetic_to_ned(GeoPoint(ORIGIN.lat_deg, ORIGIN.lon_deg + 0.001, ORIGIN.alt_m), ORIGIN)
    assert east[1] == pytest.approx(90.86, abs=0.05)  # cos(35.36 deg) * 111.3 m
    up = geodetic_to_ned(GeoPoint(ORIGIN.lat_deg, ORIGIN.lon_deg, ORIGIN.alt_m + 10.0), ORIGIN)
    assert_allclose(up, [0.0, 0.0, -10.0], atol=1e-6)
