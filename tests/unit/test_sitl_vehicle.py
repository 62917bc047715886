"""Stub state machines, in-process over the in-memory link with a manual clock.

Each test drives one GCS client against a fleet and advances simulated time; nothing
sleeps and nothing touches the network.
"""

from __future__ import annotations

import math

import pytest

from gcs_formation.geodesy import GeoPoint, geodetic_to_ned, ned_to_geodetic
from gcs_formation.mavlink.messages import Setpoint
from sitl_stub.client import NAN, GcsClient
from sitl_stub.fleet import Fleet
from sitl_stub.vehicle_core import VehicleSpec

HOME = GeoPoint(47.397742, 8.545594, 488.0)
ARM, TAKEOFF, LAND, RTL, SET_MODE, SET_INTERVAL, REQUEST_MESSAGE = 400, 22, 21, 20, 176, 511, 512
VEL_ONLY = Setpoint


def make(flavour="ardupilot", n=1, warmup=2.0, params=None, tau=None):
    specs = [
        VehicleSpec(k, ned_to_geodetic((0.0, 9.0 * (k - 1), 0.0), HOME), tau, dict(params or {}), warmup)
        for k in range(1, n + 1)
    ]
    fleet = Fleet(flavour, specs, transport="memory", seed=1)
    gcs = GcsClient(fleet.client_link(1), 1)
    return fleet, gcs


def run(fleet, gcs, seconds):
    fleet.advance(seconds)
    return gcs.drain()


def stream(fleet, gcs, seconds, sp, rate_hz=10.0, target=None):
    for _ in range(round(seconds * rate_hz)):
        gcs.setpoint(sp, target)
        fleet.advance(1.0 / rate_hz)
    gcs.drain()


def state(fleet, sysid=1):
    v = fleet.vehicle(sysid)
    return v.phys.pos_ned_m[v.row].copy(), v.phys.vel_ned_m_s[v.row].copy()


def guided_airborne(fleet, gcs, alt=10.0):
    run(fleet, gcs, 2.1)
    gcs.command(SET_MODE, 1, 4)
    gcs.command(ARM, 1)
    gcs.command(TAKEOFF, 0, 0, 0, 0, 0, 0, alt)
    run(fleet, gcs, 14.0)
    assert gcs.acks(SET_MODE)[-1] == 0 and gcs.acks(ARM)[-1] == 0 and gcs.acks(TAKEOFF)[-1] == 0
    assert -state(fleet)[0][2] > alt - 0.2


# ------------------------------------------------------------------------ ArduPilot


def test_heartbeat_is_truthful():
    fleet, gcs = make()
    run(fleet, gcs, 1.5)
    hb = gcs.last("HEARTBEAT")
    assert (hb.type, hb.autopilot, hb.custom_mode, hb.system_status) == (2, 3, 0, 3)
    assert hb.base_mode & 1 and not hb.base_mode & 128
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1


def test_arming_refused_while_not_ready_then_accepted():
    fleet, gcs = make(warmup=5.0)
    run(fleet, gcs, 1.0)
    gcs.command(ARM, 1)
    run(fleet, gcs, 0.5)
    assert gcs.acks(ARM) == [4]
    assert any(t.startswith("PreArm:") for t in gcs.texts())
    run(fleet, gcs, 4.0)
    gcs.command(ARM, 1)
    run(fleet, gcs, 0.5)
    assert gcs.acks(ARM)[-1] == 0
    run(fleet, gcs, 1.0)
    assert gcs.last("HEARTBEAT").base_mode & 128


def test_force_arm_bypasses_prearm():
    fleet, gcs = make(warmup=30.0)
    gcs.command(ARM, 1, 21196)
    run(fleet, gcs, 0.5)
    assert gcs.acks(ARM) == [0]
    assert fleet.vehicle(1).armed


