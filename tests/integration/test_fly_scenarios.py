"""``fly`` beyond the paper missions: --connect to a separately started SITL, an external
leader flown by a pymavlink pilot, a vehicle that refuses to arm, PX4 flavour, and the
README quick start as a user types it. All traffic is real UDP on 127.0.0.1."""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from flyproc import (
    end_fly,
    first_event,
    last_csv_time_s,
    process_gone,
    read_events,
    start_quick_start,
    wait_for,
)
from helpers import MISSIONS, QUICK_GROUND_FLIGHT, QUICK_GROUND_STUB, ROOT
from pymavlink import mavutil

from gcs_formation.mission.loader import load_mission
from gcs_formation.mission.schema import FailsafeLadder, Mission
from gcs_formation.mission.shapes import shape_offsets_frd
from gcs_formation.orchestrator.fly import FlyOptions, fly_mission
from gcs_formation.orchestrator.runner import FlightResult
from sitl_stub.launch import StubProcess, free_udp_port

pytestmark = [pytest.mark.network, pytest.mark.slow]

HOME = "--home=-35.363261,149.165230,584.0"


def _with(mission: Mission, **parts: object) -> Mission:
    return mission.model_copy(update=parts)


def _start_stub(mission_path: Path, speedup: float, ports: list[int], *extra: str) -> StubProcess:
    return StubProcess(
        [
            "--mission",
            str(mission_path),
            "--speedup",
            f"{speedup:g}",
            HOME,
            "--gcs",
            ",".join(f"127.0.0.1:{p}" for p in ports),
            "--warmup",
            "3",
            *extra,
        ]
    )


class Pilot(threading.Thread):
    """A person's GCS (pymavlink mavutil, not our code) flying vehicle 1 East at 1 m/s."""

    def __init__(self, addr: tuple[str, int], speedup: float) -> None:
        super().__init__(daemon=True)
        self.conn = mavutil.mavlink_connection(
            f"udpout:{addr[0]}:{addr[1]}", source_system=201, dialect="ardupilotmega"
        )
        self.speedup = speedup
        self.stop = threading.Event()
        self.flying = threading.Event()
        self.error: str | None = None

    def _until_ack(self, command: int, *params: float, timeout_s: float = 60.0) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and not self.stop.is_set():
            p = list(params) + [0.0] * (7 - len(params))
            self.conn.mav.command_long_send(1, 1, command, 0, *p)
            msg = self.conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.5)
            if msg is not None and msg.command == command and msg.result == 0:
                return
        raise TimeoutError(f"command {command} never accepted")

    def run(self) -> None:
        try:
            self.conn.mav.heartbeat_send(6, 8, 0, 0, 4)
            self._until_ack(176, 1, 4)  # GUIDED
            self._until_ack(400, 1)  # arm
            self._until_ack(22, 0, 0, 0, 0, 0, 0, 10.0)  # take off to 10 m
            time.sleep(12.0 / self.speedup)
            self.flying.set()
            while not self.stop.is_set():
                self._send_setpoint()
                self.conn.mav.heartbeat_send(6, 8, 0, 0, 4)
                time.sleep(0.05)
        except Exception as exc:  # reported by the test, never swallowed
            self.error = repr(exc)

    def _send_setpoint(self) -> None:
        """1 m/s East, velocity only (type_mask 3527)."""
        self.conn.mav.set_position_target_local_ned_send(
            0, 1, 1, 1, 3527, 0, 0, 0, 0.0, 1.0, 0.0, 0, 0, 0, 0, 0
        )


