"""Nothing lost: ``kill -9`` of ``gcs-formation fly`` mid-formation.

The issue: "timeseries, events and tlog are flushed at least once per second and on every
failsafe; after ``kill -9`` of the orchestrator mid-flight, the logs are readable up to the
kill and the stubbed vehicles stop through their autopilot timeout."

The README quick start is started as a user types it (its own process group, so the kill
reaches the orchestrator only); the embedded stub runs in its own session and outlives it,
as a real SITL or vehicle would. Every wait polls files or sockets against a deadline.
"""

from __future__ import annotations

import json
import math
import os
import signal
import struct
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from flyproc import (
    end_fly,
    first_event,
    is_our_stub,
    last_csv_time_s,
    start_quick_start,
    wait_for,
)
from helpers import MISSIONS, ROOT
from pymavlink import mavutil

from gcs_formation.mission.loader import load_mission
from gcs_formation.orchestrator.fly import FLUSH_PERIOD_S
from gcs_formation.outputs import TIMESERIES_COLUMNS

pytestmark = [pytest.mark.network, pytest.mark.slow]

COPTER_GUIDED = 4
MAV_MODE_FLAG_SAFETY_ARMED = 128
KILL_AFTER_MISSION_S = 10.0  # mission time in timeseries.csv before the kill [s]
COVERAGE_WALL_S = 2.0  # the logs reach to within this much wall time of the kill [s]


def tlog_records(path: Path) -> list[tuple[int, bytes]]:
    """(timestamp [us], frame) of every record, walked by the frame lengths; fails on a
    torn record (a stamp without its whole frame)."""
    data = path.read_bytes()
    out, off = [], 0
    while off < len(data):
        assert len(data) - off >= 8 + 3, f"torn tlog record at byte {off} of {len(data)}"
        (stamp,) = struct.unpack_from(">Q", data, off)
        stx, plen = data[off + 8], data[off + 9]
        if stx == 0xFD:
            size = 12 + plen + (13 if data[off + 10] & 0x01 else 0)
        else:
            assert stx == 0xFE, f"tlog record at byte {off} is not a MAVLink frame (0x{stx:02x})"
            size = 8 + plen
        assert off + 8 + size <= len(data), f"torn tlog record at byte {off} of {len(data)}"
        out.append((stamp, data[off + 8 : off + 8 + size]))
        off += 8 + size
    return out


