"""Every paper mission flown end to end: ``fly`` -> real UDP on 127.0.0.1 -> ``sitl_stub``.

Bands are laws.md's, with error thresholds widened 2x and times +-20 % as the fly issue
allows for the wire (telemetry age, 20 Hz setpoint hold, the stub's physics step, jitter
scaled by the speed-up). Each mission flies once per module.

Known gaps to the offline result, and why:
- vehicles start from a hover and are brought onto the mission's initial state by the
  run-up (flight.entry_run_up_s), so t = 0 is matched only to within the run-up tracking;
- setpoints are held for 1/stream_rate (50 ms) instead of one law period (10 ms for DES);
- positions are up to one telemetry period old when they arrive (predicted forward by the
  reported velocity, see FlightRunner.observe).
"""

from __future__ import annotations

import contextlib
import json
import math
import socket
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from flyproc import read_events
from helpers import MISSIONS, QUICK_GROUND_FLIGHT, QUICK_GROUND_STUB, ROOT
from pymavlink import mavutil

from gcs_formation.laws.base import Recording
from gcs_formation.laws.leader_frame import course_yaw_rad
from gcs_formation.mission.loader import load_mission
from gcs_formation.mission.schema import Mission
from gcs_formation.mission.shapes import shape_offsets_frd
from gcs_formation.orchestrator.fly import FlyOptions, fly_mission
from gcs_formation.orchestrator.runner import FlightResult, VehicleReport

pytestmark = [pytest.mark.network, pytest.mark.slow]


@dataclass(frozen=True)
class Flown:
    mission: Mission
    result: FlightResult
    metrics: dict[str, Any]
    rec: Recording
    out: Path


def fly(
    name: str,
    out: Path,
    speedup: float,
    duration_s: float | None = None,
    formation: dict[str, Any] | None = None,
    stub_args: tuple[str, ...] = QUICK_GROUND_STUB,
    leader: dict[str, Any] | None = None,
    **flight: Any,
) -> Flown:
    path = MISSIONS / f"{name}.yaml"
    mission = load_mission(path)
    if formation is not None:
        mission = mission.model_copy(update={"formation": mission.formation.model_copy(update=formation)})
    if leader is not None:
        mission = mission.model_copy(
            update={"leader": mission.leader.model_validate({**dict(mission.leader), **leader})}
        )
    flight = {**QUICK_GROUND_FLIGHT, **flight}
    mission = mission.model_copy(update={"flight": mission.flight.model_copy(update=flight)})
    if duration_s is not None:
        timing = mission.timing.model_copy(update={"duration_s": duration_s})
        mission = mission.model_copy(update={"timing": timing})
    result, metrics = fly_mission(
        mission, path, FlyOptions(out_dir=out, speedup=speedup, plots=False, stub_args=stub_args)
    )
    assert result.ok, result.error
    assert result.controller is not None
    return Flown(mission, result, metrics, result.controller.recording(), out)


def window_max(rec: Recording, t0: float, t1: float = np.inf) -> float:
    sel = (rec.t_s >= t0) & (rec.t_s <= t1)
    return float(rec.formation_error_m[sel][:, rec.follower_rows].max())


def assert_flight_hygiene(f: Flown) -> None:
    """Every vehicle discovered, landed and disarmed; setpoints inside the limits."""
    for vid, rep in f.result.reports.items():
        assert rep.final_armed is False, (vid, rep)
        assert rep.final_landed is True, (vid, rep)
    events = [json.loads(line) for line in (f.out / "events.jsonl").read_text().splitlines()]
    discovered = {e["vehicle"] for e in events if e["event"] == "discovered"}
    assert discovered == set(f.mission.vehicle_ids)
    assert f.metrics["counters"]["skipped_law_samples"] == 0
    sp = f.rec.vel_sp_ned_m_s[:, f.rec.follower_rows]
    lo = np.array([np.inf if x is None else x for x in f.mission.vehicles[1].limits.vel_min_ned_m_s])
    hi = np.array([np.inf if x is None else x for x in f.mission.vehicles[1].limits.vel_max_ned_m_s])
    lo = np.where(np.isinf(lo), -np.inf, lo)
    assert (sp >= lo - 1e-9).all() and (sp <= hi + 1e-9).all()