def _fly_behind(
    pilot_kind: type[Pilot], mission: Mission, path: Path, out: Path, speedup: float, *stub_args: str
) -> FlightResult:
    """Fly ``mission`` (leader external) behind a ``pilot_kind`` flying vehicle 1, all four
    vehicles streaming to ONE port (the router tells them apart by system id); the stub gets
    ``stub_args`` too (e.g. a ``--blackout`` of the leader's downlink)."""
    port = free_udp_port()
    ports = [port] * len(mission.vehicle_ids)
    with _start_stub(path, speedup, ports, *QUICK_GROUND_STUB, *stub_args) as stub:
        pilot = pilot_kind(stub.vehicle_addr(1), speedup)
        pilot.start()
        connections = {vid: f"udpin:127.0.0.1:{port}" for vid in mission.vehicle_ids}
        result, _ = fly_mission(
            mission, path, FlyOptions(out_dir=out, speedup=speedup, connections=connections, plots=False)
        )
        pilot.stop.set()
        pilot.join(timeout=5)
    assert pilot.error is None, pilot.error
    return result


def test_external_leader_is_observed_not_commanded(tmp_path: Path) -> None:
    path = MISSIONS / "diamond.yaml"
    base = load_mission(path)
    mission = _with(
        base,
        leader=base.leader.model_copy(update={"external": True, "profile": None}),
        timing=base.timing.model_copy(update={"duration_s": 100.0}),
        flight=base.flight.model_copy(update=QUICK_GROUND_FLIGHT),
    )
    result = _fly_behind(Pilot, mission, path, tmp_path, 8.0)
    assert result.ok, result.error
    rec = result.controller.recording()  # type: ignore[union-attr]
    # The pilot's leader was already flying East when the formation started, far from the
    # diamond's entry: the followers catch up at their 3 m/s saturation first.
    late = rec.t_s >= 80.0
    # the followers hold the diamond on the pilot's leader (B-T2 bands, widened 2x)
    assert rec.formation_error_m[late][:, rec.follower_rows].max() <= 2 * 0.05
    assert np.abs(rec.leader_vel_ned_m_s[late, 1] - 1.0).max() < 0.05  # the pilot's 1 m/s East
    # we never commanded the leader: no setpoint and no arm/mode/takeoff to system 1 in the tlog
    log = mavutil.mavlink_connection(str(tmp_path / "flight.tlog"), dialect="ardupilotmega")
    to_leader, followers = 0, 0
    while (m := log.recv_match(type=["SET_POSITION_TARGET_LOCAL_NED", "COMMAND_LONG"])) is not None:
        if m.get_srcSystem() != 255:
            continue
        if m.target_system == 1 and (
            m.get_type() == "SET_POSITION_TARGET_LOCAL_NED" or m.command in (176, 400, 22, 21, 20)
        ):
            to_leader += 1
        elif m.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
            followers += 1
    assert to_leader == 0
    assert followers > 500
    assert result.reports[1].final_armed is True  # still the pilot's: we did not land it
    assert all(result.reports[v].final_landed for v in (2, 3, 4))


class CirclingPilot(Pilot):
    """The pilot's leader on a 30 m circle at 1 m/s (course rate 1/30 rad/s), from East."""

    def run(self) -> None:
        try:
            self.conn.mav.heartbeat_send(6, 8, 0, 0, 4)
            self._until_ack(176, 1, 4)  # GUIDED
            self._until_ack(400, 1)  # arm
            self._until_ack(22, 0, 0, 0, 0, 0, 0, 10.0)  # take off to 10 m
            time.sleep(12.0 / self.speedup)
            self.flying.set()
            t0 = time.monotonic()
            while not self.stop.is_set():
                course = math.pi / 2 - (time.monotonic() - t0) * self.speedup / 30.0
                vn, ve = math.cos(course), math.sin(course)
                self.conn.mav.set_position_target_local_ned_send(
                    0, 1, 1, 1, 3527, 0, 0, 0, vn, ve, 0.0, 0, 0, 0, 0, 0
                )
                self.conn.mav.heartbeat_send(6, 8, 0, 0, 4)
                time.sleep(0.05)
        except Exception as exc:  # reported by the test, never swallowed
            self.error = repr(exc)


