"""Interop: a pymavlink ``mavutil`` client flies the stub over real UDP on 127.0.0.1.

The script of the issue: wait for HEARTBEAT, GUIDED, arm, takeoff to 10 m, stream velocity
(type_mask 3527) at 10 Hz of simulated time; LOCAL_POSITION_NED velocity must match the
command within 0.05 m/s after the lag. Time is scaled with --speedup.
"""

from __future__ import annotations

import time

import pytest

from sitl_stub.launch import StubProcess, free_udp_port

mavutil = pytest.importorskip("pymavlink.mavutil")

pytestmark = pytest.mark.network
SPEEDUP = 5.0


def _recv(conn, kind, deadline, cond=lambda m: True):
    while time.monotonic() < deadline:
        m = conn.recv_match(type=kind, blocking=True, timeout=0.2)
        if m is not None and cond(m):
            return m
    raise AssertionError(f"no {kind} before the deadline")


def _command(conn, cmd, *params, deadline, sysid=1):
    """COMMAND_LONG retried until ACCEPTED; returns the list of results seen."""
    p = [*params, *([0.0] * (7 - len(params)))]
    results = []
    while time.monotonic() < deadline:
        conn.mav.command_long_send(sysid, 1, cmd, 0, *p)
        ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.5)
        if ack is None or ack.command != cmd:
            continue
        results.append(ack.result)
        if ack.result == 0:
            return results
        time.sleep(0.1)
    raise AssertionError(f"command {cmd} never accepted: {results}")


def test_pymavlink_guided_takeoff_and_velocity():
    port = free_udp_port()
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
    stub = StubProcess(
        [
            "--vehicles",
            "1",
            "--gcs",
            f"127.0.0.1:{port}",
            "--speedup",
            str(SPEEDUP),
            "--warmup",
            "4",
            "--seed",
            "3",
            "--duration",
            "400",
        ]
    )
    try:
        deadline = time.monotonic() + 60
        hb = conn.wait_heartbeat(timeout=10)
        assert hb is not None and hb.autopilot == 3 and hb.type == 2
        assert conn.target_system == 1
        # 10 Hz of simulated time
        _command(conn, 511, 32, 100_000, deadline=deadline)
        _command(conn, 511, 33, 100_000, deadline=deadline)
        # GUIDED is refused until the EKF has a position, then accepted
        results = _command(conn, 176, 1, 4, deadline=deadline)
        _recv(conn, "HEARTBEAT", deadline, lambda m: m.custom_mode == 4)
        results = _command(conn, 400, 1, deadline=deadline)
        assert results[-1] == 0
        hb = _recv(conn, "HEARTBEAT", deadline, lambda m: m.base_mode & 128)
        _command(conn, 22, 0, 0, 0, 0, 0, 0, 10.0, deadline=deadline)
        _recv(conn, "GLOBAL_POSITION_INT", deadline, lambda m: m.relative_alt > 9500)
        cmd = (1.5, -0.8, 0.0)
        period = 0.1 / SPEEDUP
        t_start = time.monotonic()
        next_send = t_start
        last = None
        while time.monotonic() - t_start < 8.0 / SPEEDUP * 1.0 + 6.0 / SPEEDUP:
            now = time.monotonic()
            if now >= next_send:
                conn.mav.set_position_target_local_ned_send(0, 1, 1, 1, 3527, 0, 0, 0, *cmd, 0, 0, 0, 0, 0)
                next_send += period
            m = conn.recv_match(
                type="LOCAL_POSITION_NED", blocking=True, timeout=max(0.0, next_send - time.monotonic())
            )
            if m is not None:
                last = m
        assert last is not None
        assert abs(last.vx - cmd[0]) < 0.05
        assert abs(last.vy - cmd[1]) < 0.05
        assert abs(last.vz - cmd[2]) < 0.05
        assert -last.z > 9.0  # still at altitude, in its own local frame
    finally:
        assert stub.stop() == 0
        conn.close()


def test_three_vehicles_each_on_its_own_port_and_speedup():
    ports = [free_udp_port() for _ in range(3)]
    conns = [mavutil.mavlink_connection(f"udpin:127.0.0.1:{p}", source_system=255) for p in ports]
    speedup = 4.0
    stub = StubProcess(
        ["--vehicles", "3", "--gcs", ",".join(f"127.0.0.1:{p}" for p in ports), "--speedup", str(speedup)]
    )
    try:
        for k, conn in enumerate(conns, start=1):
            hb = conn.wait_heartbeat(timeout=10)
            assert hb is not None and hb.get_srcSystem() == k
        conn = conns[1]
        t0 = time.monotonic()
        first = None
        n = 0
        while time.monotonic() - t0 < 2.0:
            m = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if m is not None:
                first = first or time.monotonic()
                n += 1
        rate = (n - 1) / (time.monotonic() - first)
        assert rate == pytest.approx(speedup, rel=0.25)  # 1 Hz of simulated time
    finally:
        assert stub.stop() == 0
        for c in conns:
            c.close()
