"""Our followers behind a scripted leader on real ArduCopter SITL: ArduCopter FOLLOW's job, measured.

The scenario ArduCopter's own FOLLOW mode was measured on (issue 10), flown by ``fly`` with
``missions/follow_external.yaml`` (the DES diamond, slots turning with the leader's heading;
``--frame course`` flies a copy turning with its course):

* four ArduCopter SITL instances (``gcs_formation.simulators.ardupilot_sitl``); each one's
  SERIAL0 goes through a relay (``sitl_stub.relay.LossyRelay``, clean, a thread here) to the
  ``--connect`` port of ``gcs-formation fly``, run as a user runs it (its own process: the
  observer's parsing must not share its interpreter), its SERIAL1 to an **observer** of
  ours (pymavlink, not our codec), which records every vehicle's LOCAL_POSITION_NED at
  10 Hz, its EKF origin and the leader's GLOBAL_POSITION_INT heading;
* a **pilot** flies the leader (vehicle 1) over that second link, as a person or another
  program would: GUIDED, arm, take off, then the legs of :data:`LEGS` as velocity setpoints
  with yaw along the course, timed in the leader's own simulated time. For the two loss
  legs it cuts the leader's downlink to ``fly`` at the relay for 10 s (the leader flies on);
* the error is **true error** from the observer: each follower's position against its slot
  at the leader's position, turned by the leader's heading (or course, in the course frame:
  the mission's ``formation.frame``), the vehicles' clocks put on one
  time line (each instance's boot time mapped to wall time by the earliest arrivals).

Prints one JSON document: the machine, per leg the figures the issue's bars are about,
FOLLOW's figures (measured on the same firmware, from the issue) and the bars beside them.

Usage: ``python bench/follow_compare.py [--ardupilot PATH] [--speedup 3] [--out DIR] [--frame F]``
(``GCS_FORMATION_ARDUPILOT_SITL`` by default; about 3 minutes on 2 cores). At 5x a slow
host starves ``fly`` (law samples skipped, a stall that ends the flight, as it should):
``metrics.json`` of the flight, under ``--out``, says so.

"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from pymavlink import mavutil

from gcs_formation.errors import FormationError
from gcs_formation.geodesy import GeoPoint, geodetic_to_ned
from gcs_formation.laws.leader_frame import course_yaw_rad
from gcs_formation.mission.loader import load_mission
from gcs_formation.mission.schema import NamedShape
from gcs_formation.mission.shapes import shape_offsets_frd
from gcs_formation.simulators import ardupilot_sitl
from sitl_stub.relay import LossyRelay

ROOT = Path(__file__).resolve().parent.parent
MISSION = ROOT / "missions" / "follow_external.yaml"
OBSERVER_RATE_HZ = 10.0  # simulated; x5 on the wall, parsed in Python beside four SITLs
COURSE_MIN_SPEED_M_S = 0.5  # the mission's formation.course_min_speed_m_s (its default)
CIRCLE_RADIUS_M = 90.0
FLY_TIMEOUT_S = 900.0  # wall: the flight is ~2 min at 5x; a hang guard only


@dataclass(frozen=True)
class Leg:
    """One manoeuvre of the leader: speed [m/s] and course rate [rad/s] from the course it
    starts on plus ``turn_deg``; ``cut_s``: the leader's data lost over this part of the leg
    [s]; figures read over ``steady_from_s`` to :data:`LEG_END_GUARD_S` before the leg's
    end [s, leg time]."""

    name: str
    duration_s: float
    speed_m_s: float
    turn_deg: float = 0.0
    course_rate_rad_s: float = 0.0
    cut_s: tuple[float, float] | None = None
    steady_from_s: float = 0.0


#: a leg's steady window ends this long before the next leg [s]: the pilot's next command
#: reaches the leader up to one of its telemetry periods (0.1 s) before the leg start it
#: records, and the next manoeuvre is not this leg's steady state (a straight leg's
#: 0.02 m read 0.073 m on its last sample, the turn already begun)
LEG_END_GUARD_S = 0.5

LEGS = (
    Leg("straight_3", 40.0, 3.0, steady_from_s=20.0),
    Leg("turn_90_3", 30.0, 3.0, turn_deg=90.0),
    Leg("loss_straight_3", 40.0, 3.0, cut_s=(10.0, 20.0), steady_from_s=10.0),
    Leg("circle_1", 90.0, 1.0, course_rate_rad_s=1.0 / CIRCLE_RADIUS_M, steady_from_s=40.0),
    Leg(
        "loss_circle_1",
        40.0,
        1.0,
        course_rate_rad_s=1.0 / CIRCLE_RADIUS_M,
        cut_s=(10.0, 20.0),
        steady_from_s=10.0,
    ),
    Leg("circle_5", 60.0, 5.0, course_rate_rad_s=5.0 / CIRCLE_RADIUS_M, steady_from_s=30.0),
)
#: ArduCopter FOLLOW on the same SITL (issue 10: FOLL_ACCEL_H 0, offsets on the heading) [m]
FOLLOW = {
    "straight_3": "0.01-0.03 steady",
    "turn_90_3": "peak 15-22, under 1 m after 5.5-6.3 s",
    "loss_straight_3": "18-21.5 after 10 s",
    "circle_1": "0.16-0.23",
    "loss_circle_1": "18-21.5 after 10 s",
    "circle_5": "0.66-0.92 (peak 1.3-2.1)",
}
BARS = {
    "straight_3": "<= 0.02 steady",
    "turn_90_3": "peak <= 5, under 1 m within 4 s",
    "loss_straight_3": "<= 0.5 throughout",
    "circle_1": "<= 0.1",
    "loss_circle_1": "<= 0.5 throughout",
    "circle_5": "<= 0.3",
}


# --------------------------------------------------------------------------- observer


@dataclass
class Track:
    """What the observer heard of one vehicle: LOCAL_POSITION_NED rows (wall arrival [s],
    boot time [s], x, y, z [m], vx, vy, vz [m/s]) in its EKF frame, and that frame's origin."""

    rows: list[tuple[float, ...]] = field(default_factory=list)
    #: GLOBAL_POSITION_INT headings (boot time [s], hdg [rad]), the leader's only
    headings: list[tuple[float, float]] = field(default_factory=list)
    origin: GeoPoint | None = None
    armed: bool = False
    mode: int = -1
    texts: list[str] = field(default_factory=list)