class SpinningPilot(Pilot):
    """The pilot's leader hovering and turning on the spot at :attr:`RATE_RAD_S` (a yaw-rate
    setpoint, type_mask 1479): it has a heading that turns, and no course at all."""

    RATE_RAD_S = 0.1

    def _send_setpoint(self) -> None:
        self.conn.mav.set_position_target_local_ned_send(
            0, 1, 1, 1, 1479, 0, 0, 0, 0.0, 0.0, 0.0, 0, 0, 0, 0, self.RATE_RAD_S
        )


def test_the_diamond_turns_with_an_external_leaders_heading(tmp_path: Path) -> None:
    """formation.frame: heading behind a pilot's leader that turns on the spot (no course):
    the followers go round it in their slots, turned by the heading it reports in
    GLOBAL_POSITION_INT. The error is computed here from the recorded positions and
    headings; the heading's rate is checked against the tlog as pymavlink decodes it."""
    path = MISSIONS / "diamond.yaml"
    base = load_mission(path)
    mission = _with(
        base,
        leader=base.leader.model_copy(update={"external": True, "profile": None}),
        formation=base.formation.model_copy(update={"frame": "heading"}),
        timing=base.timing.model_copy(update={"duration_s": 100.0}),
        flight=base.flight.model_copy(update=QUICK_GROUND_FLIGHT),
    )
    result = _fly_behind(SpinningPilot, mission, path, tmp_path, 8.0)
    assert result.ok, result.error
    rec = result.controller.recording()  # type: ignore[union-attr]
    assert rec.leader_yaw_rad is not None and np.isfinite(rec.leader_yaw_rad).all()
    offsets = shape_offsets_frd(mission.formation.shape, 3)[:, :2]  # type: ignore[arg-type]
    slots = np.exp(1j * rec.leader_yaw_rad)[:, None] * (offsets[:, 0] + 1j * offsets[:, 1])[None, :]
    lead = rec.leader_pos_ned_m[:, None, 0] + 1j * rec.leader_pos_ned_m[:, None, 1]
    err = np.abs(rec.pos_ned_m[:, 1:, 0] + 1j * rec.pos_ned_m[:, 1:, 1] - lead - slots)
    late = rec.t_s >= 70.0
    turned = np.unwrap(rec.leader_yaw_rad)
    spun_rad = turned[-1] - turned[0]
    print(f"\nheading frame, leader spinning: late {err[late].max():.3f} m, turned {spun_rad:.2f} rad")
    assert spun_rad >= 5.0  # the leader turned most of a circle in formation
    assert err[late].max() <= 0.1
    np.testing.assert_allclose(rec.formation_error_m[:, 1:], err, atol=1e-6)  # the law's measure
    # the heading we flew by turned at the rate the tlog's GLOBAL_POSITION_INT shows
    log = mavutil.mavlink_connection(str(tmp_path / "flight.tlog"), dialect="ardupilotmega")
    t_boot, hdg = [], []
    while (m := log.recv_match(type="GLOBAL_POSITION_INT")) is not None:
        if m.get_srcSystem() == 1 and m.hdg != 65535:
            t_boot.append(m.time_boot_ms / 1e3)
            hdg.append(math.radians(m.hdg / 100.0))
    t_boot_s, hdg_rad = np.array(t_boot), np.unwrap(np.array(hdg))
    spinning = t_boot_s >= t_boot_s[-1] - 40.0
    tlog_rate = np.polyfit(t_boot_s[spinning], hdg_rad[spinning], 1)[0]
    our_rate = np.polyfit(rec.t_s[late], turned[late], 1)[0]
    assert tlog_rate == pytest.approx(SpinningPilot.RATE_RAD_S, rel=0.02)
    assert our_rate == pytest.approx(tlog_rate, rel=0.02)
    events = [json.loads(ln)["event"] for ln in (tmp_path / "events.jsonl").read_text().splitlines()]
    assert "no_leader_heading" not in events  # it had reported one by the formation's start