def test_arming_completes_after_0_4_s_and_what_follows_waits_for_it():
    fleet, gcs = make()
    run(fleet, gcs, 2.1)
    gcs.command(SET_MODE, 1, 4)
    gcs.command(ARM, 1)
    gcs.command(TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0)  # sent at once, handled after the arming
    at = {}
    for i in range(1, 31):  # 20 ms steps
        run(fleet, gcs, 0.02)
        for m in gcs.of_type("COMMAND_ACK"):
            at.setdefault(m.command, i * 0.02)
        if i * 0.02 < 0.38:
            assert not fleet.vehicle(1).armed
    assert [(m.command, m.result) for m in gcs.of_type("COMMAND_ACK")] == [(176, 0), (400, 0), (22, 0)]
    assert at[176] == pytest.approx(0.02)
    assert 0.38 <= at[400] <= 0.44  # ArduCopter 4.7 SITL: accepted ~0.4 s after the command
    assert at[22] == at[400]
    assert fleet.vehicle(1).armed and fleet.vehicle(1).task == "takeoff"
    # refusals are not delayed
    fleet2, gcs2 = make(warmup=30.0)
    gcs2.command(ARM, 1)
    run(fleet2, gcs2, 0.02)
    assert gcs2.acks(ARM) == [4]


def test_guided_needs_position_and_mode_not_armable():
    fleet, gcs = make(warmup=3.0)
    gcs.command(SET_MODE, 1, 4)
    run(fleet, gcs, 0.3)
    assert gcs.acks(SET_MODE) == [4]
    assert any("requires position" in t for t in gcs.texts())
    gcs.command(SET_MODE, 1, 9)  # LAND does not need position, but cannot arm
    run(fleet, gcs, 3.0)
    gcs.command(ARM, 1)
    run(fleet, gcs, 0.3)
    assert gcs.acks(ARM) == [4] and "Arm: Mode not armable" in gcs.texts()
    gcs.send("SET_MODE", target_system=1, base_mode=1, custom_mode=4)  # the SET_MODE message
    run(fleet, gcs, 0.3)
    assert [m.result for m in gcs.of_type("COMMAND_ACK") if m.command == 11] == [0]
    assert fleet.vehicle(1).mode == 4


def test_takeoff_refused_unless_armed_in_guided_then_climbs():
    fleet, gcs = make()
    run(fleet, gcs, 2.1)
    gcs.command(TAKEOFF, 0, 0, 0, 0, 0, 0, 10.0)
    run(fleet, gcs, 0.2)
    assert gcs.acks(TAKEOFF) == [4]
    gcs.command(SET_MODE, 1, 4)
    gcs.command(ARM, 1)
    gcs.command(TAKEOFF, 0, 0, 0, 0, 0, 0, 10.0)
    t_reach = None
    for i in range(150):
        run(fleet, gcs, 0.1)
        if t_reach is None and -state(fleet)[0][2] >= 9.5:
            t_reach = (i + 1) * 0.1
    assert gcs.acks(TAKEOFF)[-1] == 0
    assert 5.0 < t_reach < 12.0  # the real one took ~9 s to 9.5 m
    assert -state(fleet)[0][2] == pytest.approx(10.0, abs=0.1)
    ext = gcs.last("HEARTBEAT")
    assert ext.system_status == 4


def test_velocity_tracked_tightly_in_guided():
    fleet, gcs = make()
    guided_airborne(fleet, gcs)
    stream(fleet, gcs, 3.0, Setpoint(vel_ned_m_s=(2.0, -1.0, 0.0)))
    _, vel = state(fleet)
    assert vel == pytest.approx([2.0, -1.0, 0.0], abs=0.02)


def test_guid_timeout_flies_3s_then_stops():
    fleet, gcs = make()
    guided_airborne(fleet, gcs)
    stream(fleet, gcs, 4.0, Setpoint(vel_ned_m_s=(2.0, 0.0, 0.0)))
    x0 = state(fleet)[0][0]
    fleet.advance(2.8)
    assert state(fleet)[1][0] == pytest.approx(2.0, abs=0.02)  # still flying the last target
    fleet.advance(2.2)
    assert abs(state(fleet)[1][0]) < 0.2
    fleet.advance(3.0)
    pos, vel = state(fleet)
    assert abs(vel[0]) < 0.02
    assert 6.0 < pos[0] - x0 < 8.0  # ~7 m further at 2 m/s, as observed


