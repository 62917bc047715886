"""FleetRouter: dispatch by (link, system id), per-peer codecs, bounded reads, fast path
equivalent to the pymavlink path, sessions updated in place."""

from __future__ import annotations

import dataclasses
import math
import socket

import numpy as np
import pytest

from gcs_formation.geodesy import GeoPoint
from gcs_formation.mavlink.codec import MavCodec
from gcs_formation.mavlink.fastpath import FAST_PATH_AVAILABLE
from gcs_formation.mavlink.link import ManualClock, MemoryLink, UdpLink, memory_link_pair
from gcs_formation.mavlink.messages import (
    CommandAck,
    GlobalPosition,
    Heartbeat,
    HomePosition,
    LocalPosition,
    Setpoint,
    StatusText,
)
from gcs_formation.mavlink.router import FleetRouter, is_stream_link
from gcs_formation.mavlink.vehicle import VehicleSession

ORIGIN = GeoPoint(-35.363261, 149.165230, 584.0)


class FakeVehicle:
    """Encodes what a vehicle would send, with its own codec (own sequence numbers)."""

    def __init__(self, sysid: int, compid: int = 1) -> None:
        self.codec = MavCodec(sysid, compid)

    def hb(self, custom_mode: int = 4, armed: bool = True) -> bytes:
        return self.codec.encode(
            "HEARTBEAT",
            {
                "type": 2,
                "autopilot": 3,
                "base_mode": 209 if armed else 81,
                "custom_mode": custom_mode,
                "system_status": 4,
                "mavlink_version": 3,
            },
        )

    def lpn(self, x: float = 1.0, y: float = 2.0, z: float = -10.0, t_ms: int = 1000) -> bytes:
        return self.codec.encode(
            "LOCAL_POSITION_NED",
            {"time_boot_ms": t_ms, "x": x, "y": y, "z": z, "vx": 0.5, "vy": -0.25, "vz": 0.125},
        )

    def gpi(self, t_ms: int = 1000) -> bytes:
        return self.codec.encode(
            "GLOBAL_POSITION_INT",
            {
                "time_boot_ms": t_ms,
                "lat": -353632000,
                "lon": 1491652000,
                "alt": 594000,
                "relative_alt": 10000,
                "vx": 50,
                "vy": -25,
                "vz": 12,
                "hdg": 18000,
            },
        )

    def home(self) -> bytes:
        return self.codec.encode(
            "HOME_POSITION",
            {
                "latitude": -353632610,
                "longitude": 1491652300,
                "altitude": 584000,
                "x": 0.0,
                "y": 0.0,
                "z": 0.0,
                "q": [1.0, 0.0, 0.0, 0.0],
                "approach_x": 0.0,
                "approach_y": 0.0,
                "approach_z": 0.0,
                "time_usec": 0,
            },
        )

    def ack(self, command: int = 400) -> bytes:
        return self.codec.encode("COMMAND_ACK", {"command": command, "result": 0})

    def text(self, text: bytes = b"PreArm: Need 3D Fix") -> bytes:
        return self.codec.encode("STATUSTEXT", {"severity": 4, "text": text})

    def sys_status(self) -> bytes:
        return self.codec.encode(
            "SYS_STATUS",
            {
                "onboard_control_sensors_present": 0,
                "onboard_control_sensors_enabled": 0,
                "onboard_control_sensors_health": 0x10000000,
                "load": 0,
                "voltage_battery": 0,
                "current_battery": 0,
                "battery_remaining": 0,
                "drop_rate_comm": 0,
                "errors_comm": 0,
                "errors_count1": 0,
                "errors_count2": 0,
                "errors_count3": 0,
                "errors_count4": 0,
            },
        )


def _pair(**router_kw):
    clock = ManualClock()
    gcs, veh = memory_link_pair(clock)
    router = FleetRouter(**router_kw)
    index = router.add_link(gcs)
    return clock, router, index, veh