# --------------------------------------------------------------------------- DES


@pytest.fixture(scope="module")
def diamond(tmp_path_factory: pytest.TempPathFactory) -> Flown:
    """The README quick start, run exactly as a user types it (a subprocess, the mission's
    own speed-up), then read back from the files it wrote."""
    out = tmp_path_factory.mktemp("diamond")
    readme = (ROOT / "README.md").read_text()
    assert "gcs-formation fly missions/diamond.yaml" in readme
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "gcs_formation.cli",
            "fly",
            "missions/diamond.yaml",
            "--quiet",
            "--out",
            str(out),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return flown_from_files(load_mission(MISSIONS / "diamond.yaml"), out)


def flown_from_files(mission: Mission, out: Path) -> Flown:
    """A Flown rebuilt from timeseries.csv and metrics.json (what a user gets)."""
    metrics = json.loads((out / "metrics.json").read_text())
    table = np.loadtxt(out / "timeseries.csv", delimiter=",", skiprows=1)
    n = len(mission.vehicles)
    rows = table.reshape(-1, n, table.shape[1])
    rec = Recording(
        vehicle_ids=mission.vehicle_ids,
        follower_rows=np.arange(1, n),
        t_s=rows[:, 0, 0],
        pos_ned_m=rows[:, :, 2:5],
        vel_ned_m_s=rows[:, :, 5:8],
        vel_sp_ned_m_s=rows[:, :, 8:11],
        leader_pos_ned_m=rows[:, 0, 2:5],
        leader_vel_ned_m_s=rows[:, 0, 5:8],
        formation_error_m=rows[:, :, 11],
        diagnostics={},
    )
    reports = {int(v): VehicleReport(**r) for v, r in metrics["vehicles"].items()}
    result = FlightResult(metrics["ok"], None, reports, metrics["counters"], metrics["error"])
    return Flown(mission, result, metrics, rec, out)


def test_readme_quick_start_outputs(diamond: Flown) -> None:
    assert diamond.metrics["ok"] is True
    # How often the shared clock held time for fly (gcs_formation.simclock) is reported, not
    # bounded here: it is a property of the host (one ~0.2 s pause on an idle machine, 1.3-2.9 s
    # of 51-53 s on a slowed one, where the bands below hold all the same). A wall-clock
    # bound was a flaky test of the machine, not of the tool.
    clock = diamond.metrics["simulation_clock"]
    assert set(clock) == {"paused_for_gcs", "paused_wall_s", "slipped", "slipped_wall_s"}
    assert clock["paused_wall_s"] <= clock["paused_for_gcs"] * 0.5 + 1e-6  # each pause capped
    header = (diamond.out / "timeseries.csv").read_text().splitlines()[0]
    assert header == (
        "t_s,vehicle_id,north_m,east_m,down_m,vn_m_s,ve_m_s,vd_m_s,"
        "sp_vn_m_s,sp_ve_m_s,sp_vd_m_s,formation_error_m"
    )
    for png in ("trajectories.png", "snapshots.png", "errors_velocities.png"):
        assert (diamond.out / png).stat().st_size > 10_000


def test_diamond_b_t2_flown(diamond: Flown) -> None:
    # B-T2: <= 0.05 m from 40 s (ref. 23.4 s), <= 0.02 m thereafter; widened 2x, time +20 %.
    assert window_max(diamond.rec, 40.0 * 1.2) <= 2 * 0.02
    assert diamond.metrics["formation_time_s"] <= 40.0 * 1.2
    assert diamond.metrics["final_formation_error_m"] <= 2 * 0.02
    assert_flight_hygiene(diamond)


@pytest.fixture(scope="module")
def diamond_course(tmp_path_factory: pytest.TempPathFactory) -> Flown:
    return fly(
        "diamond", tmp_path_factory.mktemp("diamond_course"), speedup=4.0, formation={"frame": "course"}
    )


