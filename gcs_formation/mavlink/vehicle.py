"""GCS side of one vehicle: telemetry cache, commands, setpoints, heartbeats.

A :class:`VehicleSession` is keyed by (link, system id). It is fed decoded messages by the
:class:`~gcs_formation.mavlink.router.FleetRouter` and writes to its own link and address
only — never pymavlink's ``udpin`` habit of writing every message to every client heard.

Frames: ``LOCAL_POSITION_NED`` is about the vehicle's own EKF origin; HOME_POSITION gives
that home geodetically *and* in the local frame, so the local origin's place in the
mission frame is ``geodetic_to_ned(home) - home.local``. Positions returned by
:meth:`VehicleSession.mission_state` are NED [m] about the mission origin.

Hot path: the router's fast decoder hands LOCAL_POSITION_NED, GLOBAL_POSITION_INT and
HEARTBEAT payloads straight to :meth:`VehicleSession.on_local_position_ned`,
:meth:`~VehicleSession.on_global_position_int` and :meth:`~VehicleSession.on_heartbeat`,
which keep the unpacked field tuples; :attr:`~VehicleSession.local` and
:attr:`~VehicleSession.global_pos` build their records from them only when read.
Setpoints are packed by a per-vehicle
:class:`~gcs_formation.mavlink.fastpath.SetpointEncoder` (bytes identical to the codec's).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from gcs_formation.autopilots.base import CommandSpec
from gcs_formation.autopilots.mavlink_ids import (
    MAV_AUTOPILOT_INVALID,
    MSG_GLOBAL_POSITION_INT,
    MSG_HEARTBEAT,
    MSG_LOCAL_POSITION_NED,
)
from gcs_formation.geodesy import GeoPoint, geodetic_to_ned
from gcs_formation.mavlink.boot_clock import BootClock
from gcs_formation.mavlink.codec import MavCodec
from gcs_formation.mavlink.fastpath import FrameTemplate, SetpointEncoder
from gcs_formation.mavlink.link import Link
from gcs_formation.mavlink.messages import (
    MASK_ACCEL,
    MASK_ALL,
    MASK_POSITION,
    MASK_VELOCITY,
    MASK_YAW,
    MASK_YAW_RATE,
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
PREARM_CHECK_BIT = 0x10000000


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

    Telemetry attributes (``None`` / ``-inf`` until heard): :attr:`heartbeat` (of the
    autopilot component, or the first one heard) and ``heartbeat_at_s``; :attr:`local`
    and ``local_at_s``; :attr:`global_pos` and ``global_at_s``; ``home``; ``acks``
    (command -> :class:`AckResult`); ``status_texts`` ((time, severity, text), newest
    last). Times are the caller's clock [s]. Non-finite positions are ignored.
    ``*_at_s`` are receive times (link age); ``local_sampled_s`` / ``global_sampled_s``
    are when the position was taken, from its ``time_boot_ms`` (:class:`BootClock`).
    """

    def __init__(self, system_id: int, link: Link, addr: Addr | None, codec: MavCodec) -> None:
        self.system_id = system_id
        #: the mission's id of this vehicle (the runner sets it; the system id until then)
        self.vehicle_id = system_id
        self.component_id = 1
        self.link = link
        self.addr = addr
        self.codec = codec
        self.heartbeat: Heartbeat | None = None
        self.heartbeat_at_s = -math.inf
        # LOCAL_POSITION_NED (time_boot_ms, x, y, z, vx, vy, vz), record built on demand
        self._local_fields: tuple[float, ...] | None = None
        self._local_rec: LocalPosition | None = None
        self.local_at_s = -math.inf
        self.local_sampled_s = -math.inf
        self.boot_clock = BootClock()
        # GLOBAL_POSITION_INT (time_boot_ms, lat, lon, alt, relative_alt, vx, vy, vz, hdg)
        self._global_fields: tuple[int, ...] | None = None
        self._global_rec: GlobalPosition | None = None
        self.global_at_s = -math.inf
        self.global_sampled_s = -math.inf
        self.home: HomePosition | None = None
        self.prearm_ok: bool | None = None
        self.landed_state: int | None = None
        self.acks: dict[int, AckResult] = {}
        self.status_texts: deque[tuple[float, int, str]] = deque(maxlen=50)
        self.params: dict[str, float] = {}
        self.param_types: dict[str, int] = {}
        self.messages_received = 0
        #: messages received per MAVLink message id (stream requests are verified by them)
        self.message_counts: dict[int, int] = {}
        self.setpoints_sent = 0
        self._origin: GeoPoint | None = None
        self._local_offset: np.ndarray | None = None
        self._offset_xyz: tuple[float, float, float] | None = None
        self.fast_path = True  # False: every frame through pymavlink (for comparisons)
        self._sp_encoder: SetpointEncoder | None = None
        self._hb_template: FrameTemplate | None = None

    # ------------------------------------------------------------------ telemetry records

    @property
    def local(self) -> LocalPosition | None:
        """The latest finite LOCAL_POSITION_NED (vehicle's own origin), or None."""
        rec = self._local_rec
        if rec is None and self._local_fields is not None:
            rec = self._local_rec = local_position_record(self.system_id, self._local_fields)
        return rec

    @local.setter
    def local(self, rec: LocalPosition | None) -> None:
        self._local_rec = rec
        self._local_fields = (
            None if rec is None else (rec.time_boot_s * 1e3, *rec.pos_ned_m, *rec.vel_ned_m_s)
        )

    @property
    def global_pos(self) -> GlobalPosition | None:
        """The latest GLOBAL_POSITION_INT in SI units, or None."""
        rec = self._global_rec
        if rec is None and self._global_fields is not None:
            rec = self._global_rec = global_position_record(self.system_id, self._global_fields)
        return rec

    @global_pos.setter
    def global_pos(self, rec: GlobalPosition | None) -> None:
        self._global_rec = rec
        self._global_fields = None  # readers use the record itself

    # ------------------------------------------------------------------ receive

    def on_local_position_ned(self, fields: tuple[float, ...], now_s: float) -> None:
        """LOCAL_POSITION_NED payload in wire order (time_boot_ms, x, y, z, vx, vy, vz)."""
        self.messages_received += 1
        counts = self.message_counts
        counts[MSG_LOCAL_POSITION_NED] = counts.get(MSG_LOCAL_POSITION_NED, 0) + 1
        s = fields[1] + fields[2] + fields[3] + fields[4] + fields[5] + fields[6]
        # why: a sum of float32 values cannot overflow a double, so it is finite exactly
        # when every term is (inf - inf and nan are not 0): one test instead of six.
        if s - s == 0.0:
            self._local_fields = fields
            self._local_rec = None
            self.local_at_s = now_s
            self.local_sampled_s = self.boot_clock.sampled_at(fields[0], now_s)

    def on_global_position_int(self, fields: tuple[int, ...], now_s: float) -> None:
        """GLOBAL_POSITION_INT payload in wire order (time_boot_ms, lat, lon, alt,
        relative_alt, vx, vy, vz, hdg): integers, always finite."""
        self.messages_received += 1
        counts = self.message_counts
        counts[MSG_GLOBAL_POSITION_INT] = counts.get(MSG_GLOBAL_POSITION_INT, 0) + 1
        self._global_fields = fields
        self._global_rec = None
        self.global_at_s = now_s
        self.global_sampled_s = self.boot_clock.sampled_at(fields[0], now_s)

    def on_heartbeat(self, component_id: int, fields: tuple[int, ...], now_s: float) -> Heartbeat:
        """HEARTBEAT payload in wire order (custom_mode, type, autopilot, base_mode,
        system_status, mavlink_version); returns its record."""
        self.messages_received += 1
        counts = self.message_counts
        counts[MSG_HEARTBEAT] = counts.get(MSG_HEARTBEAT, 0) + 1
        custom_mode, mav_type, autopilot, base_mode, system_status, _ = fields
        rec = Heartbeat(
            self.system_id, component_id, mav_type, autopilot, base_mode, custom_mode, system_status
        )
        if component_id == self.component_id or self.heartbeat is None:
            self.heartbeat, self.heartbeat_at_s = rec, now_s
        return rec

    def on_message(self, msg: Any, now_s: float) -> Any:
        """Update the cache from one decoded pymavlink message; returns its telemetry
        record or None."""
        self.messages_received += 1
        msg_id = msg.get_msgId()
        self.message_counts[msg_id] = self.message_counts.get(msg_id, 0) + 1
        kind = msg.get_type()
        if kind == "SYS_STATUS":
            self.prearm_ok = bool(msg.onboard_control_sensors_health & PREARM_CHECK_BIT)
            return None
        if kind == "EXTENDED_SYS_STATE":
            self.landed_state = int(msg.landed_state)
            return None
        if kind == "PARAM_VALUE":
            name = msg.param_id.decode() if isinstance(msg.param_id, bytes) else msg.param_id
            self.params[name.rstrip("\x00")] = float(msg.param_value)  # as on the wire
            self.param_types[name.rstrip("\x00")] = int(msg.param_type)
            return None
        rec = telemetry_from_msg(msg)
        if isinstance(rec, Heartbeat):
            if rec.component_id == self.component_id or self.heartbeat is None:
                self.heartbeat, self.heartbeat_at_s = rec, now_s
        elif isinstance(rec, LocalPosition):
            if _finite(*rec.pos_ned_m, *rec.vel_ned_m_s):
                self._local_fields = (msg.time_boot_ms, msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz)
                self._local_rec = rec
                self.local_at_s = now_s
                self.local_sampled_s = self.boot_clock.sampled_at(msg.time_boot_ms, now_s)
        elif isinstance(rec, GlobalPosition):
            self._global_fields = (
                msg.time_boot_ms,
                msg.lat,
                msg.lon,
                msg.alt,
                msg.relative_alt,
                msg.vx,
                msg.vy,
                msg.vz,
                msg.hdg,
            )
            self._global_rec = rec
            self.global_at_s = now_s
            self.global_sampled_s = self.boot_clock.sampled_at(msg.time_boot_ms, now_s)
        elif isinstance(rec, HomePosition):
            if _finite(rec.lat_deg, rec.lon_deg, rec.alt_amsl_m, *rec.pos_ned_m):
                self.home = rec
                self._local_offset = None
                self._offset_xyz = None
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
        self._offset_xyz = None

    def local_origin_in_mission_ned(self) -> np.ndarray | None:
        """Where this vehicle's LOCAL_POSITION_NED origin sits in the mission frame [m]."""
        if self._local_offset is None and self.home is not None and self._origin is not None:
            home = GeoPoint(self.home.lat_deg, self.home.lon_deg, self.home.alt_amsl_m)
            self._local_offset = geodetic_to_ned(home, self._origin) - np.asarray(self.home.pos_ned_m)
            self._offset_xyz = tuple(float(v) for v in self._local_offset)  # type: ignore[assignment]
        return self._local_offset

    def local_offset_xyz(self) -> tuple[float, float, float] | None:
        """:meth:`local_origin_in_mission_ned` as a cached (N, E, D) tuple [m], for the
        per-vehicle loops of a fleet tick (a tuple, not a new array); None until known."""
        off = self._offset_xyz
        if off is None and self.local_origin_in_mission_ned() is not None:
            off = self._offset_xyz
        return off

    def mission_state(self) -> tuple[np.ndarray, np.ndarray, float] | None:
        """(position NED [m] in the mission frame, velocity NED [m/s], time sampled [s]).

        The time is when the vehicle took the position, on our clock (:class:`BootClock`).

        Prefers LOCAL_POSITION_NED (float precision) shifted by the home offset; falls back
        to GLOBAL_POSITION_INT (1e-7 deg, mm, cm/s). None until we know enough. The arrays
        are new on every call.
        """
        fields = self._local_fields
        if fields is not None:
            off = self.local_offset_xyz()
            if off is not None:
                _, x, y, z, vx, vy, vz = fields
                return (
                    np.array((x + off[0], y + off[1], z + off[2])),
                    np.array((vx, vy, vz)),
                    self.local_sampled_s,
                )
        g = self.global_pos
        if g is not None and self._origin is not None:
            pos = geodetic_to_ned(GeoPoint(g.lat_deg, g.lon_deg, g.alt_amsl_m), self._origin)
            return pos, np.asarray(g.vel_ned_m_s, dtype=float), self.global_sampled_s
        return None

    def altitude_above_home_m(self) -> float | None:
        if self._local_fields is not None and self.home is not None:
            return float(self.home.pos_ned_m[2] - self._local_fields[3])
        g = self.global_pos
        if g is not None:
            return g.alt_rel_home_m
        return None

    # ------------------------------------------------------------------ send

    def _send(self, name: str, fields: dict[str, Any]) -> None:
        self.link.send(self.codec.encode(name, fields), self.addr)

    def send_command(self, spec: CommandSpec, confirmation: int = 0) -> None:
        """COMMAND_LONG to this vehicle; forget any older ack of the same command."""
        self.acks.pop(spec.command, None)
        p = spec.params
        self._send(
            "COMMAND_LONG",
            {
                "target_system": self.system_id,
                "target_component": self.component_id,
                "command": spec.command,
                "confirmation": confirmation,
                "param1": p[0],
                "param2": p[1],
                "param3": p[2],
                "param4": p[3],
                "param5": p[4],
                "param6": p[5],
                "param7": p[6],
            },
        )

    def send_setpoint(self, sp: Setpoint, time_boot_ms: int = 0) -> None:
        """``sp`` as SET_POSITION_TARGET_LOCAL_NED (or _GLOBAL_INT for a global frame).

        The same frame as ``codec.encode(*setpoint_fields(sp, ...))``: ignored groups are
        sent as 0.0 with their ``type_mask`` bits set (:func:`~gcs_formation.mavlink.
        messages.type_mask_for`), packed by the vehicle's :class:`SetpointEncoder`.
        """
        if not self.fast_path or sp.is_global:
            name, fields = setpoint_fields(sp, self.system_id, self.component_id, time_boot_ms)
            self._send(name, fields)
            self.setpoints_sent += 1
            return
        enc = self._sp_encoder
        if (
            enc is None
            or enc.codec is not self.codec
            or enc.target_system != self.system_id
            or enc.target_component != self.component_id
        ):
            enc = self._sp_encoder = SetpointEncoder(self.codec, self.system_id, self.component_id)
        # type_mask_for(sp), inlined: a set bit means ignore
        mask = MASK_ALL
        if sp.pos is None:
            x = y = z = 0.0
        else:
            x, y, z = sp.pos
            mask &= ~MASK_POSITION
        if sp.vel_ned_m_s is None:
            vx = vy = vz = 0.0
        else:
            vx, vy, vz = sp.vel_ned_m_s
            mask &= ~MASK_VELOCITY
        if sp.accel_ff_ned_m_s2 is None:
            ax = ay = az = 0.0
        else:
            ax, ay, az = sp.accel_ff_ned_m_s2
            mask &= ~MASK_ACCEL
        if sp.yaw_rad is not None:
            mask &= ~MASK_YAW
        if sp.yaw_rate_rad_s is not None:
            mask &= ~MASK_YAW_RATE
        yaw = sp.yaw_rad or 0.0  # as setpoint_fields: None (and -0.0) -> 0.0
        yaw_rate = sp.yaw_rate_rad_s or 0.0
        # floats go to struct as they are: packing v as float32 is packing float(v)
        self.link.send(
            enc.encode(
                int(time_boot_ms) & 0xFFFFFFFF,
                mask,
                int(sp.frame),
                x,
                y,
                z,
                vx,
                vy,
                vz,
                ax,
                ay,
                az,
                yaw,
                yaw_rate,
            ),
            self.addr,
        )
        self.setpoints_sent += 1

    def send_heartbeat(self) -> None:
        """The GCS HEARTBEAT (a constant message: packed once, re-sequenced per send)."""
        if not self.fast_path:
            self._send("HEARTBEAT", _GCS_HEARTBEAT)
            return
        tpl = self._hb_template
        if tpl is None or tpl.codec is not self.codec:
            tpl = self._hb_template = FrameTemplate(self.codec, "HEARTBEAT", _GCS_HEARTBEAT)
        self.link.send(tpl.encode(), self.addr)

    def set_param(self, name: str, wire_value: float, param_type: int = 9) -> None:
        """PARAM_SET with the value as the autopilot wants it on the wire (PX4 sends integers
        bytewise in the float field; see the autopilot adapters). 9 = MAV_PARAM_TYPE_REAL32."""
        self._send(
            "PARAM_SET",
            {
                "target_system": self.system_id,
                "target_component": self.component_id,
                "param_id": name.encode(),
                "param_value": float(wire_value),
                "param_type": int(param_type),
            },
        )


_GCS_HEARTBEAT = {
    "type": MAV_TYPE_GCS,
    "autopilot": MAV_AUTOPILOT_INVALID,
    "base_mode": 0,
    "custom_mode": 0,
    "system_status": 4,
    "mavlink_version": 3,
}


def local_position_record(system_id: int, fields: tuple[float, ...]) -> LocalPosition:
    """The record of a LOCAL_POSITION_NED payload in wire order (as ``telemetry_from_msg``)."""
    t, x, y, z, vx, vy, vz = fields
    return LocalPosition(system_id, t / 1e3, (x, y, z), (vx, vy, vz))


def global_position_record(system_id: int, fields: tuple[int, ...]) -> GlobalPosition:
    """The record of a GLOBAL_POSITION_INT payload in wire order (as ``telemetry_from_msg``)."""
    t, lat, lon, alt, rel, vx, vy, vz, hdg = fields
    return GlobalPosition(
        system_id,
        t / 1e3,
        lat / 1e7,
        lon / 1e7,
        alt / 1e3,
        rel / 1e3,
        (vx / 100.0, vy / 100.0, vz / 100.0),
        None if hdg == 65535 else math.radians(hdg / 100.0),
    )


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)
