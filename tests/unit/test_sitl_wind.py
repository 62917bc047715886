"""Wind in the stub: the disturbance model of sitl_stub.physics, its configuration (Wind,
Fleet(wind=...), ``sitl-stub --wind``) and its determinism under the seed. Units: m, m/s, s."""

from __future__ import annotations

import numpy as np
import pytest

from gcs_formation.errors import FormationError
from gcs_formation.geodesy import GeoPoint
from sitl_stub import physics as ph
from sitl_stub.__main__ import build_parser
from sitl_stub.faults import Wind
from sitl_stub.fleet import Fleet
from sitl_stub.options import fleet_from_args, wind_from_args
from sitl_stub.physics import FleetPhysics
from sitl_stub.vehicle_core import VehicleSpec


def airborne(n: int = 1, tau_s: float = 0.5, seed: int = 0, mode: int = ph.VEL) -> FleetPhysics:
    """``n`` armed vehicles hovering 10 m up, flying a zero velocity (or holding position)."""
    phys = FleetPhysics(n, np.full((n, 3), tau_s), np.tile([0.0, 0.0, -10.0], (n, 1)), seed=seed)
    phys.armed[:] = True
    phys.hold_ground[:] = False
    phys.axis_mode[:] = mode
    return phys


def run(phys: FleetPhysics, seconds: float, dt_s: float = 0.02) -> None:
    for _ in range(round(seconds / dt_s)):
        phys.step(dt_s)


def test_calm_is_the_default_and_costs_no_wind_step() -> None:
    phys = airborne()
    run(phys, 2.0)
    assert not phys._wind_on
    assert not phys.dist.any() and not phys._gust.any()
    np.testing.assert_array_equal(phys.pos_ned_m, [[0.0, 0.0, -10.0]])


def test_a_calm_wind_setting_leaves_the_physics_bit_for_bit_unchanged() -> None:
    a, b = airborne(2), airborne(2)
    b.set_wind(0, 0.0, 123.0, 0.0, 7.0)
    for phys in (a, b):
        phys.vel_t[:] = [[1.0, -2.0, 0.5], [0.0, 3.0, 0.0]]
        run(phys, 3.0)
    np.testing.assert_array_equal(a.pos_ned_m, b.pos_ned_m)
    np.testing.assert_array_equal(a.vel_ned_m_s, b.vel_ned_m_s)


@pytest.mark.parametrize("dt_s", [0.02, 0.005])
def test_a_wind_onset_displaces_by_tau_times_the_change_then_no_steady_drift(dt_s: float) -> None:
    phys = airborne(tau_s=0.5)
    phys.set_wind(0, 4.0, 270.0, 0.0, 3.0)  # 4 m/s from the West: blows towards +East
    run(phys, 0.5, dt_s)
    assert phys.vel_ned_m_s[0, 1] > 1.0  # pushed East while the loop catches up
    run(phys, 10.0, dt_s)
    # exact integration: tau * dw = 2 m East, whatever the step; the steady wind then does nothing
    assert phys.pos_ned_m[0] == pytest.approx([0.0, 2.0, -10.0], abs=1e-6)
    assert np.abs(phys.vel_ned_m_s[0]).max() < 1e-8


def test_the_wind_stopping_is_a_disturbance_too_and_then_the_wind_step_stops() -> None:
    phys = airborne(tau_s=0.2)
    phys.set_wind(0, 5.0, 0.0, 0.0, 3.0)  # from the North: towards -North
    run(phys, 5.0)
    assert phys.pos_ned_m[0, 0] == pytest.approx(-1.0, abs=1e-9)
    phys.set_wind(0, 0.0, 0.0, 0.0, 3.0)
    run(phys, 10.0)
    assert phys.pos_ned_m[0, 0] == pytest.approx(0.0, abs=1e-9)  # pushed back by the lull
    assert not phys._wind_on  # the disturbance died out: calm costs nothing again