def test_an_external_leader_is_predicted_through_10_s_of_lost_data(tmp_path: Path) -> None:
    """The pilot's leader turns on a 30 m circle; its telemetry is lost for 10 s (downlink
    blackout). We predict it from its own speed and turn rate (not frozen, not straight on)
    and the followers, told nothing by a "camera" made of that lost telemetry, fly on the
    DES estimator on the leader's last input, turned at its learnt turn rate: the error when
    the data comes back is what the vehicles really did. Measured 0.06-0.29 m at return; with the
    leader frozen after the link timeout and its prediction filtered as a camera fix (before)
    15.5 m, flying straight on the last input 1.64 m."""
    path = MISSIONS / "diamond.yaml"
    base = load_mission(path)
    # the leader's ladder does not end the formation inside the 10 s
    ladder = FailsafeLadder(hold_after_s=15.0, final_after_s=30.0)
    failsafe = base.failsafe.model_copy(update={"per_vehicle": {1: ladder}})
    mission = _with(
        base,
        leader=base.leader.model_copy(update={"external": True, "profile": None}),
        # the loss at mission ~85 s, after the catch-up's tail (the error decays at the DES
        # gain, ~0.2 1/s: still 0.08-0.12 m at 55-64 s)
        timing=base.timing.model_copy(update={"duration_s": 130.0}),
        flight=base.flight.model_copy(update=QUICK_GROUND_FLIGHT),
        failsafe=failsafe,
    )
    speedup = 8.0
    result = _fly_behind(CirclingPilot, mission, path, tmp_path, speedup, "--blackout", "115:125:down@1")
    assert result.ok, result.error
    events = [json.loads(ln) for ln in (tmp_path / "events.jsonl").read_text().splitlines()]
    (lost,) = [e for e in events if e["event"] == "link_lost" and e["vehicle"] == 1]
    (back,) = [e for e in events if e["event"] == "link_restored" and e["vehicle"] == 1]
    assert 8.5 <= back["t_s"] - lost["t_s"] <= 9.5  # lost once 1 s silent (flight.link_timeout_s)
    assert "uncertainty_m" in lost and "uncertainty_m" not in back  # a prediction's, while predicted
    rec = result.controller.recording()  # type: ignore[union-attr]
    err = rec.formation_error_m[:, rec.follower_rows].max(axis=1)
    before = (rec.t_s >= lost["t_s"] - 10.0) & (rec.t_s < lost["t_s"] - 1.0)
    at_return = (rec.t_s >= back["t_s"] + 0.5) & (rec.t_s < back["t_s"] + 1.5)  # measured again
    print(f"\nexternal leader, 10 s lost at {lost['t_s']:.1f} s: before {err[before].max():.3f} m, ", end="")
    print(f"at return {err[at_return].max():.3f} m")
    assert err[before].max() <= 0.05  # 0.007-0.009 m steady (the circle with position targets)
    assert err[at_return].max() <= 0.5  # the bar; 0.06-0.29 m in 5 runs
    # metrics.json says how long the leader was predicted, and that its error then is an estimate
    predicted = json.loads((tmp_path / "metrics.json").read_text())["leader_predicted"]
    start, end = max(predicted["windows_s"], key=lambda w: w[1] - w[0])
    assert abs(start - lost["t_s"]) <= 0.3 and abs(end - back["t_s"]) <= 0.3  # law vs ladder ticks
    # every law sample on a predicted leader counts: the blackout's, and any report late by
    # more than link_timeout_s on a busy machine (a 0.5 s window at 90 s in one run of four)
    period_s = mission.timing.law_period_s
    total_s = sum(w1 - w0 + period_s for w0, w1 in predicted["windows_s"])
    assert predicted["seconds"] == pytest.approx(total_s, abs=1e-6)
    assert predicted["formation_error_estimated_max_m"] <= 0.5
    # the prediction checked when the data came back: its miss beside the uncertainty it
    # had (0.24-0.33 m missed, 0.11-0.24 m of uncertainty in three runs), in the event log
    # and in metrics.json
    (checked,) = [e for e in events if e["event"] == "prediction_checked"]
    print(f"prediction checked: miss {checked['miss_m']} m, uncertainty {checked['uncertainty_m']} m")
    assert checked["vehicle"] == 1 and 9.5 <= checked["silent_s"] <= 10.5
    assert checked["miss_m"] <= 0.5 and 0.02 <= checked["uncertainty_m"] <= 1.0
    (counted,) = json.loads((tmp_path / "metrics.json").read_text())["counters"]["predictions_checked"]
    assert counted["miss_m"] == checked["miss_m"] and counted["uncertainty_m"] == checked["uncertainty_m"]


