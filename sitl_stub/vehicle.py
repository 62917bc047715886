"""Autopilot state machines of the stub: ArduPilot Copter and PX4, as seen on the wire.

One :class:`SimVehicle` per MAVLink system id. It decodes datagrams with its own codec,
answers commands, parameters and stream requests, keeps mode / arming / landed state, and
writes its guidance into one row of :class:`sitl_stub.physics.FleetPhysics`. Frames: the
vehicle's local NED about its own home (EKF origin); geodetic around that home.

The behaviour follows ``shared/design/autopilot_facts.md`` (observed ArduCopter 4.7 and
PX4 SITL); where a detail was not observed the code says so. Everything that is not a
valid message for us (bad bytes, wrong target, unknown ids, non-finite values, frames or
masks the autopilot would not take) is counted in :class:`VehicleCounters` and ignored.

Signing (``signing=`` a :class:`~gcs_formation.mavlink.signing.SigningSetup`): the vehicle
signs everything it sends; frames with a bad signature or a replayed/stale timestamp, and
unsigned frames when the setup requires signatures, never reach a handler (so they change
no state, heartbeats included). Each is counted (``rejected_unsigned``,
``rejected_bad_signature``, ``rejected_replay``) and, except for heartbeats, answered with
a STATUSTEXT at most once per :data:`SIGNING_TEXT_PERIOD_S`.
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from gcs_formation.autopilots.mavlink_ids import FORCE_ARM_MAGIC as FORCE_MAGIC
from gcs_formation.autopilots.mavlink_ids import (
    MAV_AUTOPILOT_ARDUPILOTMEGA,
    MAV_AUTOPILOT_PX4,
    MAV_MODE_FLAG_SAFETY_ARMED,
)
from gcs_formation.autopilots.mavlink_ids import MAV_CMD_COMPONENT_ARM_DISARM as CMD_COMPONENT_ARM_DISARM
from gcs_formation.autopilots.mavlink_ids import MAV_CMD_DO_SET_MODE as CMD_DO_SET_MODE
from gcs_formation.autopilots.mavlink_ids import MAV_CMD_NAV_LAND as CMD_NAV_LAND
from gcs_formation.autopilots.mavlink_ids import MAV_CMD_NAV_RETURN_TO_LAUNCH as CMD_NAV_RTL
from gcs_formation.autopilots.mavlink_ids import MAV_CMD_NAV_TAKEOFF as CMD_NAV_TAKEOFF
from gcs_formation.autopilots.mavlink_ids import MAV_CMD_REQUEST_MESSAGE as CMD_REQUEST_MESSAGE
from gcs_formation.autopilots.mavlink_ids import MAV_CMD_SET_MESSAGE_INTERVAL as CMD_SET_MESSAGE_INTERVAL
from gcs_formation.autopilots.mavlink_ids import MAV_MODE_FLAG_CUSTOM_MODE_ENABLED as MAV_MODE_FLAG_CUSTOM
from gcs_formation.autopilots.mavlink_ids import MSG_EXTENDED_SYS_STATE as ID_EXTENDED_SYS_STATE
from gcs_formation.autopilots.mavlink_ids import MSG_GLOBAL_POSITION_INT as ID_GLOBAL_POSITION_INT
from gcs_formation.autopilots.mavlink_ids import MSG_GPS_RAW_INT as ID_GPS_RAW_INT
from gcs_formation.autopilots.mavlink_ids import MSG_HOME_POSITION as ID_HOME_POSITION
from gcs_formation.autopilots.mavlink_ids import MSG_LOCAL_POSITION_NED as ID_LOCAL_POSITION_NED
from gcs_formation.autopilots.mavlink_ids import MSG_SYS_STATUS as ID_SYS_STATUS
from gcs_formation.geodesy import GeoPoint, geodetic_to_ned, ned_to_geodetic
from gcs_formation.mavlink.codec import MavCodec, dialect, message_class
from gcs_formation.mavlink.messages import MASK_FORCE, MASK_YAW, MASK_YAW_RATE
from gcs_formation.mavlink.signing import REJECT_BAD_SIGNATURE, REJECT_UNSIGNED, SigningSetup
from sitl_stub import physics as ph
from sitl_stub.modes import COPTER_GUIDED as GUIDED
from sitl_stub.modes import COPTER_LAND as LAND
from sitl_stub.modes import COPTER_MODES, PX4_AUTO_SUB_MODES, PX4_MAIN_MODES, px4_custom_mode, px4_split_mode
from sitl_stub.modes import COPTER_RTL as RTL
from sitl_stub.params import Param, ParamTable, ardupilot_params, px4_params

# ------------------------------------------------- MAVLink constants the adapters do not define
MAV_TYPE_QUADROTOR = 2
MAV_STATE_STANDBY, MAV_STATE_ACTIVE, MAV_STATE_CRITICAL = 3, 4, 5
MAV_MODE_FLAG_AUTO = 4
MAV_MODE_FLAG_GUIDED = 8
MAV_MODE_FLAG_STABILIZE = 16
MAV_MODE_FLAG_MANUAL_INPUT = 64
RESULT_ACCEPTED, RESULT_TEMP_REJECTED, RESULT_DENIED, RESULT_UNSUPPORTED, RESULT_FAILED = 0, 1, 2, 3, 4
SEV_CRITICAL, SEV_WARNING, SEV_NOTICE, SEV_INFO = 2, 4, 5, 6
LANDED_ON_GROUND, LANDED_IN_AIR, LANDED_TAKEOFF, LANDED_LANDING = 1, 2, 3, 4

CMD_GET_HOME_POSITION = 410
CMD_GET_MESSAGE_INTERVAL = 510
CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520

ID_HEARTBEAT, ID_SYSTEM_TIME = 0, 2
ID_ATTITUDE = 30
ID_VFR_HUD, ID_AUTOPILOT_VERSION, ID_EKF_STATUS_REPORT = 74, 148, 193

# SYS_STATUS sensor bits: gyro, accel, mag, baro, GPS, rate/attitude/yaw/z/xy control,
# motor outputs, AHRS, and the pre-arm-check bit whose *health* means "armable".
_SENSORS = 1 | 2 | 4 | 8 | 32 | 1024 | 2048 | 4096 | 8192 | 16384 | 32768 | 0x200000
PREARM_BIT = 0x10000000
MAX_HELD_MESSAGES = 10_000  # messages kept while the autopilot is busy; more are dropped
_GPS_BIT = 32
SIGNING_TEXT_PERIOD_S = 1.0  # at most one "refused" STATUSTEXT per this [s, simulated]

# EKF_STATUS_REPORT flags (ArduPilot): attitude, vel horiz/vert, pos horiz rel/abs, pos vert
# abs, predicted pos horiz rel/abs.
EKF_READY_FLAGS = 1 | 2 | 4 | 8 | 16 | 32 | 256 | 512
EKF_CONST_POS_MODE = 128

_C = {
    name: message_class(name)
    for name in (
        "HEARTBEAT",
        "SYS_STATUS",
        "SYSTEM_TIME",
        "GPS_RAW_INT",
        "ATTITUDE",
        "LOCAL_POSITION_NED",
        "GLOBAL_POSITION_INT",
        "VFR_HUD",
        "HOME_POSITION",
        "EXTENDED_SYS_STATE",
        "EKF_STATUS_REPORT",
        "AUTOPILOT_VERSION",
        "STATUSTEXT",
        "COMMAND_ACK",
        "TIMESYNC",
        "PARAM_VALUE",
        "MISSION_COUNT",
        "MESSAGE_INTERVAL",
    )
}


def _finite(*values: float) -> bool:
    return all(isinstance(v, (int, float)) and math.isfinite(v) for v in values)


@dataclass
class VehicleSpec:
    """Configuration of one stub vehicle.

    ``home`` is the vehicle's own home / EKF origin; it starts landed there. ``tau_s`` are the
    per-axis NED velocity time constants [s] (None: the flavour's default; 0: perfect).
    ``params`` overrides parameter defaults by name (e.g. the airframe's top speed
    ``SIM_SPEED_MAX``, see :mod:`sitl_stub.params`).
    """

    sysid: int
    home: GeoPoint
    tau_s: tuple[float, float, float] | None = None
    params: dict[str, float] = field(default_factory=dict)
    warmup_s: float | None = None
    yaw_deg: float = 0.0


@dataclass
class VehicleCounters:
    """What a vehicle ignored, by reason (the codec counts byte-level errors)."""

    handled: int = 0
    wrong_target: int = 0
    unhandled_type: int = 0
    sp_applied: int = 0
    sp_ignored_mode: int = 0  # valid setpoint outside GUIDED/OFFBOARD (silently ignored)
    sp_bad_frame: int = 0
    sp_bad_mask: int = 0
    sp_nonfinite: int = 0
    cmd_bad_params: int = 0
    cmd_unsupported: int = 0
    param_unknown: int = 0
    held_dropped: int = 0  # arrived while the autopilot was busy, beyond MAX_HELD_MESSAGES
    # signing on (the codec also counts these in codec.bad_signature, so not in `invalid`)
    rejected_unsigned: int = 0  # unsigned frame while signatures are required
    rejected_bad_signature: int = 0  # signed with another key, or altered
    rejected_replay: int = 0  # genuine signature, replayed or stale timestamp

    @property
    def invalid(self) -> int:
        return (
            self.wrong_target
            + self.sp_bad_frame
            + self.sp_bad_mask
            + self.sp_nonfinite
            + self.cmd_bad_params
            + self.param_unknown
        )


# Streams a flavour sends without being asked, {msg id: interval [s]} in simulated time.
# ArduCopter streams nothing but HEARTBEAT until asked (SRn_ defaults are 0 for Copter).
ARDUPILOT_DEFAULT_INTERVALS: dict[int, float] = {ID_HEARTBEAT: 1.0}
# PX4: the rates of its MAVLINK_MODE_NORMAL for the messages the stub implements. (The
# real offboard port 14540 runs "onboard" mode at higher rates, e.g. ATTITUDE 100 Hz; ask
# with SET_MESSAGE_INTERVAL when you need more.)
PX4_DEFAULT_INTERVALS: dict[int, float] = {
    ID_HEARTBEAT: 1.0,
    ID_SYS_STATUS: 1.0,
    ID_GPS_RAW_INT: 1.0,
    ID_ATTITUDE: 1 / 15,
    ID_GLOBAL_POSITION_INT: 1 / 5,
    ID_LOCAL_POSITION_NED: 1.0,
    ID_VFR_HUD: 1 / 4,
    ID_HOME_POSITION: 2.0,
    ID_EXTENDED_SYS_STATE: 1.0,
}
STREAMABLE = frozenset(
    {
        ID_HEARTBEAT,
        ID_SYS_STATUS,
        ID_SYSTEM_TIME,
        ID_GPS_RAW_INT,
        ID_ATTITUDE,
        ID_LOCAL_POSITION_NED,
        ID_GLOBAL_POSITION_INT,
        ID_VFR_HUD,
        ID_HOME_POSITION,
        ID_EXTENDED_SYS_STATE,
        ID_EKF_STATUS_REPORT,
    }
)


class SimVehicle:
    """Shared machinery of both flavours. Subclasses define modes, arming and setpoints."""

    AUTOPILOT = 0
    FLAVOUR = ""
    LOCAL_FRAMES: frozenset[int] = frozenset()
    GLOBAL_FRAMES: frozenset[int] = frozenset()
    DEFAULT_INTERVALS: dict[int, float] = {}  # noqa: RUF012 (class constant, never mutated)
    #: the flavour's parameter table ``(sysid, tau_s=...) -> list[Param]`` and its encoding
    PARAM_DEFAULTS: Callable[..., list[Param]]
    PARAM_BYTEWISE = False

    def __init__(
        self,
        spec: VehicleSpec,
        phys: ph.FleetPhysics,
        row: int,
        send: Callable[[bytes], None],
        *,
        seed: int = 0,
        wall_epoch_s: float = 0.0,
        signing: SigningSetup | None = None,
    ) -> None:
        self.spec = spec
        self.sysid = spec.sysid
        self.home = spec.home
        self.phys = phys
        self.row = row
        self._send = send
        self.codec = MavCodec(spec.sysid, 1)
        self.counters = VehicleCounters()
        # signing: refusals seen while decoding, reported after it (rate-limited)
        self._sig_last: tuple[str, int] | None = None
        self._sig_unreported = 0
        self._sig_text_at = -math.inf
        if signing is not None:
            signing.apply(self.codec, on_reject=self._signing_rejected)
        self.rng = random.Random(seed * 1_000_003 + spec.sysid)
        self.wall_epoch_s = wall_epoch_s
        self.params = self._make_params()
        for name, value in spec.params.items():
            if name not in self.params:
                raise KeyError(f"vehicle {spec.sysid}: unknown parameter {name!r}")
            self.params.set(name, value)
        if spec.warmup_s is not None:
            self.params.set("SIM_WARMUP", spec.warmup_s)
        self.intervals: dict[int, float] = dict(self.DEFAULT_INTERVALS)
        self.on_interval_change: Callable[[SimVehicle, int], None] | None = None
        self.now = 0.0
        self.armed = False
        self.landed = True
        self.landed_since = 0.0
        self.armed_at = 0.0
        self.took_off = False
        self.failsafe = False
        self.task: str = ""  # "", "takeoff", "land", "rtl_climb", "rtl_return"
        self.task_alt_m = 0.0
        self.disarm_at: float | None = None
        self.alive = True
        self.gcs_seen_at: float | None = None
        self._text_id = 0
        self.busy = False
        self._held: list[Any] = []
        #: ``call_at(t_s, fn)``: run ``fn(now)`` at simulated time ``t_s`` (set by the fleet;
        #: None: the vehicle runs alone and does everything at once).
        self.call_at: Callable[[float, Callable[[float], None]], None] | None = None
        phys.yaw_rad[row] = math.radians(spec.yaw_deg)
        self.apply_params()

    # ------------------------------------------------------------ hooks
    def _make_params(self) -> ParamTable:
        kw: dict[str, Any] = {}
        if self.spec.tau_s is not None:
            kw["tau_s"] = tuple(self.spec.tau_s)
        return ParamTable(self.PARAM_DEFAULTS(self.spec.sysid, **kw), bytewise=self.PARAM_BYTEWISE)

    def custom_mode(self) -> int:
        raise NotImplementedError

    def base_mode(self) -> int:
        raise NotImplementedError

    def mode_name(self) -> str:
        raise NotImplementedError

    # ------------------------------------------------------------ parameters
    def apply_params(self) -> None:
        """Push parameter values into the physics row (called after every PARAM_SET)."""
        p = self.params
        r = self.row
        self.phys.set_tau(r, (p["SIM_TAU_N"], p["SIM_TAU_E"], p["SIM_TAU_D"]))
        self.phys.kp_1_s[r] = p["SIM_POS_KP"]
        self.phys.set_speed_max(r, p["SIM_SPEED_MAX"])
        self._warmup_s = p["SIM_WARMUP"]
        self._pos_noise_m = p["SIM_POS_NOISE"]
        self.phys.set_wind(r, p["SIM_WIND_SPD"], p["SIM_WIND_DIR"], p["SIM_WIND_TURB"], p["SIM_WIND_T"])

    @property
    def warmup_s(self) -> float:
        return self._warmup_s

    #: when the EKF has an origin (position, home), as a fraction of the warm-up
    ORIGIN_AT_WARMUP_FRACTION = 0.25

    @property
    def gps_fix(self) -> bool:
        """The EKF origin / home is set and positions are reported (PX4: a quarter of the
        warm-up; ArduCopter: with the EKF ready, see ArduPilotVehicle)."""
        return self.now >= self.ORIGIN_AT_WARMUP_FRACTION * self._warmup_s

    @property
    def ready(self) -> bool:
        """EKF converged with absolute position: pre-arm checks pass."""
        return self.now >= self._warmup_s

    # ------------------------------------------------------------ I/O
    def send_msg(self, msg: Any) -> None:
        if self.alive:
            self._send(self.codec.pack(msg))

    def statustext(self, severity: int, text: str) -> None:
        """STATUSTEXT; texts over 50 bytes go as MAVLink 2 chunks sharing a non-zero id."""
        raw = text.encode()
        if len(raw) <= 50:
            self.send_msg(_C["STATUSTEXT"](severity, raw))
            return
        self._text_id = self._text_id % 65535 + 1
        for seq, i in enumerate(range(0, len(raw), 50)):
            self.send_msg(_C["STATUSTEXT"](severity, raw[i : i + 50], self._text_id, seq))
        if len(raw) % 50 == 0:  # the receiver needs a short chunk to know the text ended
            self.send_msg(_C["STATUSTEXT"](severity, b"", self._text_id, seq + 1))

    def ack(
        self, command: int, result: int, src: Any, text: str | None = None, severity: int = SEV_CRITICAL
    ) -> None:
        """COMMAND_ACK to the sender, preceded by a STATUSTEXT explaining a refusal."""
        if text:
            self.statustext(severity, text)
        self.send_msg(_C["COMMAND_ACK"](command, result, 0, 0, src.get_srcSystem(), src.get_srcComponent()))

    def handle_datagram(self, data: bytes, now: float) -> None:
        """Decode one datagram and act on every valid message in it. Never raises.

        While the autopilot is busy (ArduPilot arming, see :attr:`ArduPilotVehicle.ARM_DELAY_S`)
        decoded messages wait, in order, until it is done.
        """
        if not self.alive:
            return
        self.now = now
        for msg in self.codec.decode(data):
            if self.busy:
                if len(self._held) < MAX_HELD_MESSAGES:
                    self._held.append(msg)
                else:
                    self.counters.held_dropped += 1
                continue
            self._dispatch(msg)
        if self._sig_last is not None:
            self._report_signing()

    def _signing_rejected(self, reason: str, msg_id: int) -> None:
        """The codec refused a frame on its signature (called while decoding: record only)."""
        c = self.counters
        if reason == REJECT_UNSIGNED:
            c.rejected_unsigned += 1
        elif reason == REJECT_BAD_SIGNATURE:
            c.rejected_bad_signature += 1
        else:
            c.rejected_replay += 1
        if msg_id != ID_HEARTBEAT:  # a listener's heartbeat is no attempt to command us
            self._sig_last = (reason, msg_id)
            self._sig_unreported += 1

    def _report_signing(self) -> None:
        """One STATUSTEXT per SIGNING_TEXT_PERIOD_S about refused frames (why: a flood of
        forged commands must not become a flood of our own traffic)."""
        if self._sig_last is None or self.now - self._sig_text_at < SIGNING_TEXT_PERIOD_S:
            return
        reason, msg_id = self._sig_last
        cls = dialect.mavlink_map.get(msg_id)
        name = cls.msgname if cls is not None else f"msg {msg_id}"
        what = {REJECT_UNSIGNED: "unsigned", REJECT_BAD_SIGNATURE: "bad-signature"}.get(reason, "replayed")
        more = self._sig_unreported - 1
        self._sig_last, self._sig_unreported, self._sig_text_at = None, 0, self.now
        self.statustext(SEV_WARNING, f"Signing: refused {what} {name}" + (f" (+{more})" if more else ""))

    def _dispatch(self, msg: Any) -> None:
        try:
            self.handle(msg)
        except Exception:  # a bug or an input we did not foresee must not kill the stub
            self.counters.cmd_bad_params += 1

    def _busy_done(self, now: float) -> None:
        """The autopilot is free again: handle what arrived meanwhile, in order."""
        self.now = now
        self.busy = False
        held, self._held = self._held, []
        for i, msg in enumerate(held):
            if self.busy:  # busy again (e.g. a held disarm then arm)
                self._held = held[i:] + self._held
                return
            if self.alive:
                self._dispatch(msg)

    def handle(self, msg: Any) -> None:
        kind = msg.get_type()
        handler = self._HANDLERS.get(kind)
        if handler is None:
            self.counters.unhandled_type += 1
            return
        ts = getattr(msg, "target_system", None)
        if ts is not None and ts not in (0, self.sysid):
            self.counters.wrong_target += 1
            return
        tc = getattr(msg, "target_component", None)
        if tc is not None and tc not in (0, 1) and kind not in ("HEARTBEAT",):
            self.counters.wrong_target += 1
            return
        self.counters.handled += 1
        handler(self, msg)

    # ------------------------------------------------------------ message handlers
    def _on_heartbeat(self, msg: Any) -> None:
        if msg.type == 6:  # MAV_TYPE_GCS
            self.gcs_seen_at = self.now

    def _on_timesync(self, msg: Any) -> None:
        if msg.tc1 == 0:  # a request: answer with our clock [ns]
            self.send_msg(_C["TIMESYNC"](int(self.now * 1e9), msg.ts1))

    def _on_mission_request_list(self, msg: Any) -> None:
        # no missions on the stub: answer "0 items" so GCS tools finish their sync
        self.send_msg(
            _C["MISSION_COUNT"](
                msg.get_srcSystem(), msg.get_srcComponent(), 0, getattr(msg, "mission_type", 0)
            )
        )

    def _param_value(self, index: int) -> None:
        p = self.params.at(index)
        if p is None:
            return
        self.send_msg(
            _C["PARAM_VALUE"](p.name.encode(), self.params.wire_value(p), p.ptype, len(self.params), index)
        )

    def _on_param_request_list(self, msg: Any) -> None:
        for i in range(len(self.params)):
            self._param_value(i)

    def _param_name(self, raw: Any) -> str:
        if isinstance(raw, bytes):
            raw = raw.decode("ascii", "replace")
        return str(raw).rstrip("\x00")

    def _on_param_request_read(self, msg: Any) -> None:
        if msg.param_index >= 0:
            if self.params.at(msg.param_index) is None:
                self.counters.param_unknown += 1
                return
            self._param_value(msg.param_index)
            return
        name = self._param_name(msg.param_id)
        if name not in self.params:
            self.counters.param_unknown += 1
            return
        self._param_value(self.params.index(name))

    def _on_param_set(self, msg: Any) -> None:
        name = self._param_name(msg.param_id)
        p = self.params.get(name)
        if p is None:
            self.counters.param_unknown += 1
            return
        value = self.params.from_wire(p, msg.param_value, msg.param_type)
        if not self.params.set(name, value):
            self.counters.cmd_bad_params += 1
        else:
            self.apply_params()
            self._on_param_changed(name)
        self._param_value(self.params.index(name))  # echo the value now in force

    def _on_param_changed(self, name: str) -> None:
        """Flavour hook (e.g. SYSID_THISMAV changes the system id)."""

    def _on_command_long(self, msg: Any) -> None:
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._command(msg.command, params, msg)

    def _on_command_int(self, msg: Any) -> None:
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x / 1e7, msg.y / 1e7, msg.z)
        self._command(msg.command, params, msg)

    def _on_request_data_stream(self, msg: Any) -> None:
        """Legacy stream groups; PX4 does not implement it (overridden there)."""
        groups = {
            2: (ID_SYS_STATUS, ID_GPS_RAW_INT),  # EXTENDED_STATUS
            6: (ID_GLOBAL_POSITION_INT, ID_LOCAL_POSITION_NED),  # POSITION
            10: (ID_ATTITUDE,),  # EXTRA1
            11: (ID_VFR_HUD,),  # EXTRA2
            12: (ID_EKF_STATUS_REPORT, ID_SYSTEM_TIME, ID_EXTENDED_SYS_STATE),  # EXTRA3
        }
        ids = (
            [i for g in groups.values() for i in g]
            if msg.req_stream_id == 0
            else list(groups.get(msg.req_stream_id, ()))
        )
        rate = msg.req_message_rate
        for mid in ids:
            self._set_interval(mid, 1.0 / rate if (msg.start_stop and rate > 0) else 0.0)

    def _set_interval(self, msg_id: int, interval_s: float) -> None:
        if interval_s <= 0:
            self.intervals.pop(msg_id, None)
        else:
            self.intervals[msg_id] = max(interval_s, 0.001)
        if self.on_interval_change is not None:
            self.on_interval_change(self, msg_id)

    # ------------------------------------------------------------ commands
    def _command(self, cmd: int, p: tuple[float, ...], src: Any) -> None:
        if cmd == CMD_SET_MESSAGE_INTERVAL:
            mid, us = p[0], p[1]
            if not _finite(mid, us) or int(mid) not in STREAMABLE:
                self.ack(cmd, RESULT_UNSUPPORTED if _finite(mid) else RESULT_DENIED, src)
                return
            mid = int(mid)
            if us < 0:
                self._set_interval(mid, 0.0)
            elif us == 0:
                self._set_interval(mid, self.DEFAULT_INTERVALS.get(mid, 0.0))
            else:
                self._set_interval(mid, us / 1e6)
            self.ack(cmd, RESULT_ACCEPTED, src)
        elif cmd == CMD_GET_MESSAGE_INTERVAL:
            if not _finite(p[0]):
                self.ack(cmd, RESULT_DENIED, src)
                return
            iv = self.intervals.get(int(p[0]))
            self.ack(cmd, RESULT_ACCEPTED, src)
            self.send_msg(_C["MESSAGE_INTERVAL"](int(p[0]) & 0xFFFF, -1 if iv is None else int(iv * 1e6)))
        elif cmd in (CMD_REQUEST_MESSAGE, CMD_REQUEST_AUTOPILOT_CAPABILITIES, CMD_GET_HOME_POSITION):
            mid = {
                CMD_REQUEST_AUTOPILOT_CAPABILITIES: ID_AUTOPILOT_VERSION,
                CMD_GET_HOME_POSITION: ID_HOME_POSITION,
            }.get(cmd, p[0])
            if not _finite(mid):
                self.ack(cmd, RESULT_DENIED, src)
                return
            msg = self.build(int(mid))
            if msg is None:
                self.ack(cmd, self._unsupported_result(), src)
                return
            self.ack(cmd, RESULT_ACCEPTED, src)
            self.send_msg(msg)
        elif cmd == CMD_DO_SET_MODE:
            if not _finite(p[0], p[1]):
                self.counters.cmd_bad_params += 1
                self.ack(cmd, RESULT_DENIED, src)
                return
            result, text = self._set_mode_command(p)
            self.ack(cmd, result, src, text, SEV_WARNING)
        elif cmd == CMD_COMPONENT_ARM_DISARM:
            if not _finite(p[0]) or p[0] not in (0.0, 1.0):
                self.counters.cmd_bad_params += 1
                self.ack(cmd, RESULT_DENIED, src)
                return
            force = _finite(p[1]) and int(p[1]) == FORCE_MAGIC
            if p[0] == 1.0:
                result, text = self._arm(force, src)
                if result is None:
                    return  # accepted, answered when the arming completes
            else:
                result, text = self._disarm(force)
            self.ack(cmd, result, src, text)
        elif cmd == CMD_NAV_TAKEOFF:
            result, text = self._takeoff(p)
            self.ack(cmd, result, src, text)
        elif cmd == CMD_NAV_LAND:
            result, text = self._mode_land()
            self.ack(cmd, result, src, text, SEV_WARNING)
        elif cmd == CMD_NAV_RTL:
            result, text = self._mode_rtl()
            self.ack(cmd, result, src, text, SEV_WARNING)
        else:
            self.counters.cmd_unsupported += 1
            self.ack(cmd, RESULT_UNSUPPORTED, src)

    def _unsupported_result(self) -> int:
        return RESULT_FAILED

    # ------------------------------------------------------------ guidance helpers
    def _pos(self) -> tuple[float, float, float]:
        x, y, z = self.phys.pos_ned_m[self.row].tolist()
        return x, y, z

    def _set_axes(
        self, modes: tuple[int, int, int], pos_t: Any = None, vel_t: Any = None, acc_t: Any = None
    ) -> None:
        ph_ = self.phys
        r = self.row
        ph_.axis_mode[r] = modes
        ph_.pos_t[r] = self._pos() if pos_t is None else pos_t
        ph_.vel_t[r] = (0.0, 0.0, 0.0) if vel_t is None else vel_t
        ph_.acc_t[r] = (0.0, 0.0, 0.0) if acc_t is None else acc_t

    def hold(self) -> None:
        """Hold position at the stopping point (position + velocity * tau), keep yaw."""
        r = self.row
        if self.landed:
            self._set_axes((ph.IDLE, ph.IDLE, ph.IDLE))
        else:
            stop = self.phys.pos_ned_m[r] + self.phys.vel_ned_m_s[r] * self.phys.model.tau_s[r]
            self._set_axes((ph.POS, ph.POS, ph.POS), pos_t=stop)
        self.phys.yaw_mode[r] = 0

    def _start_climb(self, alt_m: float, task: str) -> None:
        x, y, _ = self._pos()
        self._set_axes((ph.POS, ph.POS, ph.POS), pos_t=(x, y, -alt_m))
        self.task, self.task_alt_m = task, alt_m
        self.phys.hold_ground[self.row] = False

    def _start_land(self, xy: tuple[float, float] | None = None) -> None:
        x, y = xy if xy is not None else self._pos()[:2]
        self._set_axes((ph.POS, ph.POS, ph.VEL), pos_t=(x, y, 0.0))
        self.task = "land"
        self._update_land_speed()

    def _update_land_speed(self) -> None:
        alt = -self._pos()[2]
        self.phys.vel_t[self.row, 2] = self._land_speed(alt)

    def _land_speed(self, alt_m: float) -> float:
        raise NotImplementedError

    def _start_rtl(self, return_alt_m: float, min_dist_m: float = 0.0) -> None:
        x, y, z = self._pos()
        alt = -z
        if math.hypot(x, y) < min_dist_m:
            return_alt_m = alt
        self._start_climb(max(alt, return_alt_m), "rtl_climb")

    # ------------------------------------------------------------ periodic
    def tick(self, now: float) -> None:
        """Timeouts and task progress; the fleet calls it at ~10 Hz of simulated time."""
        if not self.alive:
            return
        self.now = now
        if self._sig_last is not None:  # refusals held back by the rate limit
            self._report_signing()
        r = self.row
        on_ground = bool(self.phys.on_ground[r])
        z = float(self.phys.pos_ned_m[r, 2])
        if self.landed and z < -0.3:
            self.landed = False
            self.took_off = True
            self.phys.hold_ground[r] = False
        elif not self.landed and on_ground and self.phys.vel_sp[r, 2] >= 0.0:
            self._touchdown(now)
        self._tick_tasks(now)
        self._tick_flavour(now)
        if self.disarm_at is not None and now >= self.disarm_at:
            self.disarm_at = None
            if self.armed and self.landed:
                self._do_disarm()

    def _touchdown(self, now: float) -> None:
        self.landed = True
        self.landed_since = now
        self.phys.hold_ground[self.row] = True
        self._set_axes((ph.IDLE, ph.IDLE, ph.IDLE))
        if self.task == "land":
            self.task = ""
            self._landed_after_land(now)

    def _landed_after_land(self, now: float) -> None:
        raise NotImplementedError

    def _tick_tasks(self, now: float) -> None:
        r = self.row
        x, y, z = self._pos()
        if self.task == "takeoff" and -z >= self.task_alt_m - 0.1:
            self.task = ""
            self._takeoff_complete()
        elif self.task == "rtl_climb" and abs(-z - self.task_alt_m) < 0.5:
            self.task = "rtl_return"
            self._set_axes((ph.POS, ph.POS, ph.POS), pos_t=(0.0, 0.0, z))
        elif (
            self.task == "rtl_return"
            and math.hypot(x, y) < 1.0
            and float(self.phys.vel_ned_m_s[r, 0] ** 2 + self.phys.vel_ned_m_s[r, 1] ** 2) < 0.04
        ):
            self._start_land((0.0, 0.0))
        elif self.task == "land":
            self._update_land_speed()

    def _takeoff_complete(self) -> None:
        """Flavour hook: ArduPilot holds in GUIDED, PX4 switches to Hold."""

    def _tick_flavour(self, now: float) -> None:
        raise NotImplementedError

    def _do_arm(self) -> None:
        self.armed = True
        self.armed_at = self.now
        self.took_off = False
        self.phys.armed[self.row] = True
        self.landed_since = self.now

    def _do_disarm(self) -> None:
        self.armed = False
        self.phys.armed[self.row] = False
        self.task = ""
        self.disarm_at = None
        if self.landed:
            self._set_axes((ph.IDLE, ph.IDLE, ph.IDLE))
            self.phys.hold_ground[self.row] = True

    def kill(self) -> None:
        """The vehicle dies: stops answering and streaming (a fault)."""
        self.alive = False

    # ------------------------------------------------------------ setpoints
    def _frame_to_local(
        self,
        frame: int,
        pos: tuple[float, float, float] | None,
        vel: tuple[float, float, float] | None,
        acc: tuple[float, float, float] | None,
    ) -> tuple[Any, Any, Any]:
        """Convert a local-frame setpoint into the vehicle's LOCAL_NED (ArduPilot semantics).

        LOCAL_NED (1): position from the EKF origin. LOCAL_OFFSET_NED (7): position offset from
        the current position, NED. BODY_NED (8) and BODY_OFFSET_NED (9): position offset from the
        current position rotated by the current yaw; velocity/acceleration rotated by yaw.
        """
        yaw = float(self.phys.yaw_rad[self.row])
        c, s = math.cos(yaw), math.sin(yaw)

        def rot(v: tuple[float, float, float]) -> tuple[float, float, float]:
            return (c * v[0] - s * v[1], s * v[0] + c * v[1], v[2])

        body = frame in (8, 9)
        if pos is not None and frame != 1:
            cur = self._pos()
            off = rot(pos) if body else pos
            pos = (cur[0] + off[0], cur[1] + off[1], cur[2] + off[2])
        if body:
            vel = rot(vel) if vel is not None else None
            acc = rot(acc) if acc is not None else None
        return pos, vel, acc

    def _global_to_local(self, frame: int, lat: float, lon: float, alt: float) -> tuple[float, float, float]:
        amsl = alt if frame in (0, 5) else self.home.alt_m + alt  # 3/6 relative; 10/11 flat terrain
        n, e, d = geodetic_to_ned(GeoPoint(lat, lon, amsl), self.home)
        return float(n), float(e), float(d)

    def _parse_setpoint(self, msg: Any, is_global: bool) -> dict[str, Any] | None:
        """Validate a SET_POSITION_TARGET_* message. None (counted) when it must be ignored."""
        frame = msg.coordinate_frame
        mask = msg.type_mask
        if frame not in (self.GLOBAL_FRAMES if is_global else self.LOCAL_FRAMES):
            self.counters.sp_bad_frame += 1
            return None
        if mask & MASK_FORCE:  # force setpoints: not supported by either copter
            self.counters.sp_bad_mask += 1
            return None
        if is_global:
            pos_raw = (msg.lat_int / 1e7, msg.lon_int / 1e7, msg.alt)
        else:
            pos_raw = (msg.x, msg.y, msg.z)
        groups: dict[str, tuple[tuple[bool, bool, bool], tuple[float, float, float]]] = {}
        for name, shift, vals in (
            ("pos", 0, pos_raw),
            ("vel", 3, (msg.vx, msg.vy, msg.vz)),
            ("acc", 6, (msg.afx, msg.afy, msg.afz)),
        ):
            used = tuple(not (mask >> (shift + i)) & 1 for i in range(3))
            if any(used):
                if not _finite(*(v for v, u in zip(vals, used, strict=True) if u)):
                    self.counters.sp_nonfinite += 1
                    return None
                groups[name] = (used, vals)  # type: ignore[assignment]
        use_yaw = not mask & MASK_YAW
        use_rate = not mask & MASK_YAW_RATE
        if (use_yaw and not _finite(msg.yaw)) or (use_rate and not _finite(msg.yaw_rate)):
            self.counters.sp_nonfinite += 1
            return None
        if not groups and not use_yaw and not use_rate:
            self.counters.sp_bad_mask += 1
            return None
        if not self._mask_acceptable(groups):
            self.counters.sp_bad_mask += 1
            return None
        pos = groups.get("pos")
        vel = groups.get("vel")
        acc = groups.get("acc")
        p = pos[1] if pos else None
        if is_global and p is not None:
            p = self._global_to_local(frame, *p)
            frame_local = 1
        else:
            frame_local = 1 if is_global else frame
        lp, lv, la = self._frame_to_local(frame_local, p, vel[1] if vel else None, acc[1] if acc else None)
        return {
            "pos": lp,
            "pos_used": pos[0] if pos else (False,) * 3,
            "vel": lv,
            "vel_used": vel[0] if vel else (False,) * 3,
            "acc": la,
            "acc_used": acc[0] if acc else (False,) * 3,
            "yaw": msg.yaw if use_yaw else None,
            "yaw_rate": msg.yaw_rate if use_rate else None,
        }

    def _mask_acceptable(self, groups: dict[str, Any]) -> bool:
        return True

    def _apply_setpoint(self, sp: dict[str, Any]) -> None:
        """Write a parsed setpoint into the guidance row, per axis: pos > vel > acc > hold."""
        r = self.row
        cur = self._pos()
        modes = []
        pos_t, vel_t, acc_t = list(cur), [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
        for i in range(3):
            if sp["pos_used"][i]:
                modes.append(ph.POS)
                pos_t[i] = sp["pos"][i]
                if sp["vel_used"][i]:
                    vel_t[i] = sp["vel"][i]
                if sp["acc_used"][i]:
                    acc_t[i] = sp["acc"][i]
            elif sp["vel_used"][i]:
                modes.append(ph.VEL)
                vel_t[i] = sp["vel"][i]
                if sp["acc_used"][i]:
                    acc_t[i] = sp["acc"][i]
            elif sp["acc_used"][i]:
                modes.append(ph.ACC)
                vel_t[i] = float(self.phys.vel_ned_m_s[r, i])
                acc_t[i] = sp["acc"][i]
            else:  # axis not commanded: hold it (keep an earlier position target)
                modes.append(ph.POS)
                if self.phys.axis_mode[r, i] == ph.POS:
                    pos_t[i] = float(self.phys.pos_t[r, i])
        self._limit_velocity(vel_t)
        self.phys.axis_mode[r] = modes
        self.phys.pos_t[r] = pos_t
        self.phys.vel_t[r] = vel_t
        self.phys.acc_t[r] = acc_t
        if sp["yaw"] is not None:
            self.phys.yaw_mode[r] = 1
            self.phys.yaw_t_rad[r] = sp["yaw"]
        elif sp["yaw_rate"] is not None:
            self.phys.yaw_mode[r] = 2
            self.phys.yaw_rate_t[r] = sp["yaw_rate"]
        else:
            self.phys.yaw_mode[r] = 0
        self.counters.sp_applied += 1

    def _limit_velocity(self, vel: list[float]) -> None:
        """Flavour hook: PX4 clamps offboard velocity to its MPC limits."""

    def _on_sp_local(self, msg: Any) -> None:
        self._on_setpoint(msg, False)

    def _on_sp_global(self, msg: Any) -> None:
        self._on_setpoint(msg, True)

    def _on_setpoint(self, msg: Any, is_global: bool) -> None:
        raise NotImplementedError

    def _on_set_mode(self, msg: Any) -> None:
        raise NotImplementedError

    # ------------------------------------------------------------ telemetry
    def time_boot_ms(self) -> int:
        return int(self.now * 1000) & 0xFFFFFFFF

    def _noisy_pos(self) -> tuple[float, float, float]:
        x, y, z = self._pos()
        sigma = self._pos_noise_m
        if sigma > 0:
            g = self.rng.gauss
            return x + g(0, sigma), y + g(0, sigma), z + g(0, sigma)
        return x, y, z

    def system_status(self) -> int:
        if self.failsafe:
            return MAV_STATE_CRITICAL
        return MAV_STATE_ACTIVE if self.armed else MAV_STATE_STANDBY

    def landed_state(self) -> int:
        if self.landed:
            return LANDED_ON_GROUND
        if self.task == "takeoff":
            return LANDED_TAKEOFF
        if self.task == "land":
            return LANDED_LANDING
        return LANDED_IN_AIR

    def build(self, msg_id: int) -> Any | None:
        """The message ``msg_id`` as of now, or None if we do not produce it (yet)."""
        builder = _BUILDERS.get(msg_id)
        return None if builder is None else builder(self)

    def _b_heartbeat(self) -> Any:
        return _C["HEARTBEAT"](
            MAV_TYPE_QUADROTOR, self.AUTOPILOT, self.base_mode(), self.custom_mode(), self.system_status(), 3
        )

    def sensor_bits(self) -> tuple[int, int, int]:
        """SYS_STATUS (present, enabled, health) sensor bits."""
        health = _SENSORS & ~(0 if self.gps_fix else _GPS_BIT)
        prearm = PREARM_BIT if self.ready else 0
        return _SENSORS | PREARM_BIT, _SENSORS | PREARM_BIT, health | prearm

    def _b_sys_status(self) -> Any:
        return _C["SYS_STATUS"](*self.sensor_bits(), 150, 12600, 120, 95, 0, 0, 0, 0, 0, 0)

    def _b_system_time(self) -> Any:
        return _C["SYSTEM_TIME"](int((self.wall_epoch_s + self.now) * 1e6), self.time_boot_ms())

    def _b_extended_sys_state(self) -> Any:
        return _C["EXTENDED_SYS_STATE"](0, self.landed_state())

    def _b_attitude(self) -> Any:
        r = self.row
        yaw = float(self.phys.yaw_rad[r])
        a = self.phys.accel_ned[r]
        c, s = math.cos(yaw), math.sin(yaw)
        fwd, right = c * a[0] + s * a[1], -s * a[0] + c * a[1]
        rate = self.phys.yaw_rate_t[r] if self.phys.yaw_mode[r] == 2 else 0.0
        return _C["ATTITUDE"](
            self.time_boot_ms(),
            math.atan2(right, 9.80665),
            -math.atan2(fwd, 9.80665),
            yaw,
            0.0,
            0.0,
            float(rate),
        )

    def _b_ekf_status_report(self) -> Any:
        flags = EKF_READY_FLAGS if self.ready else (1 | EKF_CONST_POS_MODE)
        var = 0.02 if self.ready else 0.8
        return _C["EKF_STATUS_REPORT"](flags, var, var, var, var, 0.0)

    def _estimate(self) -> tuple[float, float, float, float, float, float]:
        """Position (noisy) and velocity as the EKF reports them, local NED."""
        x, y, z = self._noisy_pos()
        vn, ve, vd = self.phys.vel_ned_m_s[self.row].tolist()
        return x, y, z, vn, ve, vd

    def _b_local_position_ned(self) -> Any | None:
        if not self.gps_fix:
            return None  # no origin yet: no position
        return _C["LOCAL_POSITION_NED"](self.time_boot_ms(), *self._estimate())

    def _b_global_position_int(self) -> Any | None:
        if not self.gps_fix:
            return None
        x, y, z, vn, ve, vd = self._estimate()
        g = ned_to_geodetic((x, y, z), self.home)
        hdg_cdeg = round(math.degrees(float(self.phys.yaw_rad[self.row])) * 100) % 36000
        return _C["GLOBAL_POSITION_INT"](
            self.time_boot_ms(),
            round(g.lat_deg * 1e7),
            round(g.lon_deg * 1e7),
            round(g.alt_m * 1000),
            round(-z * 1000),
            _cm(vn),
            _cm(ve),
            _cm(vd),
            hdg_cdeg,
        )

    def _b_gps_raw_int(self) -> Any:
        if not self.gps_fix:
            return _C["GPS_RAW_INT"](int(self.now * 1e6), 1, 0, 0, 0, 9999, 9999, 0, 0, 0)
        x, y, z, vn, ve, _ = self._estimate()
        g = ned_to_geodetic((x, y, z), self.home)
        gs = math.hypot(vn, ve)
        cog = round(math.degrees(math.atan2(ve, vn)) * 100) % 36000 if gs > 0.1 else 0
        return _C["GPS_RAW_INT"](
            int(self.now * 1e6),
            3,
            round(g.lat_deg * 1e7),
            round(g.lon_deg * 1e7),
            round(g.alt_m * 1000),
            121,
            200,
            round(gs * 100),
            cog,
            10,
        )

    def _b_vfr_hud(self) -> Any | None:
        if not self.gps_fix:
            return None
        x, y, z, vn, ve, vd = self._estimate()
        g = ned_to_geodetic((x, y, z), self.home)
        yaw = float(self.phys.yaw_rad[self.row])
        return _C["VFR_HUD"](
            math.hypot(vn, ve),
            math.hypot(vn, ve),
            int(math.degrees(yaw)) % 360,
            50 if self.armed else 0,
            g.alt_m,
            -vd,
        )

    def _b_home_position(self) -> Any | None:
        if not self.gps_fix:
            return None  # no origin yet: no home
        h = self.home
        return _C["HOME_POSITION"](
            round(h.lat_deg * 1e7),
            round(h.lon_deg * 1e7),
            round(h.alt_m * 1000),
            0.0,
            0.0,
            0.0,
            (1.0, 0.0, 0.0, 0.0),
            0.0,
            0.0,
            0.0,
            int(self.now * 1e6),
        )

    def _b_autopilot_version(self) -> Any:
        return self._autopilot_version()

    def _autopilot_version(self) -> Any:
        raise NotImplementedError

    _HANDLERS: dict[str, Callable[[SimVehicle, Any], None]] = {}  # noqa: RUF012 (filled once)


def _cm(v_m_s: float) -> int:
    return max(-32768, min(32767, round(v_m_s * 100)))


_BUILDERS: dict[int, Callable[[SimVehicle], Any | None]] = {
    ID_HEARTBEAT: SimVehicle._b_heartbeat,
    ID_SYS_STATUS: SimVehicle._b_sys_status,
    ID_SYSTEM_TIME: SimVehicle._b_system_time,
    ID_GPS_RAW_INT: SimVehicle._b_gps_raw_int,
    ID_ATTITUDE: SimVehicle._b_attitude,
    ID_LOCAL_POSITION_NED: SimVehicle._b_local_position_ned,
    ID_GLOBAL_POSITION_INT: SimVehicle._b_global_position_int,
    ID_VFR_HUD: SimVehicle._b_vfr_hud,
    ID_AUTOPILOT_VERSION: SimVehicle._b_autopilot_version,
    ID_EKF_STATUS_REPORT: SimVehicle._b_ekf_status_report,
    ID_HOME_POSITION: SimVehicle._b_home_position,
    ID_EXTENDED_SYS_STATE: SimVehicle._b_extended_sys_state,
}


SimVehicle._HANDLERS = {
    "HEARTBEAT": SimVehicle._on_heartbeat,
    "TIMESYNC": SimVehicle._on_timesync,
    "MISSION_REQUEST_LIST": SimVehicle._on_mission_request_list,
    "PARAM_REQUEST_LIST": SimVehicle._on_param_request_list,
    "PARAM_REQUEST_READ": SimVehicle._on_param_request_read,
    "PARAM_SET": SimVehicle._on_param_set,
    "COMMAND_LONG": SimVehicle._on_command_long,
    "COMMAND_INT": SimVehicle._on_command_int,
    "REQUEST_DATA_STREAM": SimVehicle._on_request_data_stream,
    "SET_POSITION_TARGET_LOCAL_NED": SimVehicle._on_sp_local,
    "SET_POSITION_TARGET_GLOBAL_INT": SimVehicle._on_sp_global,
    "SET_MODE": lambda self, msg: self._on_set_mode(msg),
}


# =============================================================================== ArduPilot

# Mode numbers and names are the simulator's own (sitl_stub.modes.COPTER_MODES), not the adapter's.
COPTER_SUPPORTED = frozenset({0, 1, 2, 4, 5, 6, 9, 16, 17})
COPTER_NEEDS_POSITION = frozenset({3, 4, 5, 6, 7, 16, 17, 21})
# SYS_STATUS bits ArduCopter 4.7 SITL adds to the common ones: RC receiver, terrain, battery,
# propulsion present, enabled and healthy; geofence and logging present and healthy but not
# enabled (FENCE_ENABLE 0: MAVProxy reports no "fence breach"); proximity healthy only.
_AP_RC, _AP_FENCE, _AP_TERRAIN, _AP_LOGGING = 0x10000, 0x100000, 0x400000, 0x1000000
_AP_BATTERY, _AP_PROXIMITY, _AP_PROPULSION = 0x2000000, 0x4000000, 0x40000000
_AP_ENABLED_EXTRA = _AP_RC | _AP_TERRAIN | _AP_BATTERY | _AP_PROPULSION
_AP_PRESENT_EXTRA = _AP_ENABLED_EXTRA | _AP_FENCE | _AP_LOGGING
_Z_CONTROL, _XY_CONTROL = 0x2000, 0x4000
COPTER_MANUAL = frozenset({0, 1})  # STABILIZE, ACRO: no altitude or position control
# SYS_STATUS bits of PX4 SIH (May 2026): present 0x0200402f, enabled + RC, health 0x0320c83f
_PX4_PRESENT = 1 | 2 | 4 | 8 | _GPS_BIT | _XY_CONTROL | _AP_BATTERY
_PX4_HEALTH = _PX4_PRESENT | 0x10 | 0x800 | 0x8000 | 0x200000 | _AP_LOGGING
COPTER_NOT_ARMABLE = frozenset({3, 6, 7, 9, 17, 21})
COPTER_GUIDED_FLAG = frozenset({3, 4, 5, 6, 7, 16, 17, 21})
MSG_ID_SET_MODE = 11

_CAP = 1 | 2 | 4 | 8 | 128 | 256 | 8192  # mission float/int, param float, COMMAND_INT,
#                                             SET_POSITION_TARGET_LOCAL/GLOBAL, MAVLINK2
_CAP_PARAM_BYTEWISE = 16
_CAP_PARAM_C_CAST = 131072


class ArduPilotVehicle(SimVehicle):
    """ArduCopter: copter mode numbers, GUIDED setpoints with GUID_TIMEOUT, 'PreArm:' refusals.

    Defaults as measured on ArduCopter 4.7 SITL (bench/wire_probe.py, tests/real_sitl/
    test_wire_facts.py): mode STABILIZE at boot, a warm-up of 40 s during which it reports no
    position at all (LOCAL_POSITION_NED first came at 42.5 s), velocity time constants 0.5 s
    (a 1 m/s GUIDED step: 95 % after 1.6 s there), SYS_STATUS bits as it sends them.
    An accepted arming completes, and is ACKed, ARM_DELAY_S after the command (observed on
    ArduCopter 4.7 SITL); messages that arrive meanwhile are handled after it, in order.
    """

    ARM_DELAY_S = 0.4
    ORIGIN_AT_WARMUP_FRACTION = 1.0  # no position before the EKF is ready (real: ~42 s)

    AUTOPILOT = MAV_AUTOPILOT_ARDUPILOTMEGA
    FLAVOUR = "ardupilot"
    LOCAL_FRAMES = frozenset({1, 7, 8, 9})
    GLOBAL_FRAMES = frozenset({0, 3, 5, 6, 10, 11})
    DEFAULT_INTERVALS = ARDUPILOT_DEFAULT_INTERVALS
    PARAM_DEFAULTS = staticmethod(ardupilot_params)

    def sensor_bits(self) -> tuple[int, int, int]:
        """As ArduCopter sends them: position / altitude control enabled only in the modes
        that use it (present always)."""
        present, enabled, health = super().sensor_bits()
        disabled = (0 if self.mode in COPTER_NEEDS_POSITION | {LAND} else _XY_CONTROL) | (
            _Z_CONTROL | _XY_CONTROL if self.mode in COPTER_MANUAL else 0
        )
        return (
            present | _AP_PRESENT_EXTRA,
            (enabled | _AP_ENABLED_EXTRA) & ~disabled,
            health | _AP_PRESENT_EXTRA | _AP_PROXIMITY,
        )

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self.mode = 0
        self.last_vel_sp_t: float | None = None
        self.braking = False
        super().__init__(*args, **kwargs)

    def apply_params(self) -> None:
        super().apply_params()
        p, r = self.params, self.row
        self.phys.xy_max_m_s[r] = p["WPNAV_SPEED"] / 100.0
        self.phys.up_max_m_s[r] = p["WPNAV_SPEED_UP"] / 100.0
        self.phys.dn_max_m_s[r] = p["WPNAV_SPEED_DN"] / 100.0

    def custom_mode(self) -> int:
        return self.mode

    def mode_name(self) -> str:
        return COPTER_MODES.get(self.mode, str(self.mode))

    def base_mode(self) -> int:
        b = MAV_MODE_FLAG_CUSTOM | MAV_MODE_FLAG_STABILIZE | MAV_MODE_FLAG_MANUAL_INPUT
        if self.mode in COPTER_GUIDED_FLAG:
            b |= MAV_MODE_FLAG_GUIDED
        if self.armed:
            b |= MAV_MODE_FLAG_SAFETY_ARMED
        return b

    # ---------------------------------------------------------------- modes
    def _set_mode_command(self, p: tuple[float, ...]) -> tuple[int, str | None]:
        if not int(p[0]) & MAV_MODE_FLAG_CUSTOM:
            return RESULT_FAILED, "Mode change failed: custom mode flag not set"
        return self.change_mode(int(p[1]))

    def _on_set_mode(self, msg: Any) -> None:
        if not msg.base_mode & MAV_MODE_FLAG_CUSTOM:
            self.ack(MSG_ID_SET_MODE, RESULT_FAILED, msg)
            return
        result, text = self.change_mode(msg.custom_mode)
        self.ack(MSG_ID_SET_MODE, result, msg, text, SEV_WARNING)

    def change_mode(self, mode: int) -> tuple[int, str | None]:
        """Switch flight mode; (MAV_RESULT, refusal text or None)."""
        if mode not in COPTER_SUPPORTED:
            return RESULT_FAILED, f"Mode change failed: mode {mode} not available"
        name = COPTER_MODES[mode]
        if mode in COPTER_NEEDS_POSITION and not self.ready:
            return RESULT_FAILED, f"Mode change failed: {name} requires position"
        if mode == self.mode:
            return RESULT_ACCEPTED, None
        self.mode = mode
        self.failsafe = False
        self.task = ""
        self.last_vel_sp_t = None
        self.braking = False
        self.apply_params()
        if mode == LAND:
            if not self.landed:
                self._start_land()
        elif mode == RTL:
            if not self.landed:
                self._start_rtl(self.params["RTL_ALT"] / 100.0)
        else:
            self.hold()  # GUIDED / LOITER / BRAKE / POSHOLD start at the stopping point
        return RESULT_ACCEPTED, None

    def _mode_land(self) -> tuple[int, str | None]:
        return self.change_mode(LAND)

    def _mode_rtl(self) -> tuple[int, str | None]:
        return self.change_mode(RTL)

    # ---------------------------------------------------------------- arming
    def _arm(self, force: bool, src: Any) -> tuple[int | None, str | None]:
        if self.armed:
            return RESULT_ACCEPTED, None
        if not force:
            if self.mode in COPTER_NOT_ARMABLE:
                return RESULT_FAILED, "Arm: Mode not armable"
            if self.params["ARMING_CHECK"] != 0 and not self.ready:
                return RESULT_FAILED, "PreArm: Need Position Estimate"
        if self.call_at is None:
            self._do_arm()
            return RESULT_ACCEPTED, None
        # Arming takes ARM_DELAY_S: the vehicle arms and ACKs then; what arrives meanwhile
        # waits (the real handler is busy; its refusals are not delayed).
        self.busy = True

        def done(now: float) -> None:
            self.now = now
            if self.alive:
                self._do_arm()
                self.ack(CMD_COMPONENT_ARM_DISARM, RESULT_ACCEPTED, src)
            self._busy_done(now)

        self.call_at(self.now + self.ARM_DELAY_S, done)
        return None, None

    def _disarm(self, force: bool) -> tuple[int, str | None]:
        if not self.armed:
            return RESULT_ACCEPTED, None
        if not self.landed and not force:
            return RESULT_FAILED, "Disarm: not landed"  # (text not observed)
        self._do_disarm()
        return RESULT_ACCEPTED, None

    def _takeoff(self, p: tuple[float, ...]) -> tuple[int, str | None]:
        alt = p[6]
        if not _finite(alt) or alt <= 0.0:
            self.counters.cmd_bad_params += 1
            return RESULT_FAILED, "Takeoff: bad altitude"
        if self.mode != GUIDED:
            return RESULT_FAILED, "Takeoff: not in GUIDED"
        if not self.armed:
            return RESULT_FAILED, "Takeoff: not armed"
        if not self.landed:
            return RESULT_FAILED, "Takeoff: already flying"
        self.last_vel_sp_t = None
        self._start_climb(float(alt), "takeoff")
        return RESULT_ACCEPTED, None

    def _takeoff_complete(self) -> None:
        x, y, _ = self._pos()
        self._set_axes((ph.POS, ph.POS, ph.POS), pos_t=(x, y, -self.task_alt_m))

    def _land_speed(self, alt_m: float) -> float:
        p = self.params
        return (p["WPNAV_SPEED_DN"] if alt_m > 10.0 else p["LAND_SPEED"]) / 100.0

    def _landed_after_land(self, now: float) -> None:
        self.disarm_at = now  # LAND disarms as soon as the land detector triggers

    # ---------------------------------------------------------------- setpoints
    def _mask_acceptable(self, groups: dict[str, Any]) -> bool:
        # ArduCopter needs all three axes of a position / velocity / acceleration vector
        return all(all(used) for used, _ in groups.values())

    def _on_setpoint(self, msg: Any, is_global: bool) -> None:
        if self.mode != GUIDED:  # ArduCopter checks the mode first and ignores silently
            self.counters.sp_ignored_mode += 1
            return
        sp = self._parse_setpoint(msg, is_global)
        if sp is None:
            return
        if self.task == "takeoff":
            self.task = ""  # a new target replaces the takeoff, as in GUIDED
        self._apply_setpoint(sp)
        self.braking = False
        motion = any(sp["vel_used"]) or any(sp["acc_used"])
        self.last_vel_sp_t = self.now if motion else None

    def _tick_flavour(self, now: float) -> None:
        r = self.row
        if (
            self.mode == GUIDED
            and self.last_vel_sp_t is not None
            and now - self.last_vel_sp_t > self.params["GUID_TIMEOUT"]
        ):
            # GUID_TIMEOUT: zero the velocity/acceleration targets, keep position targets
            self.last_vel_sp_t = None
            modes = self.phys.axis_mode[r]
            self.phys.axis_mode[r] = [ph.VEL if m in (ph.VEL, ph.ACC) else m for m in modes]
            self.phys.vel_t[r] = 0.0
            self.phys.acc_t[r] = 0.0
            self.braking = True
        if self.braking and float((self.phys.vel_ned_m_s[r] ** 2).sum()) < 0.01:
            self.braking = False
            self.hold()
        delay = self.params["DISARM_DELAY"]
        if (
            self.armed
            and self.landed
            and self.task != "takeoff"
            and self.mode != LAND
            and delay > 0
            and now - max(self.landed_since, self.armed_at) > delay
        ):
            self._do_disarm()

    def _autopilot_version(self) -> Any:
        return _C["AUTOPILOT_VERSION"](
            _CAP | _CAP_PARAM_C_CAST,
            (4 << 24) | (7 << 16),
            0,
            0,
            0,
            b"stub\0\0\0\0",
            b"\0" * 8,
            b"\0" * 8,
            0,
            0,
            0x5354554200000000 + self.sysid,
        )


# =============================================================================== PX4

# Mode numbers are the simulator's own (sitl_stub.modes), not the adapter's; names here are
# the ones PX4 prints in its STATUSTEXTs.
_MAIN = {name: num for num, name in PX4_MAIN_MODES.items()}
_SUB = {name: num for num, name in PX4_AUTO_SUB_MODES.items()}
PX4_MANUAL, PX4_ALTCTL, PX4_POSCTL = _MAIN["MANUAL"], _MAIN["ALTCTL"], _MAIN["POSCTL"]
PX4_AUTO, PX4_ACRO, PX4_OFFBOARD, PX4_STABILIZED = (
    _MAIN["AUTO"],
    _MAIN["ACRO"],
    _MAIN["OFFBOARD"],
    _MAIN["STABILIZED"],
)
SUB_TAKEOFF, SUB_LOITER, SUB_MISSION = _SUB["TAKEOFF"], _SUB["LOITER"], _SUB["MISSION"]
SUB_RTL, SUB_LAND = _SUB["RTL"], _SUB["LAND"]
PX4_MODES = {
    (PX4_MANUAL, 0): "Manual",
    (PX4_ALTCTL, 0): "Altitude",
    (PX4_POSCTL, 0): "Position",
    (PX4_ACRO, 0): "Acro",
    (PX4_STABILIZED, 0): "Stabilized",
    (PX4_OFFBOARD, 0): "Offboard",
    (PX4_AUTO, SUB_TAKEOFF): "Takeoff",
    (PX4_AUTO, SUB_LOITER): "Hold",
    (PX4_AUTO, SUB_MISSION): "Mission",
    (PX4_AUTO, SUB_RTL): "Return",
    (PX4_AUTO, SUB_LAND): "Land",
}
HOLD = (PX4_AUTO, SUB_LOITER)
PX4_HEALTH_TEXT = "Arming denied: Resolve system health failures first"


class Px4Vehicle(SimVehicle):
    """PX4 multicopter: main/sub modes, OFFBOARD rules (1 s of setpoints, COM_OF_LOSS_T,
    COM_OBL_RC_ACT), NAV_TAKEOFF altitude AMSL, bytewise integer parameters.

    Defaults: mode Hold at boot, ready after 1 s, velocity time constants 2.5 s horizontal
    and 1 s vertical (the SIH quad's ~2-3 s response to offboard velocity).
    """

    AUTOPILOT = MAV_AUTOPILOT_PX4
    FLAVOUR = "px4"
    LOCAL_FRAMES = frozenset({1, 8})
    GLOBAL_FRAMES = frozenset({0, 3, 5, 6})
    DEFAULT_INTERVALS = PX4_DEFAULT_INTERVALS
    PARAM_DEFAULTS = staticmethod(px4_params)

    def sensor_bits(self) -> tuple[int, int, int]:
        """As PX4 SIH sends them: gyro, accel, mag, baro, GPS, XY control and battery present;
        RC enabled (not present); health adds its attitude, motors, AHRS, logging and
        pre-arm bits (PREARM health without presence, as PX4 does)."""
        present = _PX4_PRESENT
        health = _PX4_HEALTH & ~(0 if self.gps_fix else _GPS_BIT) | (PREARM_BIT if self.ready else 0)
        return present, present | _AP_RC, health

    PARAM_BYTEWISE = True  # PX4 sends integer parameters' bits in the float field

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self.main, self.sub = HOLD
        self.sp_last_t: float | None = None
        self.sp_stream_start: float | None = None
        self.last_sp: dict[str, Any] | None = None
        self.takeoff_alt_m = 2.5
        super().__init__(*args, **kwargs)

    def apply_params(self) -> None:
        super().apply_params()
        p, r = self.params, self.row
        self.phys.xy_max_m_s[r] = min(p["MPC_XY_CRUISE"], p["MPC_XY_VEL_MAX"])  # auto modes
        self.phys.up_max_m_s[r] = p["MPC_TKO_SPEED"] if self.task == "takeoff" else p["MPC_Z_VEL_MAX_UP"]
        self.phys.dn_max_m_s[r] = p["MPC_Z_VEL_MAX_DN"]

    def custom_mode(self) -> int:
        return px4_custom_mode(self.main, self.sub if self.main == PX4_AUTO else 0)

    def mode_name(self) -> str:
        return PX4_MODES.get((self.main, self.sub if self.main == PX4_AUTO else 0), "?")

    def base_mode(self) -> int:
        b = MAV_MODE_FLAG_CUSTOM
        if self.main in (PX4_AUTO, PX4_OFFBOARD):
            b |= MAV_MODE_FLAG_AUTO | MAV_MODE_FLAG_GUIDED | MAV_MODE_FLAG_STABILIZE
        else:
            b |= MAV_MODE_FLAG_MANUAL_INPUT | MAV_MODE_FLAG_STABILIZE
        if self.armed:
            b |= MAV_MODE_FLAG_SAFETY_ARMED
        return b

    def _unsupported_result(self) -> int:
        return RESULT_UNSUPPORTED

    def _on_request_data_stream(self, msg: Any) -> None:
        self.counters.unhandled_type += 1  # PX4 does not implement the legacy stream groups

    # ---------------------------------------------------------------- modes
    def _offboard_signal_ok(self) -> bool:
        """Setpoints arriving (gaps < 0.5 s, i.e. > 2 Hz) for more than 1 s."""
        return (
            self.sp_last_t is not None
            and self.sp_stream_start is not None
            and self.now - self.sp_last_t <= 0.5
            and self.now - self.sp_stream_start > 1.0
        )

    def _set_mode_command(self, p: tuple[float, ...]) -> tuple[int, str | None]:
        if not int(p[0]) & MAV_MODE_FLAG_CUSTOM:
            return RESULT_DENIED, None
        sub = int(p[2]) if _finite(p[2]) else 0
        return self.change_mode(int(p[1]), sub)

    def _on_set_mode(self, msg: Any) -> None:
        main, sub = px4_split_mode(msg.custom_mode)
        result, text = self.change_mode(main, sub) if msg.base_mode & 1 else (RESULT_DENIED, None)
        self.ack(CMD_DO_SET_MODE, result, msg, text, SEV_WARNING)

    def change_mode(self, main: int, sub: int = 0) -> tuple[int, str | None]:
        """Switch to main/sub mode; (MAV_RESULT, refusal text or None)."""
        key = (main, sub if main == PX4_AUTO else 0)
        name = PX4_MODES.get(key)
        if name is None:
            return RESULT_DENIED, None
        if main in (PX4_MANUAL, PX4_ALTCTL, PX4_POSCTL, PX4_ACRO, PX4_STABILIZED):
            # no RC on the stub: manual modes are not available (as on PX4 without sticks)
            return RESULT_TEMP_REJECTED, f"Switching to {name} is currently not available"
        if key == (PX4_AUTO, SUB_MISSION):
            return RESULT_TEMP_REJECTED, "Switching to Mission is currently not available"
        if not self.gps_fix:
            return RESULT_TEMP_REJECTED, f"Switching to {name} is currently not available"
        if main == PX4_OFFBOARD and not self._offboard_signal_ok():
            return RESULT_TEMP_REJECTED, "Switching to Offboard is currently not available"
        self._enter(key)
        return RESULT_ACCEPTED, None

    def _enter(self, key: tuple[int, int]) -> None:
        self.main, self.sub = key if key[0] == PX4_AUTO else (key[0], 0)
        self.failsafe = False
        self.task = ""
        self.apply_params()
        if key == HOLD:
            self.hold()
        elif key == (PX4_AUTO, SUB_TAKEOFF):
            if self.armed and self.landed:
                self._climb_takeoff()
            else:
                self.hold()
        elif key == (PX4_AUTO, SUB_LAND):
            if not self.landed:
                self._start_land()
        elif key == (PX4_AUTO, SUB_RTL):
            if not self.landed:
                self._start_rtl(self.params["RTL_RETURN_ALT"], self.params["RTL_MIN_DIST"])
        elif key[0] == PX4_OFFBOARD:
            self.phys.hold_ground[self.row] = False
            if self.last_sp is not None:
                self._apply_setpoint(self.last_sp)
            else:
                self.hold()

    def _climb_takeoff(self) -> None:
        self._start_climb(self.takeoff_alt_m, "takeoff")
        self.phys.up_max_m_s[self.row] = self.params["MPC_TKO_SPEED"]

    def _mode_land(self) -> tuple[int, str | None]:
        return self.change_mode(PX4_AUTO, SUB_LAND)

    def _mode_rtl(self) -> tuple[int, str | None]:
        return self.change_mode(PX4_AUTO, SUB_RTL)

    # ---------------------------------------------------------------- arming
    def _arm(self, force: bool, src: Any) -> tuple[int | None, str | None]:
        if self.armed:
            return RESULT_ACCEPTED, None
        if not force:
            if not self.ready:
                self.statustext(SEV_CRITICAL, "Preflight Fail: no heading reference")
                return RESULT_TEMP_REJECTED, PX4_HEALTH_TEXT
            key = (self.main, self.sub if self.main == PX4_AUTO else 0)
            if key in ((PX4_AUTO, SUB_LAND), (PX4_AUTO, SUB_RTL)) or (
                self.main == PX4_OFFBOARD and not self._offboard_signal_ok()
            ):
                return RESULT_TEMP_REJECTED, PX4_HEALTH_TEXT
        self._do_arm()
        if (self.main, self.sub) == (PX4_AUTO, SUB_TAKEOFF) and self.landed:
            self._climb_takeoff()
        elif self.main == PX4_OFFBOARD and self.last_sp is not None:
            self.phys.hold_ground[self.row] = False
            self._apply_setpoint(self.last_sp)
        return RESULT_ACCEPTED, None

    def _disarm(self, force: bool) -> tuple[int, str | None]:
        if not self.armed:
            return RESULT_ACCEPTED, None
        if not self.landed and not force:
            return RESULT_TEMP_REJECTED, "Disarming denied: not landed"
        self._do_disarm()
        return RESULT_ACCEPTED, None

    def _takeoff(self, p: tuple[float, ...]) -> tuple[int, str | None]:
        if not self.gps_fix:
            return RESULT_TEMP_REJECTED, "Takeoff denied: no position"  # (text not observed)
        alt_amsl = p[6]
        if _finite(alt_amsl):
            alt = float(alt_amsl) - self.home.alt_m  # PX4: param7 is AMSL, not above home
            if alt <= 0.5:
                self.counters.cmd_bad_params += 1
                return RESULT_DENIED, "Takeoff denied: altitude below home"
        else:
            alt = self.params["MIS_TAKEOFF_ALT"]  # NaN: MIS_TAKEOFF_ALT above home
        if not self.landed:
            return RESULT_TEMP_REJECTED, "Takeoff denied: already flying"
        self.takeoff_alt_m = alt
        self._enter((PX4_AUTO, SUB_TAKEOFF))
        return RESULT_ACCEPTED, None

    def _takeoff_complete(self) -> None:
        self._enter(HOLD)  # AUTO.TAKEOFF ends in AUTO.LOITER

    def _land_speed(self, alt_m: float) -> float:
        p = self.params
        return p["MPC_Z_VEL_MAX_DN"] if alt_m > 10.0 else p["MPC_LAND_SPEED"]

    def _landed_after_land(self, now: float) -> None:
        d = self.params["COM_DISARM_LAND"]
        if d >= 0:
            self.disarm_at = now + d

    # ---------------------------------------------------------------- setpoints
    def _limit_velocity(self, vel: list[float]) -> None:
        p = self.params
        h = math.hypot(vel[0], vel[1])
        vmax = p["MPC_XY_VEL_MAX"]
        if h > vmax:
            vel[0] *= vmax / h
            vel[1] *= vmax / h
        vel[2] = min(max(vel[2], -p["MPC_Z_VEL_MAX_UP"]), p["MPC_Z_VEL_MAX_DN"])

    def _on_setpoint(self, msg: Any, is_global: bool) -> None:
        sp = self._parse_setpoint(msg, is_global)
        if sp is None:
            return
        # any valid setpoint keeps the offboard signal alive, whatever the mode
        if self.sp_last_t is None or self.now - self.sp_last_t > 0.5:
            self.sp_stream_start = self.now
        self.sp_last_t = self.now
        self.last_sp = sp
        if self.main != PX4_OFFBOARD:
            self.counters.sp_ignored_mode += 1
            return
        self._apply_setpoint(sp)

    def _tick_flavour(self, now: float) -> None:
        p = self.params
        if self.main == PX4_OFFBOARD and (
            self.sp_last_t is None or now - self.sp_last_t > p["COM_OF_LOSS_T"]
        ):
            self._offboard_lost()
        if self.armed and self.landed and self.main != PX4_OFFBOARD:
            preflight = (
                not self.took_off
                and p["COM_DISARM_PRFLT"] > 0
                and self.task != "takeoff"
                and now - self.armed_at > p["COM_DISARM_PRFLT"]
            )
            after_landing = (
                self.took_off
                and p["COM_DISARM_LAND"] >= 0
                and self.disarm_at is None
                and now - self.landed_since > max(p["COM_DISARM_LAND"], 0.0)
            )
            if preflight or after_landing:
                self._do_disarm()

    def _offboard_lost(self) -> None:
        """Offboard signal lost: the COM_OBL_RC_ACT action (no RC: 0-2 become Return)."""
        act = int(self.params["COM_OBL_RC_ACT"])
        self.statustext(SEV_CRITICAL, "Failsafe activated")
        if act in (0, 1, 2, 3):
            self._enter((PX4_AUTO, SUB_RTL))
        elif act == 4:
            self._enter((PX4_AUTO, SUB_LAND))
        elif act == 5:
            self._enter(HOLD)
        else:  # 6 terminate, 7 disarm: motors off
            self._enter(HOLD)
            self._do_disarm()
        self.failsafe = True

    def _autopilot_version(self) -> Any:
        return _C["AUTOPILOT_VERSION"](
            _CAP | _CAP_PARAM_BYTEWISE,
            (1 << 24) | (16 << 16) | 255,
            0,
            0,
            0,
            b"stub\0\0\0\0",
            b"\0" * 8,
            b"\0" * 8,
            0,
            0,
            0x5354554200000000 + self.sysid,
        )


def make_vehicle(
    flavour: str,
    spec: VehicleSpec,
    phys: ph.FleetPhysics,
    row: int,
    send: Callable[[bytes], None],
    **kwargs: Any,
) -> SimVehicle:
    """A vehicle of flavour ``ardupilot`` or ``px4``."""
    cls = {"ardupilot": ArduPilotVehicle, "px4": Px4Vehicle}.get(flavour)
    if cls is None:
        raise ValueError(f"unknown autopilot flavour {flavour!r} (ardupilot or px4)")
    return cls(spec, phys, row, send, **kwargs)