def _traffic(v: FakeVehicle, other: FakeVehicle) -> list[bytes]:
    bad = bytearray(v.lpn())
    bad[-1] ^= 0x33
    return [
        v.hb(),
        v.lpn(),
        v.gpi(),
        v.hb() + v.lpn(3.0) + v.gpi(),
        v.home(),
        v.ack(),
        v.text(),
        v.sys_status(),
        bytes(bad),
        b"\x00garbage" + v.lpn(4.0),
        other.hb() + other.lpn(),
        v.lpn(x=math.nan),
        v.lpn(5.0, t_ms=2000)[:-3],
        v.lpn(6.0, t_ms=3000),
    ]


def _session_state(s: VehicleSession) -> tuple:
    return (
        repr(s.local),
        repr(s.global_pos),
        s.heartbeat,
        s.heartbeat_at_s,
        s.local_at_s,
        s.global_at_s,
        s.home,
        dict(s.acks),
        list(s.status_texts),
        s.prearm_ok,
        s.messages_received,
    )


@pytest.mark.skipif(not FAST_PATH_AVAILABLE, reason="fastcrc is not installed")
@pytest.mark.parametrize("position_records", [False, True])
def test_fast_path_equals_the_pymavlink_path(position_records):
    results = []
    for fast in (True, False):
        frames: list[bytes] = []
        clock, router, index, veh = _pair(
            fast_path=fast,
            position_records=position_records,
            on_frame=lambda fr, _t, fs=frames: fs.append(fr),
        )
        router.expect(index, 1)
        v, other = FakeVehicle(1), FakeVehicle(9)
        records = []
        for k, d in enumerate(_traffic(v, other)):
            veh.send(d)
            clock.advance(0.01)
            records += [(k, s.system_id, rec) for s, rec in router.poll(clock.now())]
        s = router.vehicles[(index, 1)]
        codec = router.codec_for(index, veh.addr)
        results.append(
            (
                records,
                frames,
                _session_state(s),
                dataclasses.asdict(codec.stats),
                dict(router.unexpected_systems),
                router.invalid_datagrams(),
            )
        )
    fast, slow = results
    assert repr(fast[0]) == repr(slow[0])  # repr: nan == nan
    assert fast[1] == slow[1]
    assert fast[2] == slow[2]
    assert fast[3:] == slow[3:]
    kinds = {type(rec) for _, _, rec in fast[0]}
    assert {Heartbeat, HomePosition, CommandAck, StatusText} <= kinds
    assert (LocalPosition in kinds) == position_records
    assert (GlobalPosition in kinds) == position_records


def test_sessions_are_updated_in_place_from_positions():
    clock, router, index, veh = _pair()
    router.expect(index, 3)
    v = FakeVehicle(3)
    veh.send(v.hb())
    clock.advance(0.5)
    (rec,) = router.poll(clock.now())
    s = rec[0]
    assert rec[1] == Heartbeat(3, 1, 2, 3, 209, 4, 4) and s.armed and s.custom_mode == 4
    assert s.heartbeat_at_s == 0.5
    veh.send(v.lpn(1.5, -2.5, -7.0, t_ms=4321))
    veh.send(v.gpi(t_ms=4400))
    clock.advance(0.25)
    assert router.poll(clock.now()) == []
    assert s.local == LocalPosition(3, 4.321, (1.5, -2.5, -7.0), (0.5, -0.25, 0.125))
    assert s.local_at_s == 0.75 and s.global_at_s == 0.75
    g = s.global_pos
    assert g is not None and g.lat_deg == -35.3632 and g.alt_rel_home_m == 10.0
    assert g.vel_ned_m_s == (0.5, -0.25, 0.12) and g.heading_rad == pytest.approx(math.pi)
    assert s.local is s.local  # built once per update
    # a non-finite position is ignored
    veh.send(v.lpn(x=math.inf))
    clock.advance(0.1)
    router.poll(clock.now())
    assert s.local.pos_ned_m[0] == 1.5 and s.local_at_s == 0.75