@pytest.mark.parametrize(
    ("trust", "ladder"),
    [
        ("time", FailsafeLadder(hold_after_s=3.0, final_after_s=6.0)),
        (
            "uncertainty",
            FailsafeLadder(hold_after_s=30.0, final_after_s=60.0, max_prediction_uncertainty_m=0.02),
        ),
    ],
)
def test_an_external_leader_lost_for_good_is_replaced_by_a_virtual_one_that_brakes(
    tmp_path: Path, trust: str, ladder: FailsafeLadder
) -> None:
    """leader_loss: virtual with an external leader: once the pilot's leader is out of the
    formation (hold_after_s of silence, or its prediction more uncertain than
    max_prediction_uncertainty_m), the followers keep the diamond about a virtual stand-in that
    starts where the leader was predicted and brakes to a hover; the operator is told."""
    path = MISSIONS / "diamond.yaml"
    base = load_mission(path)
    failsafe = base.failsafe.model_copy(update={"per_vehicle": {1: ladder}, "leader_loss": "virtual"})
    mission = _with(
        base,
        leader=base.leader.model_copy(update={"external": True, "profile": None}),
        # 50 Hz law: the shield (on for 'virtual') costs up to ~1 ms a sample on 4 vehicles
        timing=base.timing.model_copy(update={"duration_s": 110.0, "law_period_s": 0.02}),
        flight=base.flight.model_copy(update=QUICK_GROUND_FLIGHT),
        failsafe=failsafe,
        safety=base.safety.model_copy(update={"min_separation_m": 2.0}),
    )
    speedup = 4.0
    result = _fly_behind(CirclingPilot, mission, path, tmp_path, speedup, "--blackout", "95:10000:down@1")
    # the formation flew on, but a lost vehicle is never a clean mission
    rung = "land" if trust == "time" else "hold"  # the uncertain one: 30 s before land
    assert (result.ok, result.error) == (False, f"vehicle 1 lost during the formation (failsafe: {rung})")
    events = [json.loads(ln) for ln in (tmp_path / "events.jsonl").read_text().splitlines()]
    (lost,) = [e for e in events if e["event"] == "link_lost" and e["vehicle"] == 1]
    (switch,) = [e for e in events if e["event"] == "leader_virtual"]
    (hold,) = [e for e in events if e["event"] == "failsafe_hold" and e["vehicle"] == 1]
    assert switch["lost"] == 1
    if trust == "time":
        assert 1.5 <= switch["t_s"] - lost["t_s"] <= 2.5  # out at hold_after_s of silence, 1 s before 'lost'
        assert 3.0 <= hold["silent_s"] <= 3.5
    else:  # out once a t^2 / 2 passed 0.02 m, long before hold_after_s (30 s)
        print(f"\nuntrusted after {hold['silent_s']} s of silence: uncertainty {hold['uncertainty_m']} m")
        assert hold["uncertainty_m"] >= 0.02 and 1.0 < hold["silent_s"] <= 10.0  # (rounded to mm)
    rec = result.controller.recording()  # type: ignore[union-attr]
    assert result.controller.leader_is_virtual_stand_in  # type: ignore[union-attr]
    after = rec.t_s >= switch["t_s"] + 15.0
    leader_speed = np.linalg.norm(rec.leader_vel_ned_m_s[after], axis=1)
    assert leader_speed.max() <= 1e-9  # braked at 0.5 m/s^2 from 1 m/s: a hover within 2 s
    err = rec.formation_error_m[after][:, rec.follower_rows]
    print(f"\nvirtual stand-in for the external leader: diamond about it {err.max():.3f} m")
    assert err.max() <= 0.05  # 0.012 m flown
    assert all(result.reports[v].final_landed for v in (2, 3, 4))