def test_a_position_hold_comes_back_after_a_gust_front() -> None:
    phys = airborne(tau_s=0.3, mode=ph.POS)
    phys.pos_t[:] = [[0.0, 0.0, -10.0]]
    phys.set_wind(0, 6.0, 90.0, 0.0, 3.0)  # from the East
    run(phys, 1.0)
    assert phys.pos_ned_m[0, 1] < -0.5
    run(phys, 40.0)
    assert phys.pos_ned_m[0] == pytest.approx([0.0, 0.0, -10.0], abs=1e-3)


def test_a_perfect_vehicle_is_not_moved() -> None:
    phys = airborne(tau_s=0.0)  # perfect tracking (1 ms)
    phys.set_wind(0, 10.0, 45.0, 3.0, 2.0)
    run(phys, 30.0)
    assert np.abs(phys.pos_ned_m[0] - [0.0, 0.0, -10.0]).max() < 0.05


def test_on_the_ground_nothing_drifts_and_the_lift_off_is_clean() -> None:
    phys = FleetPhysics(1, np.full((1, 3), 0.5), seed=3)  # landed at home, disarmed
    phys.set_wind(0, 8.0, 200.0, 3.0, 1.0)
    run(phys, 20.0)
    np.testing.assert_array_equal(phys.pos_ned_m, [[0.0, 0.0, 0.0]])
    np.testing.assert_array_equal(phys.vel_ned_m_s, [[0.0, 0.0, 0.0]])


def test_gusts_have_the_configured_statistics_and_are_independent_per_vehicle() -> None:
    phys = airborne(n=2, tau_s=0.2, seed=7)
    for row in range(2):
        phys.set_wind(row, 0.0, 0.0, 2.0, 1.0)
    gusts = []
    for _ in range(30_000):  # 600 s, 600 correlation times
        phys.step(0.02)
        gusts.append(phys._gust.copy())
    g = np.array(gusts)
    std = g.std(axis=0)
    assert std[:, :2] == pytest.approx(np.full((2, 2), 2.0), rel=0.15)
    assert std[:, 2] == pytest.approx([0.6, 0.6], rel=0.15)  # 30 % vertically
    lag = round(1.0 / 0.02)  # one correlation time: exp(-1)
    r = np.corrcoef(g[:-lag, 0, 0], g[lag:, 0, 0])[0, 1]
    assert r == pytest.approx(np.exp(-1.0), abs=0.1)
    assert abs(np.corrcoef(g[:, 0, 0], g[:, 1, 0])[0, 1]) < 0.1
    # a tau = 0.2 s vehicle is displaced by about tau * gust: tens of centimetres, no more
    assert 0.05 < np.abs(phys.pos_ned_m[:, :2]).max() < 2.0


def test_gusts_are_deterministic_under_the_seed() -> None:
    def flown(seed: int) -> np.ndarray:
        phys = airborne(n=3, seed=seed)
        for row in range(3):
            phys.set_wind(row, 3.0, 30.0 * row, 1.5, 2.0)
        run(phys, 20.0)
        return phys.pos_ned_m.copy()

    np.testing.assert_array_equal(flown(1), flown(1))
    assert np.abs(flown(1) - flown(2)).max() > 1e-3


# ------------------------------------------------------------------ configuration


def _specs(n: int) -> list[VehicleSpec]:
    return [VehicleSpec(k, GeoPoint(-35.36, 149.16 + 1e-4 * k, 584.0)) for k in range(1, n + 1)]


def test_wind_validates_and_parses() -> None:
    assert Wind.parse("5") == Wind(5.0)
    assert Wind.parse("5,270,1.5,2") == Wind(5.0, 270.0, 1.5, 2.0)
    assert Wind(5.0, 270.0, 1.5).params() == {
        "SIM_WIND_SPD": 5.0,
        "SIM_WIND_DIR": 270.0,
        "SIM_WIND_TURB": 1.5,
        "SIM_WIND_T": 3.0,
    }
    assert Wind().is_calm and not Wind(gust_std_m_s=1.0).is_calm
    for bad in ("", "a", "1,2,3,4,5"):
        with pytest.raises(FormationError):
            Wind.parse(bad)
    with pytest.raises(FormationError):
        Wind(-1.0)
    with pytest.raises(FormationError):
        Wind(5.0, gust_tau_s=0.0)