def test_position_targets_persist():
    fleet, gcs = make()
    guided_airborne(fleet, gcs)
    gcs.setpoint(Setpoint(pos=(8.0, -4.0, -12.0)))
    fleet.advance(30.0)
    pos, vel = state(fleet)
    assert abs(vel).max() < 0.01
    assert pos == pytest.approx([8.0, -4.0, -12.0], abs=0.05)
    assert fleet.vehicle(1).phys.axis_mode[0].tolist() == [2, 2, 2]


def test_setpoints_ignored_outside_guided_and_for_other_systems():
    fleet, gcs = make()
    guided_airborne(fleet, gcs)
    stream(fleet, gcs, 2.0, Setpoint(vel_ned_m_s=(1.0, 0.0, 0.0)), target=2)
    assert fleet.vehicle(1).counters.wrong_target == 20
    assert abs(state(fleet)[1][0]) < 0.01
    gcs.command(SET_MODE, 1, 5)  # LOITER
    run(fleet, gcs, 0.5)
    stream(fleet, gcs, 2.0, Setpoint(vel_ned_m_s=(1.0, 0.0, 0.0)))
    assert abs(state(fleet)[1][0]) < 0.01
    assert fleet.vehicle(1).counters.sp_ignored_mode == 20
    assert not [m for m in gcs.received if m.get_type() == "COMMAND_ACK" and m.command == 84]


def test_nan_and_infinite_setpoints_are_never_obeyed():
    fleet, gcs = make()
    guided_airborne(fleet, gcs)
    stream(fleet, gcs, 2.0, Setpoint(vel_ned_m_s=(1.0, 0.0, 0.0)))
    for bad in ((NAN, 0.0, 0.0), (0.0, math.inf, 0.0), (0.0, 0.0, -math.inf)):
        stream(fleet, gcs, 1.0, Setpoint(vel_ned_m_s=bad))
    pos, vel = state(fleet)
    assert all(map(math.isfinite, [*pos, *vel]))
    assert vel[0] == pytest.approx(1.0, abs=0.02)  # still the last valid target
    assert fleet.vehicle(1).counters.sp_nonfinite == 30
    # an absurd but finite command is bounded, never flown as is
    stream(fleet, gcs, 1.0, Setpoint(vel_ned_m_s=(1e30, 0.0, 0.0)))
    assert 0 < state(fleet)[1][0] <= 11.5 + 1e-9  # the airframe's top speed (SIM_SPEED_MAX)
    # with no airframe bound, the sanity bound still holds
    fleet.vehicle(1).params.set("SIM_SPEED_MAX", 0.0)
    fleet.vehicle(1).apply_params()
    stream(fleet, gcs, 1.0, Setpoint(vel_ned_m_s=(1e30, 0.0, 0.0)))
    assert 850.0 < state(fleet)[1][0] <= 1000.0 + 1e-9  # 1 s of a 0.5 s lag towards 1000


def test_ardupilot_speed_limits_guided_velocity_vs_position_control():
    fleet, gcs = make()
    guided_airborne(fleet, gcs)
    # GUIDED velocity targets are not clamped by WPNAV_SPEED (10 m/s): the airframe's
    # top speed bounds them (SIM_SPEED_MAX 11.5 m/s by default), as a 3-D norm
    stream(fleet, gcs, 4.0, Setpoint(vel_ned_m_s=(20.0, 0.0, 0.0)))
    assert state(fleet)[1] == pytest.approx([11.5, 0.0, 0.0], abs=0.01)
    stream(fleet, gcs, 4.0, Setpoint(vel_ned_m_s=(-3.0, 4.0, -3.0)))  # 5.83 m/s: not bounded
    assert state(fleet)[1] == pytest.approx([-3.0, 4.0, -3.0], abs=0.01)
    # a position target is flown at WPNAV_SPEED horizontally and WPNAV_SPEED_UP/_DN vertically
    x, y, z = state(fleet)[0]
    gcs.setpoint(Setpoint(pos=(x + 300.0, y, z - 200.0)))
    fleet.advance(8.0)
    vel = state(fleet)[1]
    assert (math.hypot(vel[0], vel[1]), vel[2]) == pytest.approx((10.0, -2.5), abs=0.01)
    gcs.setpoint(Setpoint(pos=(x, y, -12.0)))
    fleet.advance(4.0)
    vel = state(fleet)[1]
    assert (math.hypot(vel[0], vel[1]), vel[0], vel[2]) == pytest.approx((10.0, -10.0, 1.5), abs=0.02)
    # parameters change it: a faster airframe flies the 20 m/s target
    gcs.send(
        "PARAM_SET",
        target_system=1,
        target_component=1,
        param_id=b"SIM_SPEED_MAX",
        param_value=25.0,
        param_type=9,
    )
    stream(fleet, gcs, 6.0, Setpoint(vel_ned_m_s=(20.0, 0.0, 0.0)))
    assert state(fleet)[1][0] == pytest.approx(20.0, abs=0.01)