def test_vehicle_that_never_gets_ready_fails_clearly_and_others_land(tmp_path: Path) -> None:
    path = MISSIONS / "diamond.yaml"
    base = load_mission(path)
    mission = _with(base, flight=base.flight.model_copy(update={"setup_timeout_s": 25.0}))
    speedup = 5.0
    ports = [free_udp_port() for _ in mission.vehicle_ids]
    with _start_stub(path, speedup, ports) as stub:
        # vehicle 3's EKF never gets ready: set through the parameter protocol, as a user would
        host, port = stub.vehicle_addr(3)
        conn = mavutil.mavlink_connection(f"udpout:{host}:{port}", source_system=202, dialect="ardupilotmega")
        for _ in range(20):
            conn.mav.param_set_send(3, 1, b"SIM_WARMUP", 600.0, 9)
            echo = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
            if echo is not None and echo.param_value == 600.0:
                break
        else:
            pytest.fail("the stub never echoed SIM_WARMUP")
        connections = {vid: f"udpin:127.0.0.1:{p}" for vid, p in zip(mission.vehicle_ids, ports, strict=True)}
        result, metrics = fly_mission(
            mission, path, FlyOptions(out_dir=tmp_path, speedup=speedup, connections=connections, plots=False)
        )
    assert not result.ok
    assert result.error is not None and result.error.startswith("vehicle 3: ")
    # No GPS/EKF: the vehicle cannot give a home, so it never reaches arming; the error says
    # which vehicle, what it refused (MAV_RESULT) and why, from its SYS_STATUS pre-arm bit.
    assert "last result FAILED" in result.error
    assert "no home yet (no GPS fix / EKF origin" in result.error
    assert result.reports[3].error == result.error
    for vid in (1, 2, 4):
        assert result.reports[vid].final_armed is False, result.reports[vid]
        assert result.reports[vid].final_landed is True
    events = [json.loads(ln) for ln in (tmp_path / "events.jsonl").read_text().splitlines()]
    assert any(e["event"] == "vehicle_failed" and e["vehicle"] == 3 for e in events)
    assert metrics["ok"] is False
    # --connect vehicles and no safety.geofence: the operator is told at the start
    warned = [i for i, e in enumerate(events) if e["event"] == "no_geofence"]
    assert warned and events[warned[0]]["simulator"] == "none"
    assert warned[0] < min(i for i, e in enumerate(events) if e["event"] == "step_done")  # before setup
    # and the diamond's vehicles have no limits.max_speed_m_s: told too, each by id
    unlimited = [e for e in events if e["event"] == "no_speed_limit"]
    assert [(e["simulator"], e["vehicles"]) for e in unlimited] == [("none", [1, 2, 3, 4])]


def test_px4_flavour_flies_the_diamond(tmp_path: Path) -> None:
    path = MISSIONS / "diamond.yaml"
    base = load_mission(path)
    mission = _with(
        base,
        flight=base.flight.model_copy(update={"autopilot": "px4"}),
        timing=base.timing.model_copy(update={"duration_s": 60.0}),
    )
    forward = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # a QGC/MAVProxy stand-in
    forward.bind(("127.0.0.1", 0))
    forward.settimeout(0.2)
    heard: list[bytes] = []
    done = threading.Event()

    def listen() -> None:
        while not done.is_set():
            try:
                heard.append(forward.recv(65535))
            except TimeoutError:
                continue

    listener = threading.Thread(target=listen, daemon=True)
    listener.start()
    try:
        result, _ = fly_mission(
            mission,
            path,
            FlyOptions(
                out_dir=tmp_path,
                speedup=5.0,
                plots=False,
                gcs_forward=f"udpout:127.0.0.1:{forward.getsockname()[1]}",
            ),
        )
    finally:
        done.set()
        listener.join(timeout=2)
        forward.close()
    assert result.ok, result.error
    assert {r.autopilot for r in result.reports.values()} == {"px4"}
    # --gcs-forward: a watcher saw every vehicle's telemetry (decoded by pymavlink, not by us)
    watcher = mavutil.mavlink.MAVLink(None)
    watcher.robust_parsing = True
    systems = {
        m.get_srcSystem()
        for d in heard
        for m in (watcher.parse_buffer(d) or [])
        if m.get_type() == "GLOBAL_POSITION_INT"
    }
    assert systems == {1, 2, 3, 4}
    rec = result.controller.recording()  # type: ignore[union-attr]
    assert rec.formation_error_m[rec.t_s >= 48.0][:, rec.follower_rows].max() <= 2 * 0.05
    events = [json.loads(ln) for ln in (tmp_path / "events.jsonl").read_text().splitlines()]
    modes = [e["mode"] for e in events if e["event"] == "mode" and e["vehicle"] == 2]
    assert "OFFBOARD" in modes and modes[-1] == "AUTO.LAND"
    # PX4 offboard-loss action set deliberately to Hold (COM_OBL_RC_ACT = 5)
    assert any(e["event"] == "step_done" and e["step"] == "set COM_OBL_RC_ACT = 5" for e in events)


