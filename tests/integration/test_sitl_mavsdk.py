"""Interop: MAVSDK 4.x (the native binding from PyPI) flies a px4-flavoured stub and
discovers an ardupilot-flavoured one, over UDP on 127.0.0.1 with --speedup.
"""

from __future__ import annotations

import asyncio
import math
import time

import pytest

from gcs_formation.geodesy import GeoPoint, geodetic_to_ned
from sitl_stub.launch import StubProcess, free_udp_port

mavsdk = pytest.importorskip("mavsdk")
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.offboard import OffboardAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402
from mavsdk.autopilot import Autopilot  # noqa: E402
from mavsdk.plugins.offboard import VelocityNedYaw  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode  # noqa: E402

pytestmark = pytest.mark.network
HOME = (47.397742, 8.545594, 488.0)
SPEEDUP = 3.0


def test_mavsdk_major_version_is_4():
    assert mavsdk.__version__.split(".")[0] == "4"


async def _first_valid_position(tel: TelemetryAsync, timeout_s: float):
    async def wait():
        async for p in tel.subscribe_position():
            if math.isfinite(p.latitude_deg) and math.isfinite(p.longitude_deg):
                return p
        return None

    return await asyncio.wait_for(wait(), timeout_s)


async def _fly_px4(port: int) -> dict:
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    out: dict = {}
    async with Mavsdk(cfg) as m:
        await m.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await m.first_autopilot(timeout_s=15.0)
        assert system is not None
        out["sysid"] = await system.get_system_id()
        tel, action, offboard = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
        start = await _first_valid_position(tel, 15.0)
        out["start"] = start

        async def ready():
            async for h in tel.subscribe_health():
                if h.is_global_position_ok and h.is_home_position_ok and h.is_armable:
                    return

        await asyncio.wait_for(ready(), 15.0)
        deadline = time.monotonic() + 15.0
        while True:  # PX4 refuses arming for about a second after boot: retry
            try:
                await action.arm()
                break
            except Exception:
                if time.monotonic() > deadline:
                    raise
                await asyncio.sleep(0.2)
        await action.takeoff()

        async def climbed():
            async for p in tel.subscribe_position():
                if p.relative_altitude_m > 2.0:
                    return p

        await asyncio.wait_for(climbed(), 30.0)
        await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        await asyncio.sleep(1.5 / SPEEDUP)  # setpoints streaming (MAVSDK resends at 20 Hz)
        await offboard.start()
        await offboard.set_velocity_ned(VelocityNedYaw(1.0, 0.5, 0.0, 0.0))
        await asyncio.sleep(10.0 / SPEEDUP)  # ~4 time constants of the SIH-like lag
        out["pv"] = await tel.position_velocity_ned()
        out["end"] = await tel.position()
        out["armed"] = await tel.armed()
        out["mode"] = FlightMode(await tel.flight_mode()).name
        await offboard.stop()
    return out


def test_mavsdk_flies_px4_stub_offboard_velocity():
    port = free_udp_port()
    stub = StubProcess(
        [
            "--vehicles",
            "1",
            "--autopilot",
            "px4",
            "--gcs",
            f"127.0.0.1:{port}",
            "--vehicle-port",
            "0",
            "--speedup",
            str(SPEEDUP),
            "--seed",
            "4",
            "--home",
            ",".join(map(str, HOME)),
        ]
    )
    try:
        out = asyncio.run(asyncio.wait_for(_fly_px4(port), 120))
    finally:
        assert stub.stop() == 0
    assert out["sysid"] == 1 and out["armed"]
    assert out["mode"] == "OFFBOARD"
    assert out["start"].latitude_deg == pytest.approx(HOME[0], abs=1e-6)
    v = out["pv"].velocity
    assert (v.north_m_s, v.east_m_s) == pytest.approx((1.0, 0.5), abs=0.1)
    home = GeoPoint(*HOME)
    n, e, _ = geodetic_to_ned(GeoPoint(out["end"].latitude_deg, out["end"].longitude_deg, HOME[2]), home)
    assert n > 3.0 and e > 1.5  # it moved North-East as commanded


async def _discover_ardupilot(port: int) -> dict:
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as m:
        await m.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await m.first_autopilot(timeout_s=15.0)
        assert system is not None
        tel = TelemetryAsync(system)
        # ArduCopter streams nothing until asked: MAVSDK asks with SET_MESSAGE_INTERVAL
        await tel.set_rate_position(5.0)
        pos = await _first_valid_position(tel, 20.0)
        return {
            "sysid": await system.get_system_id(),
            "type": Autopilot(await system.autopilot_type()).name,
            "pos": pos,
        }


def test_mavsdk_discovers_ardupilot_stub_and_reads_telemetry():
    port = free_udp_port()
    stub = StubProcess(
        [
            "--vehicles",
            "1",
            "--gcs",
            f"127.0.0.1:{port}",
            "--speedup",
            str(SPEEDUP),
            "--warmup",
            "2",
            "--home",
            ",".join(map(str, HOME)),
        ]
    )
    try:
        out = asyncio.run(asyncio.wait_for(_discover_ardupilot(port), 60))
    finally:
        assert stub.stop() == 0
    assert out["sysid"] == 1
    assert out["type"] == "ARDUPILOT"
    assert out["pos"].latitude_deg == pytest.approx(HOME[0], abs=1e-6)
    assert out["pos"].absolute_altitude_m == pytest.approx(HOME[2], abs=0.5)