class Observer(threading.Thread):
    """Reads every vehicle's SERIAL1 (pymavlink, ``udpin`` on the port the instance sends
    to), asks for LOCAL_POSITION_NED and the EKF origin until they come, records them."""

    def __init__(self, ports: dict[int, int], mission_origin: GeoPoint) -> None:
        super().__init__(name="observer", daemon=True)
        self.mission_origin = mission_origin
        self.conns = {
            v: mavutil.mavlink_connection(f"udpin:127.0.0.1:{p}", source_system=254, dialect="ardupilotmega")
            for v, p in ports.items()
        }
        self.tracks = {v: Track() for v in ports}
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self.error: str | None = None

    def latest(self, vid: int) -> tuple[float, ...] | None:
        with self.lock:
            rows = self.tracks[vid].rows
            return rows[-1] if rows else None

    def origin_ne_m(self, vid: int) -> np.ndarray | None:
        """Vehicle ``vid``'s EKF origin North/East in the mission frame [m] (None: not known)."""
        origin = self.tracks[vid].origin
        return None if origin is None else geodetic_to_ned(origin, self.mission_origin)[:2]

    def now_ne_m(self, vid: int) -> np.ndarray | None:
        """Vehicle ``vid``'s latest North/East in the mission frame [m] (None: not known)."""
        row, origin = self.latest(vid), self.origin_ne_m(vid)
        return None if row is None or origin is None else origin + np.array(row[2:4])

    def run(self) -> None:
        try:
            asked = 0.0
            while not self.stop.is_set():
                now = time.monotonic()
                if now - asked > 1.0:  # resent until seen: a request can be lost or early
                    asked = now
                    self._ask()
                got = 0
                for vid, conn in self.conns.items():
                    while (m := conn.recv_match(blocking=False)) is not None:
                        got += 1
                        self._take(vid, m, time.monotonic())
                if not got:
                    time.sleep(0.001)
        except Exception as exc:  # reported by the caller, never swallowed
            self.error = repr(exc)

    def _ask(self) -> None:
        for vid, conn in self.conns.items():
            if conn.target_system == 0:  # not heard yet: nowhere to send
                continue
            t = self.tracks[vid]
            if len(t.rows) < 2 or time.monotonic() - t.rows[-1][0] > 1.0:
                conn.mav.command_long_send(
                    vid, 1, 511, 0, 32, 1e6 / OBSERVER_RATE_HZ, 0, 0, 0, 0, 0
                )  # MAV_CMD_SET_MESSAGE_INTERVAL LOCAL_POSITION_NED
            stale = len(t.headings) < 2 or (bool(t.rows) and t.headings[-1][0] < t.rows[-1][1] - 1.0)
            if vid == 1 and stale:
                conn.mav.command_long_send(
                    vid, 1, 511, 0, 33, 1e6 / OBSERVER_RATE_HZ, 0, 0, 0, 0, 0
                )  # MAV_CMD_SET_MESSAGE_INTERVAL GLOBAL_POSITION_INT: the leader's heading
            if t.origin is None:
                conn.mav.command_long_send(vid, 1, 512, 0, 49, 0, 0, 0, 0, 0, 0)  # GPS_GLOBAL_ORIGIN
            conn.mav.heartbeat_send(6, 8, 0, 0, 4)

    def _take(self, vid: int, m: Any, wall_s: float) -> None:
        kind = m.get_type()
        t = self.tracks[vid]
        with self.lock:
            if kind == "LOCAL_POSITION_NED":
                t.rows.append((wall_s, m.time_boot_ms / 1000.0, m.x, m.y, m.z, m.vx, m.vy, m.vz))
            elif kind == "GLOBAL_POSITION_INT" and m.hdg != 65535:
                t.headings.append((m.time_boot_ms / 1000.0, math.radians(m.hdg / 100.0)))
            elif kind == "GPS_GLOBAL_ORIGIN":
                t.origin = GeoPoint(m.latitude / 1e7, m.longitude / 1e7, m.altitude / 1000.0)
            elif kind == "HEARTBEAT" and m.get_srcComponent() == 1:
                t.armed = bool(m.base_mode & 128)
                t.mode = int(m.custom_mode)
            elif kind == "STATUSTEXT":
                t.texts.append(m.text)