def _sigint_default() -> None:
    # A shell's background job inherits SIGINT ignored, and Python then never raises
    # KeyboardInterrupt: give the child the terminal's default, as an operator's fly has.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.mark.parametrize(
    ("sig", "said"),
    [(signal.SIGINT, "interrupted by the operator (Ctrl-C)"), (signal.SIGTERM, "interrupted by SIGTERM")],
)
def test_ctrl_c_or_sigterm_holds_then_lands_every_vehicle(tmp_path: Path, sig: int, said: str) -> None:
    """SIGTERM (what timeout, systemd and CI send) is Ctrl-C: hold, land, write the outputs,
    stop the embedded stub and remove its clock file (from a temporary directory of its
    own: other tests' flights may run beside it)."""
    own_tmp = tmp_path / "tmp"
    own_tmp.mkdir()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "gcs_formation.cli",
            "fly",
            "missions/diamond.yaml",
            "--quiet",
            "--speedup",
            "5",
            "--out",
            str(tmp_path),
        ],
        cwd=ROOT,
        env={**os.environ, "TMPDIR": str(own_tmp)},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=_sigint_default,
    )
    events = tmp_path / "events.jsonl"
    try:
        wait_for("formation_start", lambda: first_event(events, "formation_start"), 120.0, proc)
        assert [p.name.startswith("gcs-formation-clock-") for p in own_tmp.iterdir()] == [True]
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=180)
    finally:
        end_fly(proc, tmp_path, None)
    assert proc.returncode == 1, err[-2000:]
    assert said in err
    log = [json.loads(ln) for ln in events.read_text().splitlines()]
    kinds = [e["event"] for e in log]
    assert first_event(events, "interrupt")["signal"] == signal.Signals(sig).name
    holds = [e for e in log if e["event"] == "step_done" and e["step"].startswith("set mode BRAKE")]
    lands = [e for e in log if e["event"] == "step_done" and e["step"] == "landed and disarmed"]
    assert {e["vehicle"] for e in holds} == {1, 2, 3, 4}
    assert {e["vehicle"] for e in lands} == {1, 2, 3, 4}
    assert kinds.index("interrupt") < log.index(holds[0]) < log.index(lands[0])
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["ok"] is False and said in metrics["error"]
    assert all(v["final_landed"] for v in metrics["vehicles"].values())
    stub = first_event(events, "simulator_started")
    assert process_gone(stub["pid"])
    assert not list(own_tmp.iterdir())