def test_speed_bound_covers_the_acceleration_feed_forward():
    fleet, gcs = make(params={"SIM_SPEED_MAX": 8.0})
    guided_airborne(fleet, gcs)
    # setpoint + tau * a_ff = 6 + 0.4 * 10 = 10 m/s, beyond the airframe's 8 m/s
    stream(fleet, gcs, 4.0, Setpoint(vel_ned_m_s=(6.0, 0.0, 0.0), accel_ff_ned_m_s2=(10.0, 0.0, 0.0)))
    assert state(fleet)[1] == pytest.approx([8.0, 0.0, 0.0], abs=0.01)


def test_type_masks_and_frames():
    fleet, gcs = make()
    guided_airborne(fleet, gcs)
    v = fleet.vehicle(1)
    # 2503: velocity + yaw; yaw turns to 90 deg
    stream(fleet, gcs, 3.0, Setpoint(vel_ned_m_s=(0.0, 0.0, 0.0), yaw_rad=math.pi / 2))
    assert v.phys.yaw_rad[0] == pytest.approx(math.pi / 2, abs=1e-3)
    # BODY_NED (8): forward velocity goes East when facing East
    stream(fleet, gcs, 3.0, Setpoint(vel_ned_m_s=(1.0, 0.0, 0.0), frame=8))
    _, vel = state(fleet)
    assert vel == pytest.approx([0.0, 1.0, 0.0], abs=0.02)
    # LOCAL_OFFSET_NED (7): position relative to the current position
    p0 = state(fleet)[0]
    gcs.setpoint(Setpoint(pos=(3.0, 0.0, 0.0), frame=7))
    fleet.advance(25.0)
    assert state(fleet)[0][:2] == pytest.approx([p0[0] + 3.0, p0[1]], abs=0.1)
    # 1479: velocity + yaw rate
    stream(fleet, gcs, 2.0, Setpoint(vel_ned_m_s=(0.0, 0.0, 0.0), yaw_rate_rad_s=0.5))
    assert v.phys.yaw_mode[0] == 2
    # frames the autopilot does not take and half-masked vectors are ignored
    before = v.counters.sp_applied
    gcs.setpoint(Setpoint(vel_ned_m_s=(1.0, 0.0, 0.0), frame=2))
    gcs.send_raw(
        "SET_POSITION_TARGET_LOCAL_NED",
        dict(
            time_boot_ms=0,
            target_system=1,
            target_component=1,
            coordinate_frame=1,
            type_mask=3527 | 32,
            x=0,
            y=0,
            z=0,
            vx=1,
            vy=1,
            vz=0,
            afx=0,
            afy=0,
            afz=0,
            yaw=0,
            yaw_rate=0,
        ),
    )
    fleet.advance(0.2)
    assert v.counters.sp_applied == before
    assert v.counters.sp_bad_frame == 1 and v.counters.sp_bad_mask == 1


