"""GCS side of one vehicle: telemetry cache, commands, setpoints, heartbeats.

A :class:`VehicleSession` is keyed by (link, system id). It is fed decoded messages by the
:class:`~gcs_formation.mavlink.router.FleetRouter` and writes to its own link and address
only — never pymavlink's ``udpin`` habit of writing every message to every client heard.

Frames: ``LOCAL_POSITION_NED`` is about the vehicle's own EKF origin; HOME_POSITION gives
that home geodetically *and* in the local frame, so the local origin's place in the
mission frame is ``geodetic_to_ned(home) - home.local``. Positions returned by
:meth:`VehicleSession.mission_state` are NED [m] about the mission origin.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from gcs_formation.autopilots.base import CommandSpec
from gcs_formation.geodesy import GeoPoint, geodetic_to_ned
from gcs_formation.mavlink.codec import MavCodec
from gcs_formation.mavlink.link import Link
from gcs_formation.mavlink.messages import (
    CommandAck,
    GlobalPosition,
    Heartbeat,
    HomePosition,
    LocalPosition,
    Setpoint,
    StatusText,
    setpoint_fields,
    telemetry_from_msg,
)

Addr = tuple[str, int]
GCS_SYSTEM_ID = 255
GCS_COMPONENT_ID = 190  # MAV_COMP_ID_MISSIONPLANNER
MAV_TYPE_GCS = 6
MAV_AUTOPILOT_INVALID = 8
PREARM_CHECK_BIT = 0x10000000
MAV_LANDED_STATE_ON_GROUND = 1


@dataclass(frozen=True)
class AckResult:
    """A COMMAND_ACK as received: MAV_RESULT and when [s, our clock]."""

    result: int
    at_s: float


class VehicleSession:
    """One vehicle as seen from the GCS.

    Args:
        system_id: the vehicle's MAVLink system id.
        link: the transport it is reached on.
        addr: its address on that link (None: the link's default peer).
        codec: our encoder for this peer (own sequence numbers).
    """

    def __init__(self, system_id: int, link: Link, addr: Addr | None, codec: MavCodec) -> None:
        self.system_id = system_id
        self.component_id = 1
        self.link = link
        self.addr = addr
        self.codec = codec
        self.heartbeat: Heartbeat | None = None
        self.heartbeat_at_s = -math.inf
        self.local: LocalPosition | None = None
        self.local_at_s = -math.inf
        self.global_pos: GlobalPosition | None = None
        self.global_at_s = -math.inf
        self.home: HomePosition | None = None
        self.prearm_ok: bool | None = None
        self.landed_state: int | None = None
        self.acks: dict[int, AckResult] = {}
        self.status_texts: deque[tuple[float, int, str]] = deque(maxlen=50)
        self.params: dict[str, float] = {}
        self.messages_received = 0
        self.setpoints_sent = 0
        self._origin: GeoPoint | None = None
        self._local_offset: np.ndarray | None = None

    # ------------------------------------------------------------------ receive

    def on_message(self, msg: Any, now_s: float) -> Any:
        """Update the cache from one decoded message; returns its telemetry record or None."""
        self.messages_received += 1
        kind = msg.get_type()
        if kind == "SYS_STATUS":
            self.prearm_ok = bool(msg.onboard_control_sensors_health & PREARM_CHECK_BIT)
            return None
        if kind == "EXTENDED_SYS_STATE":
            self.landed_state = int(msg.landed_state)
            return None
        if kind == "PARAM_VALUE":
            name = msg.param_id.decode() if isinstance(msg.param_id, bytes) else msg.param_id
            self.params[name.rstrip("\x00")] = float(msg.param_value)
            return None
        rec = telemetry_from_msg(msg)
        if isinstance(rec, Heartbeat):
            if rec.component_id == self.component_id or self.heartbeat is None:
                self.heartbeat, self.heartbeat_at_s = rec, now_s
        elif isinstance(rec, LocalPosition):
            if _finite(*rec.pos_ned_m, *rec.vel_ned_m_s):
                self.local, self.local_at_s = rec, now_s
        elif isinstance(rec, GlobalPosition):
            if _finite(rec.lat_deg, rec.lon_deg, rec.alt_amsl_m, *rec.vel_ned_m_s):
                self.global_pos, self.global_at_s = rec, now_s
        elif isinstance(rec, HomePosition):
            if _finite(rec.lat_deg, rec.lon_deg, rec.alt_amsl_m, *rec.pos_ned_m):
                self.home = rec
                self._local_offset = None
        elif isinstance(rec, CommandAck):
            self.acks[rec.command] = AckResult(rec.result, now_s)
        elif isinstance(rec, StatusText):
            self.status_texts.append((now_s, rec.severity, rec.text))
        return rec

    # ------------------------------------------------------------------ state

    @property
    def armed(self) -> bool:
        return bool(self.heartbeat and self.heartbeat.armed)

    @property
    def custom_mode(self) -> int | None:
        return None if self.heartbeat is None else self.heartbeat.custom_mode

    def last_status_text(self, since_s: float = -math.inf) -> str | None:
        """The newest STATUSTEXT received at or after ``since_s``."""
        if self.status_texts and self.status_texts[-1][0] >= since_s:
            return self.status_texts[-1][2]
        return None

    def set_origin(self, origin: GeoPoint) -> None:
        """The mission frame's geodetic origin."""
        self._origin = origin
        self._local_offset = None

    def local_origin_in_mission_ned(self) -> np.ndarray | None:
        """Where this vehicle's LOCAL_POSITION_NED origin sits in the mission frame [m]."""
        if self._local_offset is None and self.home is not None and self._origin is not None:
            home = GeoPoint(self.home.lat_deg, self.home.lon_deg, self.home.alt_amsl_m)
            self._local_offset = geodetic_to_ned(home, self._origin) - np.asarray(self.home.pos_ned_m)
        return self._local_offset

    def mission_state(self) -> tuple[np.ndarray, np.ndarray, float] | None:
        """(position NED [m] in the mission frame, velocity NED [m/s], time heard [s]).

        Prefers LOCAL_POSITION_NED (float precision) shifted by the home offset; falls back
        to GLOBAL_POSITION_INT (1e-7 deg, mm, cm/s). None until we know enough.
        """
        offset = self.local_origin_in_mission_ned()
        if self.local is not None and offset is not None:
            pos = np.asarray(self.local.pos_ned_m) + offset
            return pos, np.asarray(self.local.vel_ned_m_s, dtype=float), self.local_at_s
        if self.global_pos is not None and self._origin is not None:
            g = self.global_pos
            pos = geodetic_to_ned(GeoPoint(g.lat_deg, g.lon_deg, g.alt_amsl_m), self._origin)
            return pos, np.asarray(g.vel_ned_m_s, dtype=float), self.global_at_s
        return None

    def altitude_above_home_m(self) -> float | None:
        if self.local is not None and self.home is not None:
            return float(self.home.pos_ned_m[2] - self.local.pos_ned_m[2])
        if self.global_pos is not None:
            return self.global_pos.alt_rel_home_m
        return None

    # ------------------------------------------------------------------ send

    def _send(self, name: str, fields: dict[str, Any]) -> None:
        self.link.send(self.codec.encode(name, fields), self.addr)

    def send_command(self, spec: CommandSpec, confirmation: int = 0) -> None:
        """COMMAND_LONG to this vehicle; forget any older ack of the same command."""
        self.acks.pop(spec.command, None)
        p = spec.params
        self._send("COMMAND_LONG", {
            "target_system": self.system_id, "target_component": self.component_id,
            "command": spec.command, "confirmation": confirmation,
            "param1": p[0], "param2": p[1], "param3": p[2], "param4": p[3], "param5": p[4],
            "param6": p[5], "param7": p[6],
        })

    def send_setpoint(self, sp: Setpoint, time_boot_ms: int = 0) -> None:
        name, fields = setpoint_fields(sp, self.system_id, self.component_id, time_boot_ms)
        self._send(name, fields)
        self.setpoints_sent += 1

    def send_heartbeat(self) -> None:
        self._send("HEARTBEAT", {"type": MAV_TYPE_GCS, "autopilot": MAV_AUTOPILOT_INVALID,
                                 "base_mode": 0, "custom_mode": 0, "system_status": 4,
                                 "mavlink_version": 3})

    def set_param(self, name: str, value: float) -> None:
        self._send("PARAM_SET", {"target_system": self.system_id,
                                 "target_component": self.component_id,
                                 "param_id": name.encode(), "param_value": float(value),
                                 "param_type": 9})  # MAV_PARAM_TYPE_REAL32


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)
