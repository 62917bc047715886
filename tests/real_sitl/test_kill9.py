"""``kill -9`` of ``fly`` mid-formation on real firmware: every vehicle stops by its own
timeout (ArduCopter GUID_TIMEOUT, PX4 COM_OF_LOSS_T), observed on a second link.

The test starts the SITL instances itself (so they outlive ``fly``, as real vehicles do),
and flies them with ``fly --connect`` as a user with their own SITL would. The observer is
pymavlink, talking to each ArduCopter on its SERIAL1 and to PX4 on its GCS link (UDP 14550).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import subprocess
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from flyproc import first_event, fly_command, wait_for
from helpers import ROOT
from pymavlink import mavutil
from realsitl import mission_file

from gcs_formation.mission.loader import load_mission
from gcs_formation.simulators import ardupilot_sitl, px4_sitl
from gcs_formation.simulators.base import SimulatorRun

AP_SPEEDUP, PX4_SPEEDUP = 5.0, 1.0  # as the other real-SITL tests (PX4: see test_px4.py)
KILL_AT_MISSION_S = 15.0
COPTER_GUIDED = 4
PX4_HOLD = (4 << 16) | (3 << 24)
ARMED = 128


def _free(run: SimulatorRun) -> dict[int, int]:
    """Close the links the launcher bound (``fly --connect`` and the observer bind them
    again); their ports by vehicle."""
    ports = {v: link.local_addr[1] for v, link in run.links.items()}
    for link in [*run.links.values(), *run.observer_links.values()]:
        link.close()
    return ports


def _fly_connect(
    tmp_path: Path, mission: Path, ports: dict[int, int], speedup: float
) -> tuple[subprocess.Popen[bytes], Path]:
    out = tmp_path / "out"
    args = ["fly", str(mission), "--speedup", f"{speedup:g}", "--quiet", "--no-plots", "--out", str(out)]
    for vid, port in ports.items():
        args += ["--connect", f"{vid}=udpin:127.0.0.1:{port}"]
    with (tmp_path / "fly.log").open("wb") as log:
        proc = subprocess.Popen(
            fly_command(*args),
            cwd=ROOT,
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
        )
    return proc, out


def _kill_mid_formation(proc: subprocess.Popen[bytes], out: Path, speedup: float) -> float:
    """Wait for KILL_AT_MISSION_S of formation, then kill -9; the wall time of the kill."""
    events = out / "events.jsonl"
    form = wait_for("formation_start", lambda: first_event(events, "formation_start"), 300.0, proc)
    wait_for("mid-formation", lambda: time.time() >= form["wall"] + KILL_AT_MISSION_S / speedup, 60.0, proc)
    killed = time.time()
    os.killpg(proc.pid, signal.SIGKILL)
    assert proc.wait(timeout=10) == -signal.SIGKILL
    return killed


def _watch(conns: dict[int, Any], until_s: float, request: Any = None) -> dict[int, list[tuple]]:
    """(wall, speed [m/s], custom_mode, armed, x, y, z [m], time_boot [s]) per system id
    from LOCAL_POSITION_NED and HEARTBEAT, read from every connection (system id ->
    pymavlink connection; several ids may share one) until wall time ``until_s``;
    ``request(conn, sysid)`` once a second."""
    seen: dict[int, list[tuple]] = {s: [] for s in conns}
    modes: dict[int, tuple[int, bool]] = {}
    next_request = 0.0
    unique = list({id(c): c for c in conns.values()}.values())
    while time.time() < until_s:
        if request is not None and time.monotonic() >= next_request:
            for sysid, conn in conns.items():
                request(conn, sysid)
            next_request = time.monotonic() + 1.0
        got = False
        for conn in unique:
            m = conn.recv_match(type=["LOCAL_POSITION_NED", "HEARTBEAT"], blocking=False)
            if m is None or m.get_srcSystem() not in seen or m.get_srcComponent() != 1:
                continue
            got = True
            sysid = m.get_srcSystem()
            if m.get_type() == "HEARTBEAT":
                modes[sysid] = (m.custom_mode, bool(m.base_mode & ARMED))
            elif sysid in modes:
                speed = math.sqrt(m.vx**2 + m.vy**2 + m.vz**2)
                seen[sysid].append((time.time(), speed, *modes[sysid], m.x, m.y, m.z, m.time_boot_ms * 1e-3))
        if not got:
            time.sleep(0.002)
    return seen


def _stopped_after_s(samples: list[tuple], killed: float) -> float | None:
    """Vehicle seconds (its time_boot_ms) from the kill to the first report under 0.2 m/s
    after which it stays so. Its own time, not wall time x speed-up: a SITL on a busy host
    runs slower than asked (CI: 11.8 "vehicle" s by the wall for a 3 s timeout)."""
    after_kill = [s for s in samples if s[0] >= killed]
    if not after_kill:
        return None
    still = None
    for _, speed, *_, boot_s in after_kill:
        still = (still or boot_s) if speed < 0.2 else None
    return None if still is None else still - after_kill[0][-1]


def test_arducopter_vehicles_brake_by_guid_timeout(arducopter: Path, tmp_path: Path) -> None:
    path = mission_file(tmp_path, "diamond")
    mission = load_mission(path)
    run = ardupilot_sitl.start(mission, tmp_path / "sitl", AP_SPEEDUP, binary=arducopter, observer=True)
    proc = None
    conns: list[Any] = []
    try:
        observer_ports = run.info["observer_ports"]
        ports = _free(run)
        # bound again at once: a port left free for the whole flight was once taken by
        # another socket (EADDRINUSE after the kill)
        by_sysid = {}
        for vid, port in observer_ports.items():
            conn = mavutil.mavlink_connection(
                f"udpin:127.0.0.1:{port}", source_system=254, source_component=190, dialect="ardupilotmega"
            )
            conns.append(conn)
            by_sysid[mission.vehicles[mission.vehicle_ids.index(vid)].mavlink_system_id] = conn
        proc, out = _fly_connect(tmp_path, path, ports, AP_SPEEDUP)
        killed = _kill_mid_formation(proc, out, AP_SPEEDUP)
        for conn in conns:  # what queued before the kill would be stamped after it
            while conn.recv_match(blocking=False) is not None:
                pass

        def ask(c: Any, sysid: int) -> None:  # SERIAL1 streams only what is asked of it
            c.mav.heartbeat_send(6, 8, 0, 0, 4)
            c.mav.command_long_send(sysid, 1, 511, 0, 32, 1e5, 0, 0, 0, 0, 0)

        guid_timeout_s = 3.0  # ArduCopter's default
        seen = _watch(by_sysid, killed + (guid_timeout_s + 8.0) / AP_SPEEDUP + 3.0, ask)
        for sysid, samples in seen.items():
            assert samples, f"vehicle {sysid} never answered on its observer link"
            after = _stopped_after_s(samples, killed)
            assert after is not None, f"vehicle {sysid} still moving: {samples[-3:]}"
            # not before its timeout (no command stopped it), and within timeout + braking
            print(f"\nArduCopter vehicle {sysid} after kill -9: still after {after:.1f} s of its time")
            assert 0.5 * guid_timeout_s <= after <= guid_timeout_s + 6.0, after
            assert samples[-1][2] == COPTER_GUIDED and samples[-1][3], samples[-1]  # its own timeout
    finally:
        for conn in conns:
            conn.close()
        if proc is not None and proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
        run.stop()


def test_px4_vehicles_hold_by_offboard_loss(px4: Path, tmp_path: Path) -> None:
    path = mission_file(tmp_path, "diamond")
    mission = load_mission(path)
    try:  # the observer hears every PX4 instance's GCS link on 14550
        conn = mavutil.mavlink_connection("udpin:127.0.0.1:14550", source_system=254, source_component=190)
    except OSError as exc:
        pytest.skip(f"UDP 14550 (PX4's GCS link) is busy here: {exc}")
    run = px4_sitl.start(mission, tmp_path / "sitl", PX4_SPEEDUP, binary=px4)
    proc = None
    try:
        ports = _free(run)
        proc, out = _fly_connect(tmp_path, path, ports, PX4_SPEEDUP)
        killed = _kill_mid_formation(proc, out, PX4_SPEEDUP)
        # COM_OF_LOSS_T: 1 s (PX4's start-up script makes it 1 s x PX4_SIM_SPEED_FACTOR)
        loss_s = 1.0 * PX4_SPEEDUP
        watch_s = 20.0
        seen = _watch({v.mavlink_system_id: conn for v in mission.vehicles}, killed + watch_s)
        (tmp_path / "watch.json").write_text(json.dumps({"killed": killed, "samples": seen}))
        for sysid, samples in seen.items():
            assert samples, f"vehicle {sysid} not heard on the GCS link"
            holding = [s for s in samples if s[2] == PX4_HOLD and s[3]]
            assert holding, f"vehicle {sysid} never switched to Hold: {samples[-1]}"
            switched = holding[0][0] - killed
            assert 0.5 * loss_s / PX4_SPEEDUP <= switched <= loss_s / PX4_SPEEDUP + 3.0, switched
            # Hold brakes from formation speed (1 m/s), then holds a point. PX4 SIH reports
            # 0.1-0.55 m/s in LOCAL_POSITION_NED meanwhile, while its position moves under
            # 1.3 m in 15 s: held is judged by position, not by the reported speed
            braked = [s for s in holding if s[0] >= holding[0][0] + 3.0]
            assert braked, f"vehicle {sysid}: Hold lasted under 3 s"
            north, east = np.array([s[4] for s in braked]), np.array([s[5] for s in braked])
            wander_m = float(np.hypot(north - north[0], east - east[0]).max())
            print(
                f"\nPX4 vehicle {sysid} after kill -9: Hold after {switched:.2f} s, then within "
                f"{wander_m:.2f} m of where it braked for {watch_s - switched - 3.0:.0f} s"
            )
            assert wander_m <= 3.0, wander_m  # a vehicle flying on would be 10+ m away
    finally:
        conn.close()
        if proc is not None and proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
        run.stop()


pytestmark = [pytest.mark.real_sitl]