def test_global_int_position_target():
    fleet, gcs = make()
    guided_airborne(fleet, gcs)
    target = ned_to_geodetic((20.0, -10.0, 0.0), HOME)
    gcs.setpoint(Setpoint(pos=(target.lat_deg, target.lon_deg, 15.0), frame=6))  # relative alt
    fleet.advance(40.0)
    assert state(fleet)[0] == pytest.approx([20.0, -10.0, -15.0], abs=0.1)


def test_parameters_change_behaviour():
    fleet, gcs = make(params={"GUID_TIMEOUT": 1.0})
    guided_airborne(fleet, gcs)
    stream(fleet, gcs, 3.0, Setpoint(vel_ned_m_s=(2.0, 0.0, 0.0)))
    fleet.advance(2.5)
    assert abs(state(fleet)[1][0]) < 0.3  # stopped after 1 s, not 3 s
    # a slower velocity lag over PARAM_SET
    gcs.send(
        "PARAM_SET", target_system=1, target_component=1, param_id=b"SIM_TAU_N", param_value=3.0, param_type=9
    )
    run(fleet, gcs, 0.1)
    echo = gcs.last("PARAM_VALUE")
    assert echo.param_id == "SIM_TAU_N" and echo.param_value == pytest.approx(3.0)
    v0 = state(fleet)[1][0]  # what is left of the stop
    stream(fleet, gcs, 1.0, Setpoint(vel_ned_m_s=(1.0, 0.0, 0.0)))
    assert state(fleet)[1][0] == pytest.approx(1 - (1 - v0) * math.exp(-1.0 / 3.0), abs=0.05)


def test_parameter_protocol():
    fleet, gcs = make()
    gcs.send("PARAM_REQUEST_LIST", target_system=1, target_component=1)
    run(fleet, gcs, 0.1)
    values = gcs.of_type("PARAM_VALUE")
    names = {m.param_id for m in values}
    assert {"SYSID_THISMAV", "GUID_TIMEOUT", "WPNAV_SPEED", "SIM_TAU_N"} <= names
    assert all(m.param_count == len(values) for m in values)
    gcs.send(
        "PARAM_REQUEST_READ", target_system=1, target_component=1, param_id=b"GUID_TIMEOUT", param_index=-1
    )
    gcs.send(
        "PARAM_SET", target_system=1, target_component=1, param_id=b"NO_SUCH", param_value=1.0, param_type=9
    )
    gcs.send(
        "PARAM_SET",
        target_system=1,
        target_component=1,
        param_id=b"GUID_TIMEOUT",
        param_value=NAN,
        param_type=9,
    )
    run(fleet, gcs, 0.1)
    assert [m.param_value for m in gcs.of_type("PARAM_VALUE")[-2:]] == [3.0, 3.0]
    assert fleet.vehicle(1).counters.param_unknown == 1
    sysid = next(m for m in values if m.param_id == "SYSID_THISMAV")
    assert sysid.param_value == 1.0 and sysid.param_type == 6  # ArduPilot: C cast


def test_local_position_is_relative_to_each_home():
    fleet, gcs = make(n=2)
    gcs2 = GcsClient(fleet.client_link(2), 2)
    for g in (gcs, gcs2):
        g.command(SET_INTERVAL, 32, 100_000)
        g.command(SET_INTERVAL, 33, 100_000)
    fleet.advance(3.0)
    gcs.drain()
    gcs2.drain()
    a, b = gcs.last("LOCAL_POSITION_NED"), gcs2.last("LOCAL_POSITION_NED")
    assert (a.x, a.y, b.x, b.y) == pytest.approx((0, 0, 0, 0), abs=1e-6)
    ga, gb = gcs.last("GLOBAL_POSITION_INT"), gcs2.last("GLOBAL_POSITION_INT")
    n, e, _ = geodetic_to_ned(GeoPoint(gb.lat / 1e7, gb.lon / 1e7, HOME.alt_m), HOME)
    assert (n, e) == pytest.approx((0.0, 9.0), abs=0.02)
    assert ga.lat == round(HOME.lat_deg * 1e7)