def test_diamond_turns_with_the_leader_when_flown(diamond_course: Flown) -> None:
    """formation.frame: course. The error is against slots turned with the leader's course,
    recomputed here from the recorded positions: 0.050 m after formed on the stub (offline
    0.012 m; the fixed frame's slots are 24.7 m from these)."""
    rec = diamond_course.rec
    offsets = shape_offsets_frd(diamond_course.mission.formation.shape, 3)[:, :2]  # type: ignore[arg-type]
    psi = course_yaw_rad(rec.leader_vel_ned_m_s, math.pi / 2, 0.5)
    turned = np.exp(1j * psi)[:, None] * (offsets[:, 0] + 1j * offsets[:, 1])[None, :]
    slot = rec.leader_pos_ned_m[:, None, 0] + 1j * rec.leader_pos_ned_m[:, None, 1] + turned
    err = np.abs(rec.pos_ned_m[:, 1:, 0] + 1j * rec.pos_ned_m[:, 1:, 1] - slot)
    late = rec.t_s >= 60.0
    assert err[late].max() <= 0.1
    np.testing.assert_allclose(rec.formation_error_m[late][:, 1:], err[late], atol=1e-6)
    assert abs(psi[-1] - math.pi / 2) >= 1.0  # the slots turned with it: 120 m on a 90 m circle
    assert_flight_hygiene(diamond_course)


def test_diamond_shared_frame_from_homes_tens_of_metres_apart(diamond: Flown) -> None:
    # Each stub vehicle's LOCAL_POSITION_NED is about its own home (15-30 m apart here); the
    # recording is in the mission frame, so t = 0 must match the mission's initial positions.
    initial = np.array([v.initial.position_ned_m for v in diamond.mission.vehicles])
    assert np.abs(diamond.rec.pos_ned_m[0] - initial).max() < 0.5
    homes = [
        e
        for e in map(json.loads, (diamond.out / "events.jsonl").read_text().splitlines())
        if e["event"] == "discovered"
    ]
    assert len({e["addr"] for e in homes}) == 4  # four vehicles, four sockets