def test_mission_state_uses_the_home_offset():
    clock, router, index, veh = _pair()
    router.expect(index, 1)
    v = FakeVehicle(1)
    veh.send(v.hb() + v.lpn(1.0, 2.0, -10.0))
    clock.advance(0.1)
    router.poll(clock.now())
    s = router.vehicles[(index, 1)]
    assert s.mission_state() is None  # no origin yet
    s.set_origin(ORIGIN)
    assert s.mission_state() is None  # no home, and no GLOBAL_POSITION_INT to fall back on
    veh.send(v.home())
    clock.advance(0.1)
    router.poll(clock.now())
    pos, vel, heard = s.mission_state()
    offset = s.local_origin_in_mission_ned()
    np.testing.assert_array_equal(pos, np.array([1.0, 2.0, -10.0]) + offset)
    np.testing.assert_array_equal(vel, [0.5, -0.25, 0.125])
    assert heard == pytest.approx(0.1)
    assert s.altitude_above_home_m() == pytest.approx(10.0)
    pos[0] = 1e9  # arrays are the caller's
    assert s.mission_state()[0][0] != 1e9


def test_mission_state_falls_back_to_global_position():
    clock, router, index, veh = _pair()
    router.expect(index, 1)
    v = FakeVehicle(1)
    veh.send(v.hb() + v.gpi())
    clock.advance(0.1)
    router.poll(clock.now())
    s = router.vehicles[(index, 1)]
    s.set_origin(ORIGIN)
    pos, vel, _ = s.mission_state()
    assert vel.tolist() == [0.5, -0.25, 0.12]
    assert pos[2] == pytest.approx(-10.0, abs=1e-3)  # 10 m above the origin (curvature: mm)


def test_local_setter_keeps_the_old_attribute_meaning():
    clock = ManualClock()
    gcs, _ = memory_link_pair(clock)
    s = VehicleSession(5, gcs, None, MavCodec(255, 190))
    assert s.local is None and s.global_pos is None
    rec = LocalPosition(5, 1.0, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0))
    s.local = rec
    s.home = HomePosition(5, ORIGIN.lat_deg, ORIGIN.lon_deg, ORIGIN.alt_m, (0.0, 0.0, 0.0))
    s.set_origin(ORIGIN)
    assert s.local is rec
    np.testing.assert_allclose(s.mission_state()[0], [1.0, 2.0, 3.0], atol=1e-9)
    s.local = None
    assert s.local is None and s.mission_state() is None
    g = GlobalPosition(5, 1.0, ORIGIN.lat_deg, ORIGIN.lon_deg, ORIGIN.alt_m + 5, 5.0, (1.0, 0.0, 0.0), None)
    s.global_pos = g
    assert s.global_pos is g and s.altitude_above_home_m() == 5.0


def test_unexpected_systems_are_counted_not_obeyed():
    clock, router, index, veh = _pair()
    router.expect(index, 1)
    intruder = FakeVehicle(66)
    veh.send(intruder.hb() + intruder.lpn())
    veh.send(intruder.ack())
    clock.advance(0.1)
    assert router.poll(clock.now()) == []
    assert router.vehicles == {}
    assert router.unexpected_systems[(index, 66)] == 3


def test_each_peer_has_its_own_sequence_numbers():
    clock = ManualClock()
    router = FleetRouter()
    links = []
    for _ in range(2):
        gcs, veh = memory_link_pair(clock)
        index = router.add_link(gcs)
        router.expect(index, 1)  # the same system id on two links: two vehicles
        links.append((index, veh))
    for _, veh in links:
        veh.send(FakeVehicle(1).hb())
    clock.advance(0.1)
    router.poll(clock.now())
    assert len(router.vehicles) == 2
    a, b = (router.vehicles[(i, 1)] for i, _ in links)
    for _ in range(3):
        a.send_setpoint(Setpoint(vel_ned_m_s=(1.0, 0.0, 0.0)))
    a.send_heartbeat()
    b.send_setpoint(Setpoint(vel_ned_m_s=(0.0, 1.0, 0.0)))
    clock.advance(0.1)
    decoded = {}
    for index, veh in links:
        dec = MavCodec(1, 1)
        decoded[index] = [(m.get_type(), m.get_seq()) for d, _ in veh.recv() for m in dec.decode(d)]
    sp = "SET_POSITION_TARGET_LOCAL_NED"
    assert decoded[links[0][0]] == [(sp, 0), (sp, 1), (sp, 2), ("HEARTBEAT", 3)]
    assert decoded[links[1][0]] == [(sp, 0)]