def test_stream_intervals_in_simulated_time():
    fleet, gcs = make()
    run(fleet, gcs, 2.0)
    assert {m.get_type() for m in gcs.received} == {"HEARTBEAT"}  # Copter streams nothing else
    gcs.command(SET_INTERVAL, 32, 50_000)  # 20 Hz
    run(fleet, gcs, 0.05)
    n0 = len(gcs.of_type("LOCAL_POSITION_NED"))
    run(fleet, gcs, 5.0)
    assert len(gcs.of_type("LOCAL_POSITION_NED")) - n0 == pytest.approx(100, abs=2)
    gcs.command(SET_INTERVAL, 32, -1)
    run(fleet, gcs, 0.1)
    n1 = len(gcs.of_type("LOCAL_POSITION_NED"))
    run(fleet, gcs, 2.0)
    assert len(gcs.of_type("LOCAL_POSITION_NED")) == n1
    gcs.send(
        "REQUEST_DATA_STREAM",
        target_system=1,
        target_component=1,
        req_stream_id=2,
        req_message_rate=4,
        start_stop=1,
    )
    run(fleet, gcs, 5.0)
    assert len(gcs.of_type("SYS_STATUS")) == pytest.approx(20, abs=2)
    gcs.command(REQUEST_MESSAGE, 148)
    gcs.command(31999)
    gcs.send("TIMESYNC", tc1=0, ts1=123456)
    run(fleet, gcs, 0.1)
    assert gcs.last("AUTOPILOT_VERSION").capabilities & 8192  # MAVLink 2
    assert gcs.acks(31999) == [3]
    ts = gcs.last("TIMESYNC")
    assert ts.ts1 == 123456 and ts.tc1 > 0


def test_ready_shows_in_sys_status_and_ekf_report():
    fleet, gcs = make(warmup=4.0)
    gcs.command(SET_INTERVAL, 1, 200_000)
    gcs.command(SET_INTERVAL, 193, 200_000)
    gcs.command(SET_INTERVAL, 24, 200_000)
    run(fleet, gcs, 0.5)
    assert not gcs.last("SYS_STATUS").onboard_control_sensors_health & 0x10000000
    assert gcs.last("GPS_RAW_INT").fix_type < 3
    run(fleet, gcs, 4.0)
    assert gcs.last("SYS_STATUS").onboard_control_sensors_health & 0x10000000
    assert gcs.last("EKF_STATUS_REPORT").flags & 0x210 == 0x210  # abs pos + predicted abs pos
    assert gcs.last("GPS_RAW_INT").fix_type >= 3


def test_land_then_disarm_and_rtl_returns_home():
    fleet, gcs = make()
    guided_airborne(fleet, gcs)
    gcs.setpoint(Setpoint(pos=(15.0, 5.0, -10.0)))
    fleet.advance(30.0)
    gcs.command(RTL)
    run(fleet, gcs, 60.0)
    pos, _ = state(fleet)
    v = fleet.vehicle(1)
    assert gcs.acks(RTL) == [0]
    assert pos == pytest.approx([0.0, 0.0, 0.0], abs=0.3)
    assert v.landed and not v.armed
    fleet2, gcs2 = make()
    guided_airborne(fleet2, gcs2)
    gcs2.command(LAND)
    run(fleet2, gcs2, 40.0)
    assert fleet2.vehicle(1).landed and not fleet2.vehicle(1).armed


def test_auto_disarm_when_armed_on_the_ground():
    fleet, gcs = make(params={"DISARM_DELAY": 5})
    run(fleet, gcs, 2.1)
    gcs.command(SET_MODE, 1, 4)
    gcs.command(ARM, 1)
    run(fleet, gcs, 4.0)
    assert fleet.vehicle(1).armed
    run(fleet, gcs, 2.0)
    assert not fleet.vehicle(1).armed


# ------------------------------------------------------------------------ PX4

PX4_OFFBOARD = (1, 6, 0)


def px4_hold_mode_value():
    return (4 << 16) | (3 << 24)


