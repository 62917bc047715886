"""Pure translation between our types and MAVLink message fields. No I/O, no clock.

Frames and units, as on the wire:

* ``SET_POSITION_TARGET_LOCAL_NED`` (#84): x, y, z [m] and vx, vy, vz [m/s] and afx, afy, afz
  [m/s^2] in the frame named by ``coordinate_frame`` (MAV_FRAME_LOCAL_NED = 1 is NED about
  the *vehicle's own* EKF origin); z and vz are positive **down**; yaw [rad] from North
  toward East; yaw_rate [rad/s].
* ``type_mask``: a set bit means *ignore* (laws.md §0): 1/2/4 = x/y/z, 8/16/32 = vx/vy/vz,
  64/128/256 = ax/ay/az, 512 = force, 1024 = yaw, 2048 = yaw_rate. Velocity only = 3527,
  velocity + yaw = 2503, velocity + yaw rate = 1479, position only = 3576,
  velocity + acceleration feed-forward = 3079.
* ``LOCAL_POSITION_NED`` (#32): position [m] and velocity [m/s], NED about the vehicle's own
  origin (its home): two vehicles 9 m apart may both report y = 0.
* ``GLOBAL_POSITION_INT`` (#33): lat/lon [degE7], alt AMSL and relative_alt [mm], vx/vy/vz
  [cm/s] NED, hdg [cdeg] (UINT16_MAX when unknown).

:func:`setpoint_fields` turns a :class:`Setpoint` into ``(msg_name, fields)`` and
:func:`setpoint_from_fields` does the reverse; :func:`telemetry_from_msg` turns a decoded
pymavlink message into a small frozen record (or ``None`` if we do not model it).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

__all__ = [
    "MASK_ACCEL",
    "MASK_FORCE",
    "MASK_POSITION",
    "MASK_POSITION_ONLY",
    "MASK_VELOCITY",
    "MASK_VELOCITY_ONLY",
    "MASK_VELOCITY_YAW",
    "MASK_VELOCITY_YAW_RATE",
    "MASK_YAW",
    "MASK_YAW_RATE",
    "CommandAck",
    "GlobalPosition",
    "Heartbeat",
    "HomePosition",
    "LocalPosition",
    "Setpoint",
    "StatusText",
    "setpoint_fields",
    "setpoint_from_fields",
    "telemetry_from_msg",
    "type_mask_for",
]

MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_GLOBAL_INT = 5
MAV_FRAME_GLOBAL_RELATIVE_ALT_INT = 6

MASK_POSITION = 0b111
MASK_VELOCITY = 0b111 << 3
MASK_ACCEL = 0b111 << 6
MASK_FORCE = 1 << 9
MASK_YAW = 1 << 10
MASK_YAW_RATE = 1 << 11
MASK_ALL = MASK_POSITION | MASK_VELOCITY | MASK_ACCEL | MASK_YAW | MASK_YAW_RATE  # 3583

MASK_VELOCITY_ONLY = MASK_ALL & ~MASK_VELOCITY  # 3527
MASK_VELOCITY_YAW = MASK_VELOCITY_ONLY & ~MASK_YAW  # 2503
MASK_VELOCITY_YAW_RATE = MASK_VELOCITY_ONLY & ~MASK_YAW_RATE  # 1479
MASK_POSITION_ONLY = MASK_ALL & ~MASK_POSITION  # 3576

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Setpoint:
    """One position/velocity/acceleration target, in the frame ``frame`` (a MAV_FRAME).

    ``None`` means the group is not sent (its ``type_mask`` bits are set). For local frames
    positions are metres NED (down positive), for global frames ``position`` is
    ``(lat_deg, lon_deg, alt_m)`` with the altitude reference given by the frame.
    """

    vel_ned_m_s: Vec3 | None = None
    pos: Vec3 | None = None
    accel_ff_ned_m_s2: Vec3 | None = None
    yaw_rad: float | None = None
    yaw_rate_rad_s: float | None = None
    frame: int = MAV_FRAME_LOCAL_NED

    @property
    def is_global(self) -> bool:
        """Is ``frame`` a global (lat/lon) frame, i.e. sent as SET_POSITION_TARGET_GLOBAL_INT?"""
        return self.frame in (0, 3, 5, 6, 10, 11)


def type_mask_for(sp: Setpoint) -> int:
    """The ``type_mask`` of a setpoint (set bit = ignore)."""
    mask = MASK_ALL
    if sp.pos is not None:
        mask &= ~MASK_POSITION
    if sp.vel_ned_m_s is not None:
        mask &= ~MASK_VELOCITY
    if sp.accel_ff_ned_m_s2 is not None:
        mask &= ~MASK_ACCEL
    if sp.yaw_rad is not None:
        mask &= ~MASK_YAW
    if sp.yaw_rate_rad_s is not None:
        mask &= ~MASK_YAW_RATE
    return mask


def setpoint_fields(
    sp: Setpoint, target_system: int, target_component: int = 1, time_boot_ms: int = 0
) -> tuple[str, dict[str, Any]]:
    """``(msg_name, fields)`` of the SET_POSITION_TARGET_* message carrying ``sp``.

    Ignored groups are sent as 0.0 (not NaN): ArduPilot reads ignored fields as numbers.
    """
    pos = sp.pos or (0.0, 0.0, 0.0)
    vel = sp.vel_ned_m_s or (0.0, 0.0, 0.0)
    acc = sp.accel_ff_ned_m_s2 or (0.0, 0.0, 0.0)
    fields: dict[str, Any] = {
        "time_boot_ms": int(time_boot_ms) & 0xFFFFFFFF,
        "target_system": int(target_system),
        "target_component": int(target_component),
        "coordinate_frame": int(sp.frame),
        "type_mask": type_mask_for(sp),
        "vx": float(vel[0]),
        "vy": float(vel[1]),
        "vz": float(vel[2]),
        "afx": float(acc[0]),
        "afy": float(acc[1]),
        "afz": float(acc[2]),
        "yaw": float(sp.yaw_rad or 0.0),
        "yaw_rate": float(sp.yaw_rate_rad_s or 0.0),
    }
    if sp.is_global:
        fields["lat_int"] = round(pos[0] * 1e7)
        fields["lon_int"] = round(pos[1] * 1e7)
        fields["alt"] = float(pos[2])
        return "SET_POSITION_TARGET_GLOBAL_INT", fields
    fields["x"], fields["y"], fields["z"] = (float(pos[0]), float(pos[1]), float(pos[2]))
    return "SET_POSITION_TARGET_LOCAL_NED", fields


def setpoint_from_fields(fields: Any) -> Setpoint:
    """Inverse of :func:`setpoint_fields` from a message object or a field dict.

    Groups whose bits are all set are ``None``; partially masked groups keep the masked
    axes as NaN so the caller can decide (ArduPilot ignores such messages, PX4 flies the
    given axes).
    """
    get: Callable[[str], Any] = fields.get if isinstance(fields, dict) else (lambda k: getattr(fields, k))
    mask = int(get("type_mask"))
    frame = int(get("coordinate_frame"))
    glob = "lat_int" in fields if isinstance(fields, dict) else hasattr(fields, "lat_int")

    def group(bits: int, values: tuple[float, float, float]) -> Vec3 | None:
        if mask & bits == bits:
            return None
        first = bits & -bits  # the group's x-axis bit
        return tuple(  # type: ignore[return-value]
            math.nan if mask & (first << i) else float(v) for i, v in enumerate(values)
        )

    if glob:
        pos_vals = (get("lat_int") / 1e7, get("lon_int") / 1e7, float(get("alt")))
    else:
        pos_vals = (float(get("x")), float(get("y")), float(get("z")))
    return Setpoint(
        vel_ned_m_s=group(MASK_VELOCITY, (get("vx"), get("vy"), get("vz"))),
        pos=group(MASK_POSITION, pos_vals),
        accel_ff_ned_m_s2=group(MASK_ACCEL, (get("afx"), get("afy"), get("afz"))),
        yaw_rad=None if mask & MASK_YAW else float(get("yaw")),
        yaw_rate_rad_s=None if mask & MASK_YAW_RATE else float(get("yaw_rate")),
        frame=frame,
    )


# --------------------------------------------------------------------------- telemetry


@dataclass(frozen=True)
class Heartbeat:
    """HEARTBEAT of a vehicle: ``armed`` from base_mode bit 128."""

    system_id: int
    component_id: int
    mav_type: int
    autopilot: int
    base_mode: int
    custom_mode: int
    system_status: int

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & 128)


@dataclass(frozen=True)
class LocalPosition:
    """LOCAL_POSITION_NED: NED about the vehicle's own origin [m], [m/s]; time [s] since boot."""

    system_id: int
    time_boot_s: float
    pos_ned_m: Vec3
    vel_ned_m_s: Vec3