def test_receive_is_bounded_per_link_and_per_poll():
    clock, router, index, veh = _pair(max_datagrams_per_link=50, max_datagrams_per_poll=80)
    gcs2, veh2 = memory_link_pair(clock)
    index2 = router.add_link(gcs2)
    router.expect(index, 1)
    router.expect(index2, 1)
    v1, v2 = FakeVehicle(1), FakeVehicle(1)
    for _ in range(200):
        veh.send(v1.lpn())
        veh2.send(v2.lpn())
    clock.advance(0.1)
    router.poll(clock.now())
    assert router.datagrams_received == 80
    router.poll(clock.now())
    assert router.datagrams_received == 160
    while router.poll(clock.now()) or router.datagrams_received < 400:
        pass
    assert router.datagrams_received == 400


@pytest.mark.network
def test_only_readable_udp_links_are_read_and_replies_go_to_the_sender():
    router = FleetRouter()
    links = [UdpLink(("127.0.0.1", 0)) for _ in range(40)]
    calls = [0] * len(links)

    class Counting:
        def __init__(self, inner: UdpLink, k: int) -> None:
            self.inner, self.k = inner, k

        def recv(self, n: int = 64):
            calls[self.k] += 1
            return self.inner.recv(n)

        def send(self, data, addr=None):
            self.inner.send(data, addr)

        def fileno(self):
            return self.inner.fileno()

        def close(self):
            self.inner.close()

    for k, link in enumerate(links):
        router.expect(router.add_link(Counting(link, k)), 1)
    vehicles = []
    try:
        for k in (3, 17, 29):
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.bind(("127.0.0.1", 0))
            sock.settimeout(2.0)
            sock.sendto(FakeVehicle(1).hb(), links[k].local_addr)
            vehicles.append((k, sock))
        got: set[int] = set()
        for _ in range(100):
            router.wait(0.05)
            got |= {links.index(s.link.inner) for s, _ in router.poll(0.0)}
            if len(got) == 3:
                break
        assert got == {3, 17, 29}
        assert all(calls[k] == 0 for k in range(len(links)) if k not in got)
        for k, _ in vehicles:
            router.vehicles[(k, 1)].send_setpoint(Setpoint(vel_ned_m_s=(float(k), 0.0, 0.0)))
        for k, sock in vehicles:
            (m,) = MavCodec(1, 1).decode(sock.recv(1000))
            assert m.vx == float(k)
    finally:
        for _, sock in vehicles:
            sock.close()
        router.close()


def test_stream_links_keep_partial_frames():
    class Stream:
        stream = True

        def __init__(self, inner: MemoryLink) -> None:
            self.inner = inner

        def send(self, data, addr=None):
            self.inner.send(data, addr)

        def recv(self, n: int = 64):
            return self.inner.recv(n)

        def fileno(self):
            return -1

        def close(self):
            self.inner.close()

    clock = ManualClock()
    gcs, veh = memory_link_pair(clock)
    assert not is_stream_link(gcs) and is_stream_link(Stream(gcs))
    router = FleetRouter()
    index = router.add_link(Stream(gcs))
    router.expect(index, 1)
    v = FakeVehicle(1)
    data = v.hb() + v.lpn(7.0)
    for i in range(0, len(data), 9):
        veh.send(data[i : i + 9])
    clock.advance(0.1)
    recs = router.poll(clock.now())
    s = router.vehicles[(index, 1)]
    assert isinstance(recs[0][1], Heartbeat) and s.local.pos_ned_m[0] == 7.0
    assert router.invalid_datagrams() == 0