def test_px4_heartbeat_and_custom_mode():
    fleet, gcs = make("px4", warmup=1.0)
    run(fleet, gcs, 1.5)
    hb = gcs.last("HEARTBEAT")
    assert hb.autopilot == 12 and hb.custom_mode == px4_hold_mode_value()
    assert {"SYS_STATUS", "GLOBAL_POSITION_INT", "ATTITUDE", "EXTENDED_SYS_STATE"} <= {
        m.get_type() for m in gcs.received
    }


def test_px4_arming_refused_right_after_boot():
    fleet, gcs = make("px4", warmup=1.0)
    run(fleet, gcs, 0.3)
    gcs.command(ARM, 1)
    run(fleet, gcs, 0.3)
    assert gcs.acks(ARM) == [1]
    assert "Arming denied: Resolve system health failures first" in gcs.texts()
    assert "Preflight Fail: no heading reference" in gcs.texts()
    run(fleet, gcs, 1.0)
    gcs.command(ARM, 1)
    run(fleet, gcs, 0.3)
    assert gcs.acks(ARM)[-1] == 0


def px4_airborne(fleet, gcs):
    run(fleet, gcs, 1.2)
    gcs.command(ARM, 1)
    gcs.command(TAKEOFF, NAN, NAN, NAN, NAN, NAN, NAN, NAN)
    run(fleet, gcs, 25.0)
    assert gcs.acks(TAKEOFF)[-1] == 0
    assert -state(fleet)[0][2] == pytest.approx(2.5, abs=0.2)  # MIS_TAKEOFF_ALT
    assert gcs.last("HEARTBEAT").custom_mode == px4_hold_mode_value()


def test_px4_takeoff_altitude_is_amsl():
    fleet, gcs = make("px4", warmup=1.0)
    run(fleet, gcs, 1.2)
    gcs.command(ARM, 1)
    gcs.command(TAKEOFF, NAN, NAN, NAN, NAN, NAN, NAN, HOME.alt_m + 10.0)
    run(fleet, gcs, 40.0)
    assert -state(fleet)[0][2] == pytest.approx(10.0, abs=0.3)


def test_px4_offboard_needs_a_second_of_setpoints():
    fleet, gcs = make("px4", warmup=1.0)
    px4_airborne(fleet, gcs)
    gcs.command(SET_MODE, *PX4_OFFBOARD)
    run(fleet, gcs, 0.2)
    assert gcs.acks(SET_MODE) == [1]
    stream(fleet, gcs, 0.6, Setpoint(vel_ned_m_s=(0.0, 0.0, 0.0)))
    gcs.command(SET_MODE, *PX4_OFFBOARD)
    stream(fleet, gcs, 0.2, Setpoint(vel_ned_m_s=(0.0, 0.0, 0.0)))
    assert gcs.acks(SET_MODE) == [1, 1]
    stream(fleet, gcs, 0.5, Setpoint(vel_ned_m_s=(0.0, 0.0, 0.0)))
    gcs.command(SET_MODE, *PX4_OFFBOARD)
    stream(fleet, gcs, 0.2, Setpoint(vel_ned_m_s=(0.0, 0.0, 0.0)))
    assert gcs.acks(SET_MODE)[-1] == 0
    # slow SIH-like response: first-order with tau 2.5 s
    stream(fleet, gcs, 1.0, Setpoint(vel_ned_m_s=(1.0, 0.0, 0.0)))
    assert state(fleet)[1][0] == pytest.approx(1 - math.exp(-1 / 2.5), abs=0.05)
    stream(fleet, gcs, 6.0, Setpoint(vel_ned_m_s=(1.0, 0.0, 0.0)))
    assert 0.9 < state(fleet)[1][0] < 1.0


@pytest.mark.parametrize(("action", "mode"), [(None, (4, 5)), (5, (4, 3)), (4, (4, 6))])
def test_px4_offboard_loss_follows_com_obl_rc_act(action, mode):
    params = {} if action is None else {"COM_OBL_RC_ACT": action}
    fleet, gcs = make("px4", warmup=1.0, params=params)
    px4_airborne(fleet, gcs)
    stream(fleet, gcs, 1.5, Setpoint(vel_ned_m_s=(0.5, 0.0, 0.0)))
    gcs.command(SET_MODE, *PX4_OFFBOARD)
    stream(fleet, gcs, 1.0, Setpoint(vel_ned_m_s=(0.5, 0.0, 0.0)))
    assert fleet.vehicle(1).main == 6
    fleet.advance(0.9)  # COM_OF_LOSS_T = 1 s: not yet
    assert fleet.vehicle(1).main == 6
    run(fleet, gcs, 1.5)
    v = fleet.vehicle(1)
    assert (v.main, v.sub) == mode
    assert "Failsafe activated" in gcs.texts()