def test_kill9_mid_formation_logs_readable_and_vehicles_stop_by_their_own_timeout(tmp_path: Path) -> None:
    mission = load_mission(MISSIONS / "diamond.yaml")
    speedup = mission.flight.speedup
    n = len(mission.vehicles)
    started = time.monotonic()
    proc, out = start_quick_start(tmp_path, ROOT)
    sim: dict[str, Any] | None = None
    conn: Any = None
    try:
        events_path, csv_path, tlog_path = out / "events.jsonl", out / "timeseries.csv", out / "flight.tlog"
        sim = wait_for("simulator_started", lambda: first_event(events_path, "simulator_started"), 20.0, proc)
        form = wait_for("formation_start", lambda: first_event(events_path, "formation_start"), 60.0, proc)
        wait_for(
            f"{KILL_AFTER_MISSION_S:g} s of timeseries",
            lambda: last_csv_time_s(csv_path) >= KILL_AFTER_MISSION_S,
            30.0,
            proc,
        )
        # Worst case for the logs: kill just before the next flush, not right after one.
        # A flush shows as timeseries.csv growing; aim 90 % of a flush period after one.
        size = csv_path.stat().st_size
        grew = wait_for(
            "a flush of timeseries.csv",
            lambda: csv_path.stat().st_size != size and time.time(),
            5.0,
            proc,
            poll_s=0.005,
        )
        wait_for(
            "the moment to kill", lambda: time.time() >= grew + 0.9 * FLUSH_PERIOD_S, 5.0, proc, poll_s=0.005
        )
        assert proc.poll() is None
        kill_wall = time.time()
        os.kill(proc.pid, signal.SIGKILL)
        assert proc.wait(timeout=10) == -signal.SIGKILL
        # mission time at the kill, from the formation_start stamp and the speed-up [s]
        t_kill = (kill_wall - form["wall"]) * speedup

        # ---- events.jsonl: every line parses (a crash leaves whole lines only, see logs.py)
        text = events_path.read_text(encoding="utf-8")
        assert text.endswith("\n"), "torn last line in events.jsonl"
        events = [json.loads(line) for line in text.splitlines()]
        assert events[-1]["wall"] <= kill_wall
        assert not any(e["event"] in ("formation_end", "end") for e in events)

        # ---- timeseries.csv: header, whole samples (all vehicles) up to ~the kill
        text = csv_path.read_text(encoding="utf-8")
        assert text.endswith("\n"), "torn last row in timeseries.csv"
        lines = text.splitlines()
        assert lines[0] == ",".join(TIMESERIES_COLUMNS)
        table = np.array([[float(x) for x in ln.split(",")] for ln in lines[1:]])
        assert table.shape[1] == len(TIMESERIES_COLUMNS) and np.isfinite(table).all()
        assert table.shape[0] % n == 0, "a sample with only some of its vehicles"
        samples = table.reshape(-1, n, table.shape[1])
        assert (samples[:, :, 1] == np.asarray(mission.vehicle_ids)[None, :]).all()
        t = samples[:, 0, 0]
        period = mission.outputs.timeseries_period_s
        np.testing.assert_allclose(np.diff(t), period, atol=1e-3)  # the final file's sampling
        assert t[0] == 0.0
        csv_gap_s = t_kill - t[-1]
        assert csv_gap_s <= COVERAGE_WALL_S * speedup, (t_kill, t[-1])
        speeds = np.linalg.norm(samples[-1, :, 5:8], axis=1)  # the fleet was moving when killed
        assert (speeds > 0.5).all(), speeds

        # ---- flight.tlog: whole records to the end, pymavlink reads all of them
        records = tlog_records(tlog_path)
        tlog_gap_s = kill_wall - records[-1][0] / 1e6
        assert 0.0 <= tlog_gap_s <= COVERAGE_WALL_S, tlog_gap_s
        reader = mavutil.mavlink_connection(str(tlog_path), dialect="ardupilotmega")
        read = 0
        last = None
        while (m := reader.recv_match()) is not None:
            if m.get_type() != "BAD_DATA":
                read += 1
                last = m
        assert read == len(records)
        assert last is not None and abs(last._timestamp - records[-1][0] / 1e6) < 1e-3
        # we were streaming setpoints (SET_POSITION_TARGET_LOCAL_NED, id 84) up to the end
        assert any(f[7] | f[8] << 8 | f[9] << 16 == 84 for _, f in records[-50:])

        # ---- the orphaned stub: talk to vehicle 2 as a new GCS; it stops by GUID_TIMEOUT
        assert sim is not None and is_our_stub(int(sim["pid"]), sim["ports"]), (
            "the embedded stub died with the orchestrator"
        )
        portmap = next(
            json.loads(ln[len("PORTMAP ") :])
            for ln in (out / "stub.log").read_text().splitlines()
            if ln.startswith("PORTMAP ")
        )
        host, _, port = next(r["vehicle"] for r in portmap if r["sysid"] == 2).rpartition(":")
        assert host == "127.0.0.1"
        conn = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{port}", source_system=254, source_component=190, dialect="ardupilotmega"
        )
        guid_timeout_s = 3.0  # ArduCopter's default, the stub's too (sitl_stub/params.py)
        deadline = kill_wall + guid_timeout_s / speedup + 5.0  # wall: timeout plus braking and margin
        samples_v: list[tuple[float, float]] = []  # (wall, speed)
        heartbeat: Any = None
        stopped_at: float | None = None
        next_hb = 0.0
        while time.time() < deadline:
            if time.monotonic() >= next_hb:  # it answers peers heard within 10 s simulated
                conn.mav.heartbeat_send(6, 8, 0, 0, 4)
                next_hb = time.monotonic() + 0.2
            m = conn.recv_match(type=["LOCAL_POSITION_NED", "HEARTBEAT"], blocking=True, timeout=0.1)
            if m is None or m.get_srcSystem() != 2:
                continue
            if m.get_type() == "HEARTBEAT":
                heartbeat = m
            else:
                samples_v.append((time.time(), math.sqrt(m.vx**2 + m.vy**2 + m.vz**2)))
                if samples_v[-1][1] < 0.1 and stopped_at is None:
                    stopped_at = samples_v[-1][0]
            if stopped_at is not None and heartbeat is not None and time.time() > stopped_at + 1.0:
                break
        assert samples_v, "the orphaned vehicle never answered"
        assert stopped_at is not None, f"vehicle 2 still moving: {samples_v[-5:]}"
        assert all(s < 0.1 for w, s in samples_v if w >= stopped_at)  # and stays stopped
        stop_after_s = stopped_at - kill_wall
        # not before its timeout: no command stopped it (a last setpoint is at most a
        # stream period and a flush before the kill; sampling adds a telemetry period)
        assert stop_after_s >= 0.5 * guid_timeout_s / speedup, (stop_after_s, samples_v[:5])
        assert stop_after_s <= guid_timeout_s / speedup + 2.0, stop_after_s
        assert heartbeat is not None
        assert heartbeat.custom_mode == COPTER_GUIDED, heartbeat  # its own timeout, not a mode change
        assert heartbeat.base_mode & MAV_MODE_FLAG_SAFETY_ARMED, heartbeat
        print(
            f"\nkill -9 at mission t={t_kill:.2f} s ({kill_wall - form['wall']:.2f} s wall after "
            f"formation_start); csv to {t[-1]:.2f} s (gap {csv_gap_s / speedup:.2f} s wall), tlog gap "
            f"{tlog_gap_s:.2f} s wall, {len(events)} events, {len(records)} tlog frames; flush period "
            f"{FLUSH_PERIOD_S:g} s; vehicle 2 < 0.1 m/s {stop_after_s:.2f} s wall after the kill "
            f"(GUID_TIMEOUT {guid_timeout_s / speedup:.2f} s wall); "
            f"test {time.monotonic() - started:.1f} s"
        )
    finally:
        if conn is not None:
            conn.close()
        end_fly(proc, out, sim)
    assert time.monotonic() - started < 90.0
