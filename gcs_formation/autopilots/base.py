"""What every autopilot adapter provides, and the command specs all firmwares share.

The MAVLink numbers themselves are in :mod:`gcs_formation.autopilots.mavlink_ids`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from gcs_formation.autopilots.mavlink_ids import (
    FORCE_ARM_MAGIC,
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_REQUEST_MESSAGE,
    MAV_CMD_SET_MESSAGE_INTERVAL,
    MSG_EXTENDED_SYS_STATE,
    MSG_GLOBAL_POSITION_INT,
    MSG_GPS_RAW_INT,
    MSG_HOME_POSITION,
    MSG_LOCAL_POSITION_NED,
    MSG_SYS_STATUS,
)


@dataclass(frozen=True)
class CommandSpec:
    """One COMMAND_LONG to send: id, its seven params, and what it is for (for messages)."""

    command: int
    params: tuple[float, float, float, float, float, float, float]
    purpose: str


def command(cmd: int, purpose: str, *params: float) -> CommandSpec:
    """A :class:`CommandSpec` with missing params filled by 0."""
    p = tuple(float(x) for x in params) + (0.0,) * (7 - len(params))
    return CommandSpec(cmd, p[:7], purpose)  # type: ignore[arg-type]


def message_interval(msg_id: int, rate_hz: float) -> CommandSpec:
    """MAV_CMD_SET_MESSAGE_INTERVAL for ``msg_id`` at ``rate_hz`` (interval in us)."""
    return command(
        MAV_CMD_SET_MESSAGE_INTERVAL, f"stream message {msg_id} at {rate_hz:g} Hz", msg_id, 1e6 / rate_hz
    )


@dataclass(frozen=True)
class StreamRequest:
    """A message the vehicle must stream at ``rate_hz`` [Hz], asked for by ``spec``
    (SET_MESSAGE_INTERVAL); ``name`` is the message's name, for messages. A message that
    ``needs_position`` comes only once the autopilot has a position estimate and a home."""

    msg_id: int
    name: str
    rate_hz: float
    spec: CommandSpec
    needs_position: bool


#: the messages a GCS needs, by id
STREAM_NAMES = {
    MSG_SYS_STATUS: "SYS_STATUS",
    MSG_GPS_RAW_INT: "GPS_RAW_INT",
    MSG_LOCAL_POSITION_NED: "LOCAL_POSITION_NED",
    MSG_GLOBAL_POSITION_INT: "GLOBAL_POSITION_INT",
    MSG_EXTENDED_SYS_STATE: "EXTENDED_SYS_STATE",
    MSG_HOME_POSITION: "HOME_POSITION",
}
#: a map GCS (QGroundControl, MAVProxy) places the vehicles from GLOBAL_POSITION_INT; the
#: control loop runs on LOCAL_POSITION_NED, so this rate need not follow the telemetry rate
GLOBAL_POSITION_RATE_HZ = 5.0


def request_message(msg_id: int) -> CommandSpec:
    """MAV_CMD_REQUEST_MESSAGE: send message ``msg_id`` once (e.g. HOME_POSITION)."""
    return command(MAV_CMD_REQUEST_MESSAGE, f"request {STREAM_NAMES.get(msg_id, msg_id)}", msg_id)


def gcs_streams(position_rate_hz: float) -> list[StreamRequest]:
    """What a GCS needs from every autopilot: status, GPS and extended state at 2 Hz;
    LOCAL_POSITION_NED at ``position_rate_hz``, GLOBAL_POSITION_INT at up to 5 Hz, home at
    0.5 Hz (it moves when ArduPilot arms)."""
    rates = {
        MSG_SYS_STATUS: 2.0,
        MSG_GPS_RAW_INT: 2.0,
        MSG_EXTENDED_SYS_STATE: 2.0,
        MSG_LOCAL_POSITION_NED: position_rate_hz,
        MSG_GLOBAL_POSITION_INT: min(position_rate_hz, GLOBAL_POSITION_RATE_HZ),
        MSG_HOME_POSITION: 0.5,
    }
    positional = {MSG_LOCAL_POSITION_NED, MSG_GLOBAL_POSITION_INT, MSG_HOME_POSITION}
    return [
        StreamRequest(m, STREAM_NAMES[m], r, message_interval(m, r), m in positional)
        for m, r in rates.items()
    ]


def arm(force: bool = False) -> CommandSpec:
    """COMPONENT_ARM_DISARM(1); ``force`` skips the pre-arm checks (never used in flight)."""
    return command(MAV_CMD_COMPONENT_ARM_DISARM, "arm", 1.0, FORCE_ARM_MAGIC if force else 0.0)


class AutopilotAdapter(Protocol):
    """Firmware differences, as data. Altitudes in metres; rates in Hz."""

    name: str
    #: how long [s] our setpoints must already be streaming when :meth:`formation_mode` is
    #: sent (PX4 refuses OFFBOARD until they have for > 1 s); 0: no wait
    setpoints_before_formation_mode_s: float
    #: the default gain [1/s] of the autopilot's horizontal position loop, which flies a
    #: position target sent with a velocity (``flight.tracking``)
    position_gain_1_s: float
    #: its velocity loop answers a step so slowly that the on-board position loop helps
    #: even a law that closes a firm position loop itself: ``flight.tracking.setpoint:
    #: auto`` then sends position targets behind back-stepping too
    slow_velocity_loop: bool
    #: the velocity estimate its velocity loop flies (and reports) drifts off the way its
    #: positions move: ``flight.tracking.velocity_offset: auto`` then sends the formation's
    #: velocities in the terms of its reports (VelocityScale.to_reported)
    velocity_estimate_drifts: bool

    def mode_name(self, custom_mode: int) -> str: ...
    def formation_mode(self) -> CommandSpec: ...
    def in_formation_mode(self, custom_mode: int) -> bool: ...
    def takeoff_mode(self) -> CommandSpec: ...
    def in_takeoff_mode(self, custom_mode: int) -> bool: ...
    def takeoff(self, alt_above_home_m: float, home_alt_amsl_m: float) -> CommandSpec: ...
    def hold(self) -> CommandSpec: ...
    def land(self) -> CommandSpec: ...
    def rtl(self) -> CommandSpec: ...
    def stream_requests(self, position_rate_hz: float) -> list[StreamRequest]: ...
    def commanded_mode(self, spec: CommandSpec) -> int:
        """The custom_mode a DO_SET_MODE ``spec`` of this adapter asks for."""
        ...

    def in_commanded_mode(self, custom_mode: int | None, spec: CommandSpec) -> bool:
        """Is a HEARTBEAT's ``custom_mode`` (None: none heard yet) the mode ``spec`` (a
        DO_SET_MODE of this adapter) asks for?"""
        ...

    def arm(self) -> CommandSpec: ...
    def setup_params(self) -> dict[str, float]: ...
    def rtl_altitude_params(self, alt_above_home_m: float) -> dict[str, float]: ...
    def param_on_wire(self, name: str, value: float) -> tuple[float, int]: ...
    def param_from_wire(self, wire_value: float, param_type: int) -> float: ...