@dataclass(frozen=True)
class GlobalPosition:
    """GLOBAL_POSITION_INT in SI: degrees, metres (AMSL and above home), NED m/s, rad."""

    system_id: int
    time_boot_s: float
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    alt_rel_home_m: float
    vel_ned_m_s: Vec3
    heading_rad: float | None


@dataclass(frozen=True)
class HomePosition:
    """HOME_POSITION: geodetic home (deg, deg, m AMSL) and its NED offset from the origin [m]."""

    system_id: int
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    pos_ned_m: Vec3


@dataclass(frozen=True)
class CommandAck:
    system_id: int
    command: int
    result: int


@dataclass(frozen=True)
class StatusText:
    system_id: int
    severity: int
    text: str


Telemetry = Heartbeat | LocalPosition | GlobalPosition | HomePosition | CommandAck | StatusText


def telemetry_from_msg(msg: Any) -> Telemetry | None:
    """Translate a decoded pymavlink message into a telemetry record (``None`` if unmodelled)."""
    kind = msg.get_type()
    sysid = msg.get_srcSystem()
    if kind == "HEARTBEAT":
        return Heartbeat(
            sysid,
            msg.get_srcComponent(),
            msg.type,
            msg.autopilot,
            msg.base_mode,
            msg.custom_mode,
            msg.system_status,
        )
    if kind == "LOCAL_POSITION_NED":
        return LocalPosition(sysid, msg.time_boot_ms / 1e3, (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz))
    if kind == "GLOBAL_POSITION_INT":
        hdg = None if msg.hdg == 65535 else math.radians(msg.hdg / 100.0)
        return GlobalPosition(
            sysid,
            msg.time_boot_ms / 1e3,
            msg.lat / 1e7,
            msg.lon / 1e7,
            msg.alt / 1e3,
            msg.relative_alt / 1e3,
            (msg.vx / 100.0, msg.vy / 100.0, msg.vz / 100.0),
            hdg,
        )
    if kind == "HOME_POSITION":
        return HomePosition(
            sysid, msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1e3, (msg.x, msg.y, msg.z)
        )
    if kind == "COMMAND_ACK":
        return CommandAck(sysid, msg.command, msg.result)
    if kind == "STATUSTEXT":
        text = msg.text
        if isinstance(text, bytes):
            text = text.decode("utf-8", "replace")
        return StatusText(sysid, msg.severity, text.rstrip("\x00"))
    return None