def test_px4_setpoint_frames_and_other_targets():
    fleet, gcs = make("px4", warmup=1.0)
    px4_airborne(fleet, gcs)
    v = fleet.vehicle(1)
    stream(fleet, gcs, 1.0, Setpoint(vel_ned_m_s=(1.0, 0.0, 0.0), frame=7))  # not taken by PX4
    assert v.counters.sp_bad_frame == 10 and v.sp_last_t is None
    stream(fleet, gcs, 1.0, Setpoint(vel_ned_m_s=(1.0, 0.0, 0.0)), target=9)
    assert v.counters.wrong_target == 10 and v.sp_last_t is None
    # velocity is clamped to MPC_XY_VEL_MAX in offboard
    stream(fleet, gcs, 1.5, Setpoint(vel_ned_m_s=(40.0, 0.0, 0.0)))
    gcs.command(SET_MODE, *PX4_OFFBOARD)
    stream(fleet, gcs, 0.5, Setpoint(vel_ned_m_s=(40.0, 0.0, 0.0)))
    assert v.phys.vel_t[0, 0] == pytest.approx(12.0)


def test_px4_offboard_velocity_truncated_to_mpc_limits():
    fleet, gcs = make("px4", warmup=1.0, tau=(0.2, 0.2, 0.2))
    px4_airborne(fleet, gcs)
    stream(fleet, gcs, 1.5, Setpoint(vel_ned_m_s=(0.0, 0.0, 0.0)))
    gcs.command(SET_MODE, *PX4_OFFBOARD)
    # MPC_XY_VEL_MAX 12 (the horizontal norm), MPC_Z_VEL_MAX_UP 3 m/s
    stream(fleet, gcs, 3.0, Setpoint(vel_ned_m_s=(9.0, 12.0, -5.0)))
    assert state(fleet)[1] == pytest.approx([7.2, 9.6, -3.0], abs=0.01)
    stream(fleet, gcs, 3.0, Setpoint(vel_ned_m_s=(0.0, 0.0, 4.0)))  # MPC_Z_VEL_MAX_DN 1.5 m/s
    assert state(fleet)[1] == pytest.approx([0.0, 0.0, 1.5], abs=0.01)
    # auto modes' position control runs at MPC_XY_CRUISE (5 m/s), not MPC_XY_VEL_MAX
    gcs.command(SET_MODE, 1, 4, 3)  # Hold
    fleet.advance(1.0)
    v = fleet.vehicle(1)
    assert (v.main, v.sub) == (4, 3)
    v.phys.pos_t[0, 0] -= 200.0  # a hold point far behind (white box)
    fleet.advance(5.0)
    assert state(fleet)[1][0] == pytest.approx(-5.0, abs=0.01)


def test_px4_integer_params_are_bytewise():
    import struct

    fleet, gcs = make("px4", warmup=1.0)
    gcs.send(
        "PARAM_REQUEST_READ", target_system=1, target_component=1, param_id=b"MAV_SYS_ID", param_index=-1
    )
    raw5 = struct.unpack("<f", struct.pack("<i", 5))[0]
    gcs.send(
        "PARAM_SET",
        target_system=1,
        target_component=1,
        param_id=b"COM_OBL_RC_ACT",
        param_value=raw5,
        param_type=6,
    )
    run(fleet, gcs, 0.1)
    sysid, _ = gcs.of_type("PARAM_VALUE")
    assert struct.unpack("<i", struct.pack("<f", sysid.param_value))[0] == 1
    assert fleet.vehicle(1).params["COM_OBL_RC_ACT"] == 5
