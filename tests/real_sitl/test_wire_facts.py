"""The stub against the real thing, on the wire: the same probe, the same facts.

One real instance (ArduCopter 4.7 SITL, PX4 SIH) and one stub vehicle of the same flavour
are each probed by ``bench/wire_probe.py`` (plain pymavlink, as a GCS would): heartbeat at
boot, what streams unasked, how a SET_MESSAGE_INTERVAL is answered, when a position first
comes, the SYS_STATUS sensor bits (what MAVProxy turns into "fence breach" and the like) and
the answer to a 1 m/s velocity step. Where the stub and the firmware differ, the stub is
fixed (sitl_stub/vehicle_ardupilot.py, vehicle_px4.py, vehicle_telemetry.py, params.py) and
the fact is asserted here. Mode names are read with pymavlink's own tables, not ours.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from helpers import ROOT
from pymavlink import mavutil

from sitl_stub.launch import free_udp_port

PROBE = ROOT / "bench" / "wire_probe.py"
AP_SPEEDUP = 5.0
PX4_STUB_SPEEDUP = 1.0  # PX4 SIH runs on wall time


def _probe(port: int, sysid: int, log: Path) -> dict[str, Any]:
    done = subprocess.run(
        [sys.executable, str(PROBE), "--listen", f"udpin:127.0.0.1:{port}", "--sysid", str(sysid), "--fly"],
        capture_output=True,
        text=True,
        timeout=400,
        cwd=ROOT,
    )
    log.write_text(done.stdout + done.stderr)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "not seen within" not in done.stderr, done.stderr
    return json.loads(done.stdout)


def _stop(proc: subprocess.Popen[bytes], sig: int = signal.SIGTERM) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, sig)
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)


def _stub_facts(tmp_path: Path, autopilot: str, speedup: float) -> dict[str, Any]:
    port = free_udp_port()
    with (tmp_path / f"stub-{autopilot}.log").open("wb") as log:
        stub = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "sitl_stub",
                "--vehicles",
                "1",
                "--autopilot",
                autopilot,
                "--speedup",
                f"{speedup:g}",
                "--gcs",
                f"127.0.0.1:{port}",
                "--vehicle-port",
                "0",
                "--duration",
                "600",
            ],
            cwd=ROOT,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    try:
        return _probe(port, 1, tmp_path / f"probe-stub-{autopilot}.log")
    finally:
        _stop(stub)


@pytest.fixture(scope="module")
def arducopter_facts(arducopter: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    tmp = tmp_path_factory.mktemp("wire-ap")
    port = free_udp_port()
    parm = arducopter.parent / "copter.parm"
    with (tmp / "arducopter.log").open("wb") as log:
        ap = subprocess.Popen(
            [
                str(arducopter),
                "--model",
                "+",
                "--speedup",
                f"{AP_SPEEDUP:g}",
                "--defaults",
                str(parm),
                "-I",
                "9",
                "--wipe",
                "--sysid",
                "1",
                "--home",
                "-35.363261,149.165230,584,0",
                "--serial0",
                f"udpclient:127.0.0.1:{port}",
                "--serial1",
                "none",
                "--serial2",
                "none",
            ],
            cwd=tmp,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    try:
        real = _probe(port, 1, tmp / "probe-real.log")
    finally:
        _stop(ap)
    return {"real": real, "stub": _stub_facts(tmp, "ardupilot", AP_SPEEDUP)}


@pytest.fixture(scope="module")
def px4_facts(px4: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    tmp = tmp_path_factory.mktemp("wire-px4")
    instance = 9  # API link 14549, lock file /tmp/px4_lock-9
    env = {
        **os.environ,
        "PX4_SYS_AUTOSTART": "10040",
        "PX4_SIMULATOR": "sihsim",
        "PX4_SIM_MODEL": "sihsim_quadx",
        "HEADLESS": "1",
        "PX4_PARAM_SDLOG_MODE": "-1",
        "PX4_HOME_LAT": "47.397742",
        "PX4_HOME_LON": "8.545594",
        "PX4_HOME_ALT": "488",
    }
    Path(f"/tmp/px4_lock-{instance}").unlink(missing_ok=True)
    with (tmp / "px4.log").open("wb") as log:
        proc = subprocess.Popen(
            [str(px4), "-i", str(instance), "-d", str(px4.parent.parent / "etc")],
            cwd=tmp,
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    try:
        real = _probe(14540 + instance, instance + 1, tmp / "probe-real.log")
    finally:
        _stop(proc, signal.SIGINT)  # PX4's clean stop
        Path(f"/tmp/px4_lock-{instance}").unlink(missing_ok=True)
    return {"real": real, "stub": _stub_facts(tmp, "px4", PX4_STUB_SPEEDUP)}


def test_arducopter_boot_heartbeat_and_mode_by_pymavlinks_table(arducopter_facts: dict[str, Any]) -> None:
    real, stub = arducopter_facts["real"], arducopter_facts["stub"]
    # GUIDED_ENABLED (8) says whether its horizontal position controller is active
    # (ArduCopter's GCS_MAVLink_Copter.cpp), which at boot in STABILIZE varied: 81 and 89 seen
    guided_enabled = 8
    assert {**stub["heartbeat"], "base_mode": stub["heartbeat"]["base_mode"] & ~guided_enabled} == {
        **real["heartbeat"],
        "base_mode": real["heartbeat"]["base_mode"] & ~guided_enabled,
    }
    assert mavutil.mode_mapping_acm[real["heartbeat"]["custom_mode"]] == "STABILIZE"  # number -> name


def test_arducopter_streams_nothing_positional_until_asked(arducopter_facts: dict[str, Any]) -> None:
    real, stub = arducopter_facts["real"], arducopter_facts["stub"]
    assert set(stub["unasked"]) <= set(real["unasked"]) <= {"HEARTBEAT", "STATUSTEXT", "TIMESYNC"}
    assert stub["interval_ack"] == real["interval_ack"] == [[511, 0]]  # one ACK id for every request


def test_arducopter_reports_no_position_for_about_40_s(arducopter_facts: dict[str, Any]) -> None:
    """ArduCopter 4.7: LOCAL_POSITION_NED first at 42.5 s of boot (asked for at ~20 s)."""
    real, stub = arducopter_facts["real"], arducopter_facts["stub"]
    assert 35.0 <= real["position_after_s"] <= 50.0
    assert 35.0 <= stub["position_after_s"] <= 50.0


def test_arducopter_sys_status_bits_and_no_fence_breach(arducopter_facts: dict[str, Any]) -> None:
    real, stub = arducopter_facts["real"], arducopter_facts["stub"]
    fence = 0x100000
    for facts in (real, stub):
        # its GPS and pre-arm check bits may still be unhealthy as the first position comes
        # (seen once in the tier); the probe reads the bits once none is, within 30 s wall
        assert facts["healthy_after_s"] is not None
        assert facts["healthy_after_s"] <= facts["position_after_s"] + 20.0
        bits = facts["sys_status"]
        assert bits["unhealthy"] == []  # MAVProxy: no "fence breach", no bad sensor
        assert bits["present"] & fence and not bits["enabled"] & fence and bits["health"] & fence
    assert stub["sys_status"]["present"] == real["sys_status"]["present"]
    assert stub["sys_status"]["enabled"] == real["sys_status"]["enabled"]  # in STABILIZE, disarmed


def test_arducopter_velocity_step_response(arducopter_facts: dict[str, Any]) -> None:
    """GUIDED, 1 m/s North from a hover: 63 % after 0.9 s, 95 % after 1.6 s (vehicle time)."""
    real, stub = arducopter_facts["real"]["velocity_step"], arducopter_facts["stub"]["velocity_step"]
    assert abs(stub["t95_s"] - real["t95_s"]) <= 0.5, (stub, real)
    assert abs(stub["t63_s"] - real["t63_s"]) <= 0.5, (stub, real)
    assert real["v_after_5_s"] == pytest.approx(1.0, abs=0.03)


def test_px4_boot_heartbeat_mode_by_pymavlinks_table(px4_facts: dict[str, Any]) -> None:
    real, stub = px4_facts["real"], px4_facts["stub"]
    assert stub["heartbeat"] == real["heartbeat"]
    hb = real["heartbeat"]
    assert mavutil.interpret_px4_mode(hb["base_mode"], hb["custom_mode"]) == "LOITER"  # Hold, at boot
    assert (hb["base_mode"], (hb["custom_mode"] >> 16) & 0xFF, hb["custom_mode"] >> 24) == mavutil.px4_map[
        "LOITER"
    ]


def test_px4_streams_positions_unasked_and_soon(px4_facts: dict[str, Any]) -> None:
    real, stub = px4_facts["real"], px4_facts["stub"]
    needed = {"HEARTBEAT", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "SYS_STATUS", "EXTENDED_SYS_STATE"}
    assert needed <= set(real["unasked"]) and needed <= set(stub["unasked"])
    assert set(stub["unasked"]) <= set(real["unasked"])
    assert stub["interval_ack"] == real["interval_ack"] == [[511, 0]]
    assert real["position_after_s"] <= 10.0 and stub["position_after_s"] <= 10.0
    # XY position control was reported unhealthy at ~5 s of boot in one run of two, then healthy
    assert set(real["sys_status"]["unhealthy"]) <= {"MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL"}
    assert stub["sys_status"]["unhealthy"] == []
    for key in ("present", "enabled"):
        assert stub["sys_status"][key] == real["sys_status"][key], key
    # Health bits that follow the boot: XY position control (above) and the pre-arm check,
    # whose health bit PX4 sets only once its pre-arm checks pass (clear at ~4 s of boot in
    # one run of three; it is neither enabled nor counted as unhealthy)
    mav = mavutil.mavlink
    booting = mav.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | mav.MAV_SYS_STATUS_PREARM_CHECK
    assert stub["sys_status"]["health"] | booting == real["sys_status"]["health"] | booting


def test_px4_velocity_step_response(px4_facts: dict[str, Any]) -> None:
    """OFFBOARD, 1 m/s North: SIH's quad gets most of the way fast and the rest slowly
    (real: 63 % after ~1 s, 88 % after 5 s, 95 % only after ~13 s)."""
    real, stub = px4_facts["real"]["velocity_step"], px4_facts["stub"]["velocity_step"]
    assert stub["v_after_5_s"] == pytest.approx(real["v_after_5_s"], abs=0.05), (stub, real)
    assert real["t95_s"] is None or real["t95_s"] >= 5.0