def test_diamond_tlog_reads_with_mavlogdump(diamond: Flown) -> None:
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "pymavlink.tools.mavlogdump",
            "--types",
            "SET_POSITION_TARGET_LOCAL_NED",
            str(diamond.out / "flight.tlog"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    if "No module named" in proc.stderr:
        proc = subprocess.run(
            ["mavlogdump.py", "--types", "SET_POSITION_TARGET_LOCAL_NED", str(diamond.out / "flight.tlog")],
            capture_output=True,
            text=True,
            timeout=120,
            check=False,
        )
    assert proc.returncode == 0, proc.stderr[-2000:]
    lines = [ln for ln in proc.stdout.splitlines() if "SET_POSITION_TARGET_LOCAL_NED" in ln]
    sent = sum(diamond.metrics["counters"]["setpoints_sent"].values())
    assert len(lines) == sent  # every setpoint we sent is in the log, readable
    # the DES followers fly position + velocity + yaw (mask 2496: flight.tracking's position
    # target with the law's velocity) holding yaw 90 deg (laws.md 2.8)
    for sysid in (2, 3, 4):
        mine = [ln for ln in lines if f"target_system : {sysid}," in ln and "type_mask : 2496" in ln]
        assert len(mine) > 1000
        assert all("yaw : 1.57079" in ln for ln in mine)


def test_diamond_tlog_places_every_vehicle_on_a_map(diamond: Flown) -> None:
    """GLOBAL_POSITION_INT is in the tlog for every vehicle (what a map GCS and pymavlink's
    mavtogpx read), and the geometry it gives matches the recorded positions."""
    tlog = diamond.out / "flight.tlog"
    proc = subprocess.run(  # the log first: --type takes every argument after it
        [sys.executable, "-m", "pymavlink.tools.mavtogpx", str(tlog), "--type", "GLOBAL_POSITION_INT"],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    points = (diamond.out / "flight.tlog.gpx").read_text().count("<trkpt ")
    reader = mavutil.mavlink_connection(str(tlog), dialect="ardupilotmega")
    tracks: dict[int, list[tuple[float, float]]] = {}
    while (m := reader.recv_match(type="GLOBAL_POSITION_INT")) is not None:
        tracks.setdefault(m.get_srcSystem(), []).append((m.lat * 1e-7, m.lon * 1e-7))
    count = {vid: len(track) for vid, track in tracks.items()}
    assert sorted(count) == [1, 2, 3, 4]
    assert points == sum(count.values())
    flight_s = diamond.rec.t_s[-1]
    assert all(n >= 4.0 * flight_s for n in count.values()), count  # >= 4 Hz of the 5 asked
    # each vehicle's global track passes through where the recording has it at the end of
    # the formation (NED about the mission origin): both frames agree
    origin = next(
        json.loads(ln)
        for ln in (diamond.out / "events.jsonl").read_text().splitlines()
        if '"event": "origin"' in ln
    )
    rec = diamond.rec
    for row, vid in enumerate(rec.vehicle_ids):
        north_m = np.radians(np.array(tracks[vid])[:, 0] - origin["lat_deg"]) * 6_371_000.0
        east_m = (
            np.radians(np.array(tracks[vid])[:, 1] - origin["lon_deg"])
            * 6_371_000.0
            * math.cos(math.radians(origin["lat_deg"]))
        )
        miss_m = np.hypot(north_m - rec.pos_ned_m[-1, row, 0], east_m - rec.pos_ned_m[-1, row, 1]).min()
        assert miss_m < 0.5, (vid, miss_m)


@pytest.fixture(scope="module")
def triangle(tmp_path_factory: pytest.TempPathFactory) -> Flown:
    # on the shared clock (gcs_formation.simclock) the flown errors do not grow with the
    # speed-up on an idle machine (0.0013 m from 72 s at both 8x and 16x), but on a slowed
    # one every wall-clock hiccup of fly within the clock's slack is 16x as long in flight:
    # 0.008-0.019 m at 16x against the 0.02 m band, 0.0065-0.009 m at 8x (3 runs each)
    return fly("des_triangle_line", tmp_path_factory.mktemp("triangle"), speedup=8.0)


def test_triangle_b_t1_flown(triangle: Flown) -> None:
    # B-T1: <= 0.05 m for t >= 30 s, <= 0.01 m for t >= 60 s; widened 2x, times +20 %.
    assert window_max(triangle.rec, 30.0 * 1.2) <= 2 * 0.05
    assert_flight_hygiene(triangle)
    # The 1 cm steady state holds only because telemetry age comes from the vehicles'
    # time_boot_ms (BootClock): with receive times, the scheduler jitter scaled by the
    # speed-up put 0.01-0.04 m here on busy cores.
    assert window_max(triangle.rec, 60.0 * 1.2) <= 2 * 0.01


@pytest.fixture(scope="module")
def commloss(tmp_path_factory: pytest.TempPathFactory) -> Flown:
    # 800 s of formation: its (a)/(c) windows measured 1e-4 / 8e-4 m of their 0.02 m band at
    # both 12x and 20x on an idle machine (0.004 m at 12x before the shared clock; 0.012-0.02
    # at 15-20x). On a slowed one fly cannot hold 20x anyway (102 s of wall time at 20x, 94 s
    # at 12x) and its hiccups cost more flight time: (c) 0.022 m at 20x, 0.0035 m at 12x.
    return fly("des_commloss", tmp_path_factory.mktemp("commloss"), speedup=12.0)


def test_commloss_b_t3_rides_through_the_lost_link(commloss: Flown) -> None:
    rec = commloss.rec
    follower1 = rec.follower_rows[0]
    e = rec.formation_error_m[:, follower1]
    t = rec.t_s

    def peak(t0: float, t1: float) -> float:
        return float(e[(t >= t0) & (t < t1)].max())

    # (b) transient peaks <= 0.05 / 0.2 / 0.1 m at 200 / 400 / 600 s, widened 2x
    assert peak(200, 230) <= 0.10
    assert peak(400, 430) <= 0.40
    assert peak(600, 630) <= 0.20
    # The claim itself: through the 400 s loss the estimator keeps the formation; the
    # "estimator off" ablation's steady error is 2.08 m, and we must beat it >= 20x (laws.md
    # e) in the steady parts of the loss. The 600 s speed step's transient has its own band
    # above (CI flew 0.145 m there once, 0.06 m idle).
    assert max(peak(400 + 24, 600), peak(600 + 24, 800)) <= 2.08 / 20
    # the leader's data really was cut: c_n = 0 while the window is open
    c_n = rec.diagnostics["c_n"][:, follower1]
    assert np.nanmax(c_n[(t >= 401) & (t < 799)]) == 0.0
    # ...and there otherwise: a loaded CI machine once held the leader's reports back past the
    # 1 s link timeout (83 ms of wall time at 12x) for one 10 ms law sample of 38,900; the
    # estimator rode it out (every window below stayed under 0.004 m)
    assert np.nanmean(c_n[(t >= 10) & (t < 399)]) >= 0.999
    assert_flight_hygiene(commloss)
    # (a) steady windows and (c) recovery within 0.01 m, both widened 2x
    worst = {
        "(a) 150-200 s": peak(150, 200),
        "(a) 350-400 s": peak(350, 400),
        "(c) 424-600 s": peak(424, 600),
        "(c) 624-800 s": peak(624, 800),
    }
    assert max(worst.values()) <= 2 * 0.01, worst


# --------------------------------------------------------------------------- pigeon


def _e_slot_max(rec: Recording, t0: float, t1: float = np.inf) -> float:
    return window_max(rec, t0, t1)


def _asymmetry(rec: Recording) -> np.ndarray:
    """a(t) = ||y2 - y1| - |y3 - y1||, paper y = North."""
    north = rec.pos_ned_m[:, :, 0]
    return np.abs(np.abs(north[:, 1] - north[:, 0]) - np.abs(north[:, 2] - north[:, 0]))


@pytest.fixture(scope="module")
def pigeon(tmp_path_factory: pytest.TempPathFactory) -> Flown:
    # final error 8e-5 m at 15x, 0.002 m at 25x (band 0.15 m); the rest alike
    return fly("pigeon_v5", tmp_path_factory.mktemp("pigeon"), speedup=25.0)


def test_pigeon_d_t1_flown(pigeon: Flown) -> None:
    d = 7.5
    lm = pigeon.metrics["law_metrics"]
    t_form = lm["t_form_s"]
    assert t_form is not None and 30.0 * 0.8 <= t_form <= 50.0 * 1.2  # (a)
    assert _e_slot_max(pigeon.rec, t_form) <= 2 * 0.1 * d  # (b)
    assert pigeon.metrics["final_formation_error_m"] <= 2 * 0.01 * d  # (c)
    after = pigeon.rec.t_s >= t_form
    assert _asymmetry(pigeon.rec)[after].max() <= 2 * 0.01  # (d)
    assert lm["max_e_z_m"] <= 2 * 1.0  # (e)
    assert_flight_hygiene(pigeon)  # (f) setpoints in Pi


@pytest.fixture(scope="module")
def pigeon_original(tmp_path_factory: pytest.TempPathFactory) -> Flown:
    # D-T2 compares the asymmetry at t = 50 s only: 70 s of the 300 s mission are enough
    return fly(
        "pigeon_v5_original", tmp_path_factory.mktemp("pigeon_original"), speedup=25.0, duration_s=70.0
    )


def test_pigeon_d_t2_original_loses_symmetry_when_flown(pigeon: Flown, pigeon_original: Flown) -> None:
    k50 = int(np.argmin(np.abs(pigeon_original.rec.t_s - 50.0)))
    a_original = float(_asymmetry(pigeon_original.rec)[k50])
    a_enhanced = float(_asymmetry(pigeon.rec)[int(np.argmin(np.abs(pigeon.rec.t_s - 50.0)))])
    assert a_original >= 1.0 / 2
    assert a_original >= 10 * a_enhanced / 2


@pytest.fixture(scope="module")
def pigeon_sway(tmp_path_factory: pytest.TempPathFactory) -> Flown:
    # 12.5x, not 25x: the final error is one instant of a swaying leader, and at 25x one
    # late wall millisecond is 25 ms of flight. Idle: 0.63-0.70 m at either speed-up; CI once
    # flew 1.51 m at 25x (band 1.5).
    return fly("pigeon_v5_sway", tmp_path_factory.mktemp("pigeon_sway"), speedup=12.5)


def test_pigeon_d_t3_sway_flown(pigeon_sway: Flown) -> None:
    d = 7.5
    assert _e_slot_max(pigeon_sway.rec, 50.0, 150.0) <= 2 * 0.5 * d
    assert pigeon_sway.metrics["final_formation_error_m"] <= 2 * 0.1 * d
    assert_flight_hygiene(pigeon_sway)


# --------------------------------------------------------------------------- back-stepping


@pytest.fixture(scope="module")
def backstepping(tmp_path_factory: pytest.TempPathFactory) -> Flown:
    # The 20 s floor is set by the age of the velocities the law maps through (S1): behind an
    # accelerating 12 m/s leader, a velocity d old falls short of its acceleration by d / tau
    # (the mission's telemetry_rate_hz says so); at 2x it measured 0.012-0.014 m at 100 Hz
    # telemetry, 0.013-0.021 m at 50 Hz, the same at 1x (band 0.02 m).
    return fly("backstepping_3", tmp_path_factory.mktemp("bs"), speedup=2.0)


def test_backstepping_z_t1_flown(backstepping: Flown) -> None:
    lm = backstepping.metrics["law_metrics"]
    rec = backstepping.rec
    err = rec.formation_error_m.max(axis=1)
    e0 = err[0]
    k = int(np.argmin(np.abs(rec.t_s - 3.0 * 1.2)))
    assert err[k] <= 2 * 0.10 * e0  # (a)
    assert err[int(np.argmin(np.abs(rec.t_s - 10.0)))] <= 2 * 0.2  # (b)
    assert abs(lm["log_slope_5_15_1_s"] / lm["expected_rate_1_s"] - 1.0) <= 0.2  # (c)
    assert_flight_hygiene(backstepping)
    # (b) floor at 20 s, widened 2x. Flown 0.009 m vs 5e-4 offline: the stub flies the Z1
    # model as a per-axis lag and the setpoints are held for a stream period (10 ms).
    assert err[-1] <= 2 * 0.01


def formation_type_masks(out: Path) -> set[int]:
    """The type_mask of every SET_POSITION_TARGET_LOCAL_NED that ``fly`` sent during the
    formation (its tlog, read by pymavlink, not by our codec)."""
    events = read_events(out / "events.jsonl")
    start = next(e["wall"] for e in events if e["event"] == "formation_start")
    end = next(e["wall"] for e in events if e["event"] == "formation_end")
    log = mavutil.mavlink_connection(str(out / "flight.tlog"))
    masks: set[int] = set()
    while (msg := log.recv_match(type="SET_POSITION_TARGET_LOCAL_NED")) is not None:
        if msg.get_srcSystem() == 255 and start < msg._timestamp < end:
            masks.add(msg.type_mask)
    return masks


def test_backstepping_is_sent_velocities_on_ardupilot(backstepping: Flown) -> None:
    """flight.tracking auto: back-stepping closes its own firm position loop, so behind an
    ArduCopter (a quick velocity loop) no position target rides on its setpoints."""
    masks = formation_type_masks(backstepping.out)
    assert masks and all(m & 0b111 == 0b111 for m in masks), masks


def test_backstepping_on_px4_gets_position_targets(tmp_path: Path) -> None:
    """On PX4 (a slow velocity loop: SIH answers a step 88 % after 5 s) auto sends the
    position targets with the velocities (real PX4 SIH, Z-T1 at copter scale: 3.6-4.1 m
    at 15-20 s with them, 6.2-7.2 m without), and says so in the event log. PX4 SITL's own
    vehicle port 14580 is taken meanwhile (another PX4 flight on this machine): the embedded
    stub's vehicles bind ephemeral ports."""
    squatter = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    with contextlib.suppress(OSError):  # someone else has it already: the same proof
        squatter.bind(("127.0.0.1", 14580))
    try:
        # no QUICK_GROUND_STUB: its --param names are ArduCopter's
        f = fly("backstepping_3_copter", tmp_path, speedup=4.0, stub_args=(), autopilot="px4")
    finally:
        squatter.close()
    masks = formation_type_masks(f.out)
    assert masks and all(m & 0b111 == 0 for m in masks), masks
    events = read_events(f.out / "events.jsonl")
    # and on PX4 (its velocity estimate drifts) auto sends the velocities in its reported terms
    assert [(e["setpoint"], e["velocity_offset"], e["why"]) for e in events if e["event"] == "tracking"] == [
        ("position_velocity", "compensate", "flight.tracking: auto")
    ]
    assert_flight_hygiene(f)


@pytest.fixture(scope="module")
def backstepping_noff(tmp_path_factory: pytest.TempPathFactory) -> Flown:
    # its 5 s lag window measured 0.1 % off at 8x (band 10 %)
    return fly("backstepping_3_noff", tmp_path_factory.mktemp("bs_noff"), speedup=8.0)


def test_backstepping_z_t2_lag_flown(backstepping_noff: Flown) -> None:
    rec = backstepping_noff.rec
    last = rec.t_s >= rec.t_s[-1] - 5.0
    lag = rec.formation_error_m[last].mean(axis=0)
    np.testing.assert_allclose(lag, [18.0, 24.0, 24.0], rtol=2 * 0.05)


def test_the_shield_acts_under_position_targets_and_keeps_the_separation(tmp_path: Path) -> None:
    """The diamond behind a leader turning 90 degrees at 30 s (formation.frame: course).
    Under the default 2 m shield, position targets ride with the DES velocities (auto)
    wherever the shield keeps the law's setpoint, and a follower whose setpoint it changes
    gets that velocity alone (no target, no feed-forward), read from the tlog by pymavlink.

    The shield certifies only the law sample each stream tick sends, from the setpoint flown
    before it (certifying the 4 of 5 DES samples that never reach a vehicle as if flown let
    the closest pair come to 1.18-2.24 m at 2x), and charges what each vehicle may have
    flown while its report aged (without that charge 1.17-2.55 m in 12 flights at 2-8x).
    Flown on the stub at 2-8x: 2.02-2.38 m in 16 flights on an idle host, 1.78 m with a
    second pytest worker's flights beside it (a late tick holds a setpoint longer than the
    certified hold); without the shield 0.23-0.54 m (offline 2.02 and 0.88 m)."""
    turn = {
        "kind": "stages",
        "stages": [
            {"until_s": 30.0, "velocity_ned_m_s": [0.0, 3.0, 0.0]},
            {"until_s": None, "velocity_ned_m_s": [3.0, 0.0, 0.0]},
        ],
    }
    f = fly(
        "diamond",
        tmp_path,
        speedup=4.0,
        duration_s=45.0,
        formation={"frame": "course"},
        leader={"profile": turn},
    )
    assert f.mission.safety.separation_m == 2.0  # the default
    events = read_events(f.out / "events.jsonl")
    assert [(e["setpoint"], e["velocity_offset"], e["why"]) for e in events if e["event"] == "tracking"] == [
        ("position_velocity", "ignore", "flight.tracking: auto")  # ArduPilot: as commanded
    ]
    counts: dict[int, int] = {}
    start = next(e["wall"] for e in events if e["event"] == "formation_start")
    end = next(e["wall"] for e in events if e["event"] == "formation_end")
    log = mavutil.mavlink_connection(str(f.out / "flight.tlog"))
    while (msg := log.recv_match(type="SET_POSITION_TARGET_LOCAL_NED")) is not None:
        if msg.get_srcSystem() == 255 and start < msg._timestamp < end and msg.target_system != 1:
            counts[msg.type_mask] = counts.get(msg.type_mask, 0) + 1
    with_target = sum(c for m, c in counts.items() if m & 0b111 == 0)
    alone = {m: c for m, c in counts.items() if m & 0b111 == 0b111}
    print(f"\nshield under targets: {with_target} setpoints with a target, velocity alone {alone}")
    assert with_target >= 0.8 * sum(counts.values())  # the shield acts around the turn only
    assert alone and all(m & 0b111000000 == 0b111000000 for m in alone)  # no feed-forward either
    assert f.metrics["min_separation_m"] >= 1.5  # 1.78-2.38 m flown; without the shield 0.23-0.54 m
    shield = f.metrics["counters"]["separation_shield"]
    print(f"shield counters {shield}, closest pair {f.metrics['min_separation_m']:.3f} m")
    assert shield["min_separation_m"] == 2.0 and shield["corrections"] > 0