def test_a_dead_leader_is_replaced_over_udp_and_the_operator_is_told(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # The embedded stub over real UDP; the leader stops answering for good at stub time 50 s,
    # about 25 s into the formation (set-up, the quick take-off and entry take about 25 s)
    path = MISSIONS / "diamond.yaml"
    base = load_mission(path)
    mission = _with(
        base,
        timing=base.timing.model_copy(update={"duration_s": 60.0}),
        failsafe=base.failsafe.model_copy(update={"leader_loss": "promote"}),
        safety=base.safety.model_copy(update={"min_separation_m": 2.0}),
        flight=base.flight.model_copy(update=QUICK_GROUND_FLIGHT),
    )
    result, metrics = fly_mission(
        mission,
        path,
        FlyOptions(
            out_dir=tmp_path, speedup=5.0, plots=False, stub_args=(*QUICK_GROUND_STUB, "--die", "1:50")
        ),
    )
    events = [json.loads(ln) for ln in (tmp_path / "events.jsonl").read_text().splitlines()]
    (promoted,) = [e for e in events if e["event"] == "leader_promoted"]
    assert promoted["lost"] == 1 and promoted["leader"] == 2 and promoted["vehicles"] == [2, 3, 4]
    # once the diamond has formed (B-T2: 25 s flown), and 10 s before the formation's end
    assert 20.0 <= promoted["t_s"] <= 45.0
    assert "leader_promoted: lost=1 leader=2" in capsys.readouterr().err  # one console line
    rec = result.controller.recording()  # type: ignore[union-attr]
    settled = rec.t_s >= promoted["t_s"] + 10.0
    assert np.nanmax(rec.formation_error_m[settled][:, [2, 3]]) <= 2 * 0.02  # B-T2's band behind 2
    assert [e["leader"] for e in metrics["epochs"]] == [1, 2]
    assert not result.ok and "vehicle 1" in (result.error or "")
    assert all(result.reports[v].final_landed for v in (2, 3, 4))
    assert any(e["event"] == "end_unreachable" and e["vehicle"] == 1 for e in events)


def test_a_descheduled_fly_costs_no_simulated_time(tmp_path: Path) -> None:
    # The CI flake this guards: at speed-up K a w-second hiccup of fly was K*w simulated
    # seconds without setpoints. Stopped here for 0.4 s wall at 12x (4.8 s simulated), fly
    # would wake to every link lost and past its stall margin (3 s): fail-silent. On the
    # shared clock (gcs_formation.simclock) the stub holds time instead: nothing happens.
    stall_wall_s, speedup = 0.4, 12.0
    proc, out = start_quick_start(tmp_path, ROOT, "--no-plots", "--speedup", f"{speedup:g}")
    events, csv = out / "events.jsonl", out / "timeseries.csv"
    try:
        wait_for("formation_start", lambda: first_event(events, "formation_start"), 60.0, proc)
        wait_for("mission time 40 s", lambda: last_csv_time_s(csv) >= 40.0, 30.0, proc)
        os.kill(proc.pid, signal.SIGSTOP)  # fly only: its stub runs in a session of its own
        time.sleep(stall_wall_s)  # the stall itself: nothing to wait for
        os.kill(proc.pid, signal.SIGCONT)
        assert proc.wait(timeout=60) == 0, (tmp_path / "fly.log").read_text()[-2000:]
    finally:
        end_fly(proc, out, None)
    kinds = {e["event"] for e in read_events(events)}
    assert not kinds & {"link_lost", "fail_silent", "failsafe_hold", "failsafe_land"}, kinds
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["counters"]["fail_silent"] is False
    # the stub held simulated time for us through (nearly all of) the stall, and said so
    assert metrics["simulation_clock"]["paused_wall_s"] >= 0.8 * stall_wall_s, metrics["simulation_clock"]
    held = [
        float(ln.split()[-3])
        for ln in (out / "stub.log").read_text().splitlines()
        if "held time for the GCS" in ln
    ]
    assert max(held) >= 0.8 * stall_wall_s * 1e3, held
    # and B-T2's band (<= 0.04 m from 48 s, test_fly_missions) held through it
    table = np.loadtxt(csv, delimiter=",", skiprows=1)
    rows = table.reshape(-1, 4, table.shape[1])
    band = rows[:, 0, 0] >= 48.0
    assert rows[band][:, 1:, 11].max() <= 0.04