def test_a_vehicle_that_moves_is_answered_at_its_new_address():
    router = FleetRouter()

    class TwoFaced:
        """One GCS link receiving from two addresses (the vehicle reconnected)."""

        def __init__(self) -> None:
            self.inbox: list[tuple[bytes, tuple[str, int]]] = []
            self.sent: list[tuple[bytes, tuple[str, int] | None]] = []

        def recv(self, n: int = 64):
            out, self.inbox = self.inbox[:n], self.inbox[n:]
            return out

        def send(self, data, addr=None):
            self.sent.append((data, addr))

        def fileno(self):
            return -1

        def close(self):
            pass

    link = TwoFaced()
    index = router.add_link(link)
    router.expect(index, 2)
    v = FakeVehicle(2)
    link.inbox.append((v.hb(), ("10.0.0.1", 5000)))
    router.poll(0.0)
    s = router.vehicles[(index, 2)]
    link.inbox.append((v.lpn(), ("10.0.0.1", 6000)))  # not a heartbeat: no move, dropped
    router.poll(0.1)
    assert s.addr == ("10.0.0.1", 5000) and s.local is None
    link.inbox.append((v.hb(), ("10.0.0.1", 6000)))  # the old address spoke 0.2 s ago: no move
    router.poll(0.2)
    assert s.addr == ("10.0.0.1", 5000)
    assert router.foreign_address_frames[(index, 2)] == 2
    link.inbox.append((v.hb(), ("10.0.0.1", 6000)))  # silent for move_after_s (2 s): moved
    router.poll(2.1)
    assert s.addr == ("10.0.0.1", 6000) and s.codec is router.codec_for(index, ("10.0.0.1", 6000))
    s.send_setpoint(Setpoint(vel_ned_m_s=(1.0, 0.0, 0.0)))
    assert link.sent[-1][1] == ("10.0.0.1", 6000)


def test_mission_states_equal_mission_state_row_by_row():
    from gcs_formation.mavlink.fleet_io import mission_states

    clock = ManualClock()
    gcs, _ = memory_link_pair(clock)
    sessions: list[VehicleSession | None] = []
    for k in range(6):
        s = VehicleSession(k + 1, gcs, None, MavCodec(255, 190))
        s.set_origin(ORIGIN)
        if k != 2:  # vehicle 3: global position only
            s.on_local_position_ned((1000, 1.0 * k, -2.0, -10.0 - k, 0.5, 0.25 * k, 0.0), 0.5 + k)
        if k not in (2, 3):  # vehicle 4: no home, so no offset for its local position
            s.home = HomePosition(
                k + 1, ORIGIN.lat_deg + 1e-5 * k, ORIGIN.lon_deg, ORIGIN.alt_m, (0.0, 0.5, 0.0)
            )
        if k in (2, 3):
            s.on_global_position_int(
                (900, -353632610 + 100 * k, 1491652300, 594000, 10000, 50, 0, -5, 65535), 0.25 + k
            )
        sessions.append(s)
    sessions.append(None)
    sessions.append(VehicleSession(99, gcs, None, MavCodec(255, 190)))  # never heard
    pos, vel, heard = mission_states(sessions)
    for r, s in enumerate(sessions):
        state = None if s is None else s.mission_state()
        if state is None:
            assert np.isnan(pos[r]).all() and np.isnan(vel[r]).all() and heard[r] == -math.inf
        else:
            np.testing.assert_array_equal(pos[r], state[0])
            np.testing.assert_array_equal(vel[r], state[1])
            assert heard[r] == state[2]


def test_mission_headings_are_the_global_positions_hdg():
    """GLOBAL_POSITION_INT's hdg [cdeg] as radians, the same as the session's own record;
    UINT16_MAX (unknown) and a vehicle without GLOBAL_POSITION_INT are NaN."""
    from gcs_formation.mavlink.fleet_io import mission_headings

    clock = ManualClock()
    gcs, _ = memory_link_pair(clock)
    sessions: list[VehicleSession | None] = []
    for k, hdg in enumerate((27000, 65535, None, 35999)):
        s = VehicleSession(k + 1, gcs, None, MavCodec(255, 190))
        if hdg is not None:
            s.on_global_position_int((900, -353632610, 1491652300, 594000, 10000, 50, 0, -5, hdg), 1.0 + k)
        sessions.append(s)
    sessions.append(None)
    yaw, at = mission_headings(sessions)
    expected = [sessions[0].global_pos.heading_rad, math.nan, math.nan]  # type: ignore[union-attr]
    np.testing.assert_allclose(yaw[:3], expected)
    assert yaw[0] == pytest.approx(1.5 * math.pi) and yaw[3] == pytest.approx(math.radians(359.99))
    assert math.isnan(yaw[4])
    assert at[0] == sessions[0].global_sampled_s and at[1] == at[2] == at[4] == -math.inf  # type: ignore[union-attr]


