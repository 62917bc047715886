"""sitl-stub command line: specs from --vehicles / --mission, homes, ports, faults."""

from __future__ import annotations

from pathlib import Path

import pytest

from sitl_stub.__main__ import build_parser, fleet_from_args, specs_from_args
from sitl_stub.geo import geodetic_to_ned

REPO = Path(__file__).resolve().parents[2]


def parse(*argv):
    return build_parser().parse_args(list(argv))


def test_vehicles_get_their_own_homes():
    specs = specs_from_args(parse("--vehicles", "3", "--home", "47.0,8.0,400", "--spacing", "10",
                                  "--offset", "3:20,-5"))
    assert [s.sysid for s in specs] == [1, 2, 3]
    home1 = specs[0].home
    assert geodetic_to_ned(home1, specs[1].home.lat_deg, specs[1].home.lon_deg, 400) == \
        pytest.approx((0.0, 10.0, 0.0), abs=1e-3)
    assert geodetic_to_ned(home1, specs[2].home.lat_deg, specs[2].home.lon_deg, 400) == \
        pytest.approx((20.0, -5.0, 0.0), abs=1e-3)


def test_mission_vehicles_models_and_homes():
    specs = specs_from_args(parse("--mission", str(REPO / "missions" / "diamond.yaml"),
                                  "--home", "47.0,8.0,400", "--warmup", "3"))
    assert [s.sysid for s in specs] == [1, 2, 3, 4]
    assert specs[0].tau_s == (0.0, 0.0, 0.0)  # 'perfect' model
    assert specs[1].tau_s == (0.2, 0.2, 0.2)
    assert specs[0].yaw_deg == 90 and specs[1].warmup_s == 3
    n, e, _ = geodetic_to_ned(specs[0].home, specs[1].home.lat_deg, specs[1].home.lon_deg, 400)
    assert (n, e) == pytest.approx((0.0, -25.0), abs=1e-3)


def test_default_ports_follow_the_real_sitls():
    fleet = fleet_from_args(parse("--vehicles", "3", "--vehicle-port", "0"))
    try:
        assert [r["gcs"] for r in fleet.port_map()] == [
            "127.0.0.1:14550", "127.0.0.1:14560", "127.0.0.1:14570"]
        assert all(str(r["vehicle"]).startswith("127.0.0.1:") for r in fleet.port_map())
    finally:
        fleet.close()
    fleet = fleet_from_args(parse("--vehicles", "2", "--autopilot", "px4", "--vehicle-port", "0",
                                  "--gcs", "127.0.0.1:24540"))
    try:
        assert [r["gcs"] for r in fleet.port_map()] == ["127.0.0.1:24540", "127.0.0.1:24541"]
    finally:
        fleet.close()


def test_fault_flags():
    fleet = fleet_from_args(parse("--vehicles", "2", "--vehicle-port", "0", "--loss", "0.1",
                                  "--loss-up", "0.2", "--blackout", "5:8:down@2",
                                  "--blackout", "1:2", "--die", "1:30", "--param",
                                  "GUID_TIMEOUT=2"))
    try:
        f1, f2 = (inj.faults for inj in fleet.faults)
        assert (f1.loss_up, f1.loss_down) == (0.2, 0.1)
        assert len(f1.blackouts) == 1 and len(f2.blackouts) == 2
        assert f1.die_at_s == 30 and f2.die_at_s is None
        assert fleet.vehicle(2).params["GUID_TIMEOUT"] == 2.0
    finally:
        fleet.close()