def test_fleet_wind_per_vehicle_sets_the_sim_wind_parameters() -> None:
    fleet = Fleet("ardupilot", _specs(3), transport="memory", wind={2: Wind(6.0, 90.0, 1.0, 4.0)})
    try:
        v1, v2, v3 = fleet.vehicles
        assert v1.params["SIM_WIND_SPD"] == 0.0 and v3.params["SIM_WIND_TURB"] == 0.0
        assert (
            v2.params["SIM_WIND_SPD"],
            v2.params["SIM_WIND_DIR"],
            v2.params["SIM_WIND_TURB"],
            v2.params["SIM_WIND_T"],
        ) == (6.0, 90.0, 1.0, 4.0)
        assert fleet.phys.wind_mean[1] == pytest.approx([0.0, -6.0, 0.0])  # from the East: towards West
        assert not fleet.phys.wind_mean[[0, 2]].any()
        fleet.set_wind(0, Wind(2.0))  # in flight: a gust front
        assert fleet.vehicles[0].params["SIM_WIND_SPD"] == 2.0
        assert fleet.phys.wind_mean[0] == pytest.approx([-2.0, 0.0, 0.0])
    finally:
        fleet.close()
    fleet = Fleet("px4", _specs(2), transport="memory", wind=Wind(3.0))  # one wind for all
    try:
        assert [v.params["SIM_WIND_SPD"] for v in fleet.vehicles] == [3.0, 3.0]
    finally:
        fleet.close()


def test_wind_command_line() -> None:
    p = build_parser()
    args = p.parse_args(["--vehicles", "3", "--wind", "5,270,1.5", "--wind", "8,0@2"])
    assert wind_from_args(args, [1, 2, 3]) == {
        1: Wind(5.0, 270.0, 1.5),
        2: Wind(8.0, 0.0),
        3: Wind(5.0, 270.0, 1.5),
    }
    assert wind_from_args(p.parse_args(["--vehicles", "2", "--wind", "4@2"]), [1, 2]) == {2: Wind(4.0)}
    assert wind_from_args(p.parse_args(["--vehicles", "2"]), [1, 2]) == {}
    with pytest.raises(FormationError):
        wind_from_args(p.parse_args(["--vehicles", "2", "--wind", "4@x"]), [1, 2])
    fleet = fleet_from_args(
        p.parse_args(["--vehicles", "2", "--vehicle-port", "0", "--seed", "4", "--wind", "5,270,1.5,2@2"])
    )
    try:
        assert fleet.vehicle(1).params["SIM_WIND_SPD"] == 0.0
        assert fleet.vehicle(2).params["SIM_WIND_TURB"] == 1.5
        assert fleet.vehicle(2).params["SIM_WIND_T"] == 2.0
    finally:
        fleet.close()


def test_fleet_gusts_follow_the_fleet_seed() -> None:
    def flown(seed: int) -> np.ndarray:
        fleet = Fleet("ardupilot", _specs(2), transport="memory", seed=seed, wind=Wind(0.0, 0.0, 2.0, 1.0))
        try:
            fleet.phys.armed[:] = True  # airborne, flying zero velocity: only the wind moves them
            fleet.phys.hold_ground[:] = False
            fleet.phys.model.pos_ned_m[:, 2] = -10.0
            fleet.phys.on_ground[:] = False
            fleet.phys.axis_mode[:] = ph.VEL
            fleet.advance(5.0)
            return fleet.phys.pos_ned_m.copy()
        finally:
            fleet.close()

    np.testing.assert_array_equal(flown(5), flown(5))
    assert np.abs(flown(5) - flown(6)).max() > 1e-3