# --------------------------------------------------------------------------- pilot


class Pilot(threading.Thread):
    """Flies the leader over the observer's link to it: GUIDED, arm, take off to 10 m, waits
    for the followers in their slots, then the legs; holds until told to land."""

    def __init__(self, observer: Observer, relay: LossyRelay, offsets_frd_m: np.ndarray) -> None:
        super().__init__(name="pilot", daemon=True)
        self.obs = observer
        self.conn = observer.conns[1]
        self.relay = relay
        self.offsets = offsets_frd_m
        self.leg_starts_s: dict[str, float] = {}  # leader boot time [s]
        self.cuts_s: list[tuple[float, float]] = []
        self.legs_done = threading.Event()
        self.land = threading.Event()
        self.error: str | None = None
        self._course = 0.0  # the course last commanded [rad]
        self._in_slots_since: float | None = None  # leader boot time [s]
        self._sent_at = 0.0  # when the last command was sent [s, monotonic]

    def run(self) -> None:
        try:
            self._until(lambda: self.obs.tracks[1].origin is not None, 300.0, "the leader's EKF origin")
            self._until(lambda: self._command_until(176, 1, 4, check=lambda t: t.mode == 4), 60.0, "GUIDED")
            self._until(lambda: self._command_until(400, 1, check=lambda t: t.armed), 120.0, "armed")
            self._until(
                lambda: self._command_until(22, 0, 0, 0, 0, 0, 0, 10.0, check=lambda t: t.rows[-1][4] < -9.7),
                120.0,
                "the leader at 10 m",
            )
            self._until(self._followers_in_slots, 600.0, "the followers in their slots")
            self._fly_legs()
            self.legs_done.set()
            while not self.land.wait(0.05):
                self._send_velocity(0.0, self._course)
            self._command_until(176, 1, 9, check=lambda t: t.mode == 9)  # LAND
        except Exception as exc:  # reported by the caller, never swallowed
            self.error = repr(exc)
            self.legs_done.set()

    def _until(self, cond: Any, wall_timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + wall_timeout_s
        while not cond():
            if time.monotonic() > deadline:
                raise TimeoutError(f"pilot: {what} not reached; leader said {self.obs.tracks[1].texts[-3:]}")
            if self.obs.error:
                raise RuntimeError(self.obs.error)
            time.sleep(0.05)

    def _command_until(self, command: int, *params: float, check: Any) -> bool:
        t = self.obs.tracks[1]
        if t.rows and check(t):
            return True
        now = time.monotonic()
        if now - self._sent_at > 1.0:  # resent each second until it shows
            self._sent_at = now
            p = list(params) + [0.0] * (7 - len(params))
            self.conn.mav.command_long_send(1, 1, command, 0, *p)
        return False

    def _followers_in_slots(self) -> bool:
        """All followers within 1 m of their slots and at 10 m, for 5 s of leader time."""
        lead, lead_ne = self.obs.latest(1), self.obs.now_ne_m(1)
        if lead is None or lead_ne is None:
            return False
        ok = True
        for k, vid in enumerate(sorted(self.obs.tracks)[1:]):
            row, here = self.obs.latest(vid), self.obs.now_ne_m(vid)
            slot = lead_ne + self.offsets[k, :2]  # the leader faces North here
            ok &= row is not None and here is not None and abs(row[4] + 10.0) < 0.5
            ok &= here is not None and bool(np.linalg.norm(here - slot) < 1.0)
        if not ok:
            self._in_slots_since = None
            return False
        self._in_slots_since = self._in_slots_since or lead[1]
        return lead[1] - self._in_slots_since >= 5.0

    def _fly_legs(self) -> None:
        course = 0.0  # the leader starts facing North
        for leg in LEGS:
            course += math.radians(leg.turn_deg)
            start = self._leader_time_s()
            self.leg_starts_s[leg.name] = start
            cut_open = False
            while (t_leg := self._leader_time_s() - start) < leg.duration_s:
                self._course = course + leg.course_rate_rad_s * t_leg
                cut = leg.cut_s is not None and leg.cut_s[0] <= t_leg < leg.cut_s[1]
                if cut != cut_open:
                    self.relay.cut(0, "down", cut)
                    if cut:
                        self.cuts_s.append((start + t_leg, math.nan))
                    else:
                        self.cuts_s[-1] = (self.cuts_s[-1][0], start + t_leg)
                    cut_open = cut
                self._send_velocity(leg.speed_m_s, self._course)
                time.sleep(0.02)
            if cut_open:
                self.relay.cut(0, "down", False)
                self.cuts_s[-1] = (self.cuts_s[-1][0], self._leader_time_s())
            course = self._course

    def _leader_time_s(self) -> float:
        row = self.obs.latest(1)
        assert row is not None
        return row[1]

    def _send_velocity(self, speed_m_s: float, course_rad: float) -> None:
        vn, ve = speed_m_s * math.cos(course_rad), speed_m_s * math.sin(course_rad)
        # LOCAL_NED, velocity and yaw (type_mask 2503): the leader faces its course
        self.conn.mav.set_position_target_local_ned_send(
            0, 1, 1, 1, 2503, 0, 0, 0, vn, ve, 0, 0, 0, 0, course_rad, 0
        )
        self.conn.mav.heartbeat_send(6, 8, 0, 0, 4)


# --------------------------------------------------------------------------- true error


def wall_of_boot(rows: np.ndarray, rate_half: int = 100, min_half: int = 25) -> np.ndarray:
    """Each sample's send time on the wall clock [s] from its boot time [s] (rows: wall
    arrival, boot, ...): a datagram is never early and often late (the scheduler), so the
    earliest arrivals nearby, moved along the instance's local rate, say when it was sent."""
    w, b = rows[:, 0], rows[:, 1]
    n = len(w)
    out = np.empty(n)
    for k in range(n):
        lo, hi = max(0, k - rate_half), min(n, k + rate_half + 1)
        rate = (b[hi - 1] - b[lo]) / max(w[hi - 1] - w[lo], 1e-9)  # simulated s per wall s
        lo, hi = max(0, k - min_half), min(n, k + min_half + 1)
        out[k] = np.min(w[lo:hi] - (b[lo:hi] - b[k]) / max(rate, 1e-9))
    return np.maximum.accumulate(out)


def track_velocity(boot_s: np.ndarray, ne_m: np.ndarray, half_s: float = 0.5) -> np.ndarray:
    """Velocity over ground (K, 3) NED [m/s] from positions (K, 2) [m] at boot times (K,)
    [s], central differences over +-``half_s``. The course is taken from this, not from
    the reported velocity: ArduCopter SITL's is turned off its track (19 mrad on the 1 m/s
    circle, 20 m behind the leader 0.38 m)."""
    lo = np.searchsorted(boot_s, boot_s - half_s)
    hi = np.minimum(np.searchsorted(boot_s, boot_s + half_s, side="right") - 1, len(boot_s) - 1)
    dt = np.maximum(boot_s[hi] - boot_s[lo], 1e-9)
    vel = np.zeros((len(boot_s), 3))
    vel[:, :2] = (ne_m[hi] - ne_m[lo]) / dt[:, None]
    return vel


def leader_frame_yaw_rad(
    lead: np.ndarray, lead_ne_m: np.ndarray, headings: np.ndarray, frame: str
) -> np.ndarray:
    """The formation frame's yaw [rad] at each of the leader's LOCAL_POSITION_NED rows
    ``lead`` (K, 8), at North/East ``lead_ne_m`` (K, 2) [m]: 'heading', its GLOBAL_POSITION_INT
    ``headings`` (boot time [s], hdg [rad]) interpolated on its boot time (FOLLOW's measure:
    offsets on the heading); 'course', its course over ground."""
    if frame == "heading":
        if len(headings) < 2:
            raise RuntimeError("observer: the leader's GLOBAL_POSITION_INT (heading) never came")
        return np.interp(lead[:, 1], headings[:, 0], np.unwrap(headings[:, 1]))
    return course_yaw_rad(track_velocity(lead[:, 1], lead_ne_m), 0.0, COURSE_MIN_SPEED_M_S)


def true_errors(obs: Observer, offsets_frd_m: np.ndarray, frame: str) -> tuple[np.ndarray, np.ndarray]:
    """At each of the leader's samples: its boot time (K,) [s] and each follower's distance
    from its slot (K, n) [m], horizontal, slots turned by the leader's heading or course
    (``frame``, the mission's formation.frame)."""
    with obs.lock:  # one snapshot: the observer may still be recording
        lead, headings = np.array(obs.tracks[1].rows), np.array(obs.tracks[1].headings)
    lead_wall = wall_of_boot(lead)
    lead_ne = obs.origin_ne_m(1) + lead[:, 2:4]
    psi = leader_frame_yaw_rad(lead, lead_ne, headings, frame)
    turn = np.exp(1j * psi)[:, None] * (offsets_frd_m[:, 0] + 1j * offsets_frd_m[:, 1])[None, :]
    slots = (lead_ne[:, 0] + 1j * lead_ne[:, 1])[:, None] + turn
    err = np.full(slots.shape, np.nan)
    for k, vid in enumerate(sorted(obs.tracks)[1:]):
        with obs.lock:
            f = np.array(obs.tracks[vid].rows)
        f_wall = wall_of_boot(f)
        ne = obs.origin_ne_m(vid) + f[:, 2:4]
        inside = (lead_wall >= f_wall[0]) & (lead_wall <= f_wall[-1])
        at = np.interp(lead_wall, f_wall, ne[:, 0]) + 1j * np.interp(lead_wall, f_wall, ne[:, 1])
        err[:, k] = np.where(inside, np.abs(at - slots[:, k]), np.nan)
    return lead[:, 1], err


def leg_figures(t_s: np.ndarray, err: np.ndarray, pilot: Pilot) -> dict[str, dict[str, Any]]:
    """Per leg: the worst follower's error over its steady part (max, mean [m]); the turn's
    peak and when it was last above 1 m; a loss leg's error at the data's return [m]."""
    known = ~np.isnan(err).all(axis=1)  # a leader sample with no follower heard around it
    t_s, err = t_s[known], err[known]
    worst = err.max(axis=1)
    out: dict[str, dict[str, Any]] = {}
    for leg in LEGS:
        start = pilot.leg_starts_s.get(leg.name)
        if start is None:
            continue
        in_leg = (t_s >= start) & (t_s < start + leg.duration_s)
        steady = (
            in_leg & (t_s >= start + leg.steady_from_s) & (t_s < start + leg.duration_s - LEG_END_GUARD_S)
        )
        fig: dict[str, Any] = {
            "max_m": round(float(np.nanmax(worst[steady])), 4),
            "mean_m": round(float(np.nanmean(worst[steady])), 4),
        }
        if leg.turn_deg:
            above = t_s[in_leg & (worst > 1.0)]
            fig["peak_m"] = round(float(np.nanmax(worst[in_leg])), 3)
            fig["under_1m_after_s"] = round(float(above.max() - start), 2) if above.size else 0.0
        if leg.cut_s is not None:
            back = start + leg.cut_s[1]
            fig["at_return_m"] = round(float(np.nanmax(worst[(t_s >= back) & (t_s < back + 1.0)])), 4)
        fig["follow_m"], fig["bar_m"] = FOLLOW[leg.name], BARS[leg.name]
        out[leg.name] = fig
    return out


# --------------------------------------------------------------------------- the flight


def _reserve_udp_port() -> socket.socket:
    """A socket bound to a free 127.0.0.1 port, held until ``fly`` is about to bind it: a
    port probed and released at once was handed out again to the relay's or the SITL's own
    ephemeral sockets in the meantime ('cannot bind UDP 127.0.0.1:58452', once in a tier)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s


@dataclass
class FollowRun:
    """One flight of the scenario: the figures, and what a test looks at besides."""

    legs: dict[str, dict[str, Any]]
    fly_ok: bool
    fly_error: str | None
    pilot_error: str | None
    cuts_s: list[tuple[float, float]]
    relay_dropped: int
    t_s: np.ndarray
    err_m: np.ndarray
    wall_s: float
    frame: str


def fly_command(*args: str) -> list[str]:
    """``gcs-formation ARGS`` from this interpreter's environment."""
    script = shutil.which("gcs-formation", path=str(Path(sys.executable).parent))
    return [script, *args] if script else [sys.executable, "-m", "gcs_formation.cli", *args]


def mission_in_frame(out: Path, frame: str | None) -> Path:
    """:data:`MISSION`, or a copy of it in ``out`` with ``formation.frame: frame``."""
    if frame is None or getattr(load_mission(MISSION).formation, "frame", None) == frame:
        return MISSION
    doc = yaml.safe_load(MISSION.read_text())
    doc["formation"]["frame"] = frame
    path = out / f"{MISSION.stem}_{frame}.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def fly_scenario(binary: Path | str | None, speedup: float, out: Path, frame: str | None = None) -> FollowRun:
    """Fly :data:`LEGS` once on four ArduCopter SITL instances (see the module's text), the
    mission's formation in ``frame`` (None: as the mission says)."""
    out.mkdir(parents=True, exist_ok=True)
    path = mission_in_frame(out, frame)
    mission = load_mission(path)
    frame = str(getattr(mission.formation, "frame", "fixed"))
    shape = getattr(mission.formation, "shape", None)
    if not isinstance(shape, NamedShape) or frame == "fixed":
        raise FormationError(
            f"{path}: the bench needs formation.shape (the FOLLOW offsets) in a turning frame"
        )
    offsets = shape_offsets_frd(shape, len(mission.vehicles) - 1)
    ids = [v.id for v in mission.vehicles]
    reserved = [_reserve_udp_port() for _ in ids]
    fly_ports = [int(s.getsockname()[1]) for s in reserved]
    wall0 = time.monotonic()
    relay = LossyRelay([(0, ("127.0.0.1", p)) for p in fly_ports]).start()
    run = fly = None
    observer = pilot = None
    try:
        run = ardupilot_sitl.start(
            mission, out, speedup, binary=binary, observer=True, serial0_ports=relay.ports
        )
        for link in run.observer_links.values():  # the observer is pymavlink: it binds them itself
            link.close()
        observer = Observer(run.info["observer_ports"], run.origin)
        observer.start()
        pilot = Pilot(observer, relay, offsets)
        pilot.start()
        connect = [f"--connect={v}=udpin:127.0.0.1:{p}" for v, p in zip(ids, fly_ports, strict=True)]
        args = ["fly", str(path), *connect, "--speedup", f"{speedup:g}", "--out", str(out / "fly")]
        for s in reserved:  # released for fly, last (everything else is bound by now)
            s.close()
        with (out / "fly.log").open("wb") as log:
            fly = subprocess.Popen(
                fly_command(*args, "--quiet", "--no-plots"), stdout=log, stderr=subprocess.STDOUT, cwd=ROOT
            )
            code = fly.wait(timeout=FLY_TIMEOUT_S)
        pilot.land.set()
        pilot.join(timeout=30.0)
        metrics = json.loads((out / "fly" / "metrics.json").read_text())
        t_s, err = true_errors(observer, offsets, frame)
        heard: dict[str, Any] = {
            "t_s": t_s,
            "err_m": err,
            "leg_starts_s": np.array([pilot.leg_starts_s.get(leg.name, np.nan) for leg in LEGS]),
        }
        for v, tr in observer.tracks.items():
            heard[f"rows_{v}"], heard[f"origin_ne_{v}"] = np.array(tr.rows), observer.origin_ne_m(v)
            heard[f"headings_{v}"] = np.array(tr.headings)
        np.savez_compressed(out / "observed.npz", **heard)  # for a second look at the figures
        return FollowRun(
            legs=leg_figures(t_s, err, pilot),
            fly_ok=code == 0 and bool(metrics["ok"]),
            fly_error=metrics["error"],
            pilot_error=pilot.error or observer.error,
            cuts_s=list(pilot.cuts_s),
            relay_dropped=relay.counters(0, "down").dropped,
            t_s=t_s,
            err_m=err,
            wall_s=round(time.monotonic() - wall0, 1),
            frame=frame,
        )
    finally:
        if fly is not None and fly.poll() is None:
            fly.send_signal(signal.SIGTERM)  # fly holds, lands and stops what it started
            fly.wait(timeout=120)
        if pilot is not None:
            pilot.land.set()
        if observer is not None:
            observer.stop.set()
            observer.join(timeout=5.0)
            for conn in observer.conns.values():
                conn.close()
        if run is not None:
            run.stop()
        relay.stop()
        for s in reserved:
            s.close()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--ardupilot", default=None, help=f"arducopter SITL binary (default ${ardupilot_sitl.BINARY_ENV})"
    )
    p.add_argument(
        "--speedup",
        type=float,
        default=3.0,
        help="ArduPilot --speedup (default 3: headroom for fly on 2 cores)",
    )
    p.add_argument("--out", type=Path, default=None, help="keep the flight's files here")
    p.add_argument(
        "--frame",
        choices=("heading", "course"),
        default=None,
        help="fly the formation in this formation.frame (default: the mission's); the true "
        "error turns the slots with the same",
    )
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="follow-compare-") as tmp:
        out = args.out or Path(tmp)
        try:
            r = fly_scenario(args.ardupilot, args.speedup, out, args.frame)
        except FormationError as exc:  # no binary, a process that would not start
            print(f"follow_compare: error: {exc}", file=sys.stderr)
            return 2
    doc = {
        "bench": "follow_compare",
        "machine": {
            "cpus": os.cpu_count(),
            "platform": platform.platform(),
            "python": sys.version.split()[0],
        },
        "firmware": "ArduCopter SITL (GCS_FORMATION_ARDUPILOT_SITL)",
        "speedup": args.speedup,
        "mission": f"missions/follow_external.yaml (DES diamond, formation.frame: {r.frame})",
        "fly_ok": r.fly_ok,
        "fly_error": r.fly_error,
        "pilot_error": r.pilot_error,
        "leader_data_cut_s": r.cuts_s,
        "leader_datagrams_dropped_at_the_relay": r.relay_dropped,
        "legs": r.legs,
        "wall_s": r.wall_s,
    }
    print(json.dumps(doc, indent=1))
    return 0 if r.fly_ok and r.pilot_error is None else 1


if __name__ == "__main__":
    sys.exit(main())