@pytest.mark.parametrize("with_accel, with_yaw", [(False, False), (True, False), (False, True), (True, True)])
def test_send_velocity_setpoints_equals_send_setpoint_per_vehicle(with_accel, with_yaw):
    from gcs_formation.mavlink.fleet_io import send_velocity_setpoints

    rng = np.random.default_rng(3)
    n = 7
    vel = rng.normal(size=(n, 3))
    acc = rng.normal(size=(n, 3)) if with_accel else None
    yaw = rng.normal(size=n) if with_yaw else None
    if acc is not None:
        acc[2] = np.nan  # a row without feed-forward (the fleet leader's)
        acc[4, 1] = np.nan  # partly NaN: sent as given
    if yaw is not None:
        yaw[3] = np.nan  # no yaw for that vehicle
        yaw[4] = np.inf  # nor for that one
        yaw[5] = -0.0

    def fleet():
        clock = ManualClock()
        gcs, veh = memory_link_pair(clock)
        shared = MavCodec(255, 190)  # vehicles 1 and 2 behind one peer: one sequence
        sessions: list[VehicleSession | None] = [
            VehicleSession(k + 1, gcs, ("mem", k), shared if k < 2 else MavCodec(255, 190)) for k in range(n)
        ]
        sessions[6] = None
        sessions[5].fast_path = False
        return sessions, veh

    got_sessions, got_link = fleet()
    want_sessions, want_link = fleet()
    for tick in range(3):  # the first tick builds the encoders
        send_velocity_setpoints(got_sessions, vel, acc, yaw, 1000 * tick)
        for r, s in enumerate(want_sessions):
            if s is None:
                continue
            a = None if acc is None or np.isnan(acc[r]).all() else tuple(acc[r].tolist())
            y = None if yaw is None or not np.isfinite(yaw[r]) else float(yaw[r])
            s.send_setpoint(
                Setpoint(vel_ned_m_s=tuple(vel[r].tolist()), accel_ff_ned_m_s2=a, yaw_rad=y), 1000 * tick
            )
    assert [d for d, _ in got_link.recv(1000)] == [d for d, _ in want_link.recv(1000)]
    assert [s.setpoints_sent for s in got_sessions if s] == [3] * (n - 1)


def test_a_flood_from_many_source_addresses_keeps_bounded_state_and_its_counts():
    class Inbox:
        def __init__(self) -> None:
            self.inbox: list[tuple[bytes, tuple[str, int]]] = []

        def recv(self, n: int = 64):
            out, self.inbox = self.inbox[:n], self.inbox[n:]
            return out

        def send(self, data, addr=None):
            pass

        def fileno(self):
            return -1

        def close(self):
            pass

    router = FleetRouter(max_peers=64)
    link = Inbox()
    index = router.add_link(link)
    router.expect(index, 1)
    link.inbox.append((FakeVehicle(1).hb(), ("10.0.0.1", 5000)))
    router.poll(0.0)
    vehicle_session = router.vehicles[(index, 1)]
    for port in range(1000):  # garbage from 1,000 spoofed senders
        link.inbox.append((b"\xfd\x09garbage" + bytes([port % 256]), ("10.9.9.9", 20000 + port)))
    while link.inbox:
        router.poll(0.1)
    assert len(router._codecs) <= 64 and router.peer_resets >= 15
    assert router.invalid_datagrams() >= 1000  # nothing forgotten from the counts
    assert router.vehicles[(index, 1)] is vehicle_session
    assert (index, ("10.0.0.1", 5000)) in router._codecs
