"""The core of a stub vehicle: its configuration, state, parameters and message pump.

:class:`VehicleCore` is the bottom layer of :class:`~sitl_stub.vehicle_handlers.SimVehicle`
(layers: core, :mod:`~sitl_stub.vehicle_telemetry`, :mod:`~sitl_stub.vehicle_guidance`,
:mod:`~sitl_stub.vehicle_setpoints`, :mod:`~sitl_stub.vehicle_handlers`; the flavours
subclass the top one). It holds what every layer uses: the :class:`VehicleSpec`, the
:class:`VehicleCounters` of ignored input, mode / arming / landed state, the parameter table
pushed into the vehicle's row of :class:`sitl_stub.physics.FleetPhysics`, and the I/O:
sending (STATUSTEXT chunking, COMMAND_ACK), decoding datagrams, holding messages while the
autopilot is busy, refusing badly signed frames (see :mod:`sitl_stub.vehicle`), and routing
each message to its handler in :attr:`VehicleCore._HANDLERS` after checking its target.
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from gcs_formation.geodesy import GeoPoint
from gcs_formation.mavlink.codec import MavCodec, dialect
from gcs_formation.mavlink.signing import REJECT_BAD_SIGNATURE, REJECT_UNSIGNED, SigningSetup
from sitl_stub import physics as ph
from sitl_stub.params import Param, ParamTable
from sitl_stub.wire import _C, ID_HEARTBEAT, SEV_CRITICAL, SEV_WARNING

MAX_HELD_MESSAGES = 10_000  # messages kept while the autopilot is busy; more are dropped
SIGNING_TEXT_PERIOD_S = 1.0  # at most one "refused" STATUSTEXT per this [s, simulated]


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


class VehicleCore:
    """State and I/O of one vehicle (the bottom layer of SimVehicle; flavours define modes)."""

    AUTOPILOT = 0
    FLAVOUR = ""
    LOCAL_FRAMES: frozenset[int] = frozenset()
    GLOBAL_FRAMES: frozenset[int] = frozenset()
    DEFAULT_INTERVALS: dict[int, float] = {}  # noqa: RUF012 (class constant, never mutated)
    #: the flavour's parameter table ``(sysid, tau_s=...) -> list[Param]`` and its encoding
    PARAM_DEFAULTS: Callable[..., list[Param]]
    PARAM_BYTEWISE = False
    #: message type -> handler, a SimVehicle method (filled by :mod:`sitl_stub.vehicle_handlers`)
    _HANDLERS: dict[str, Callable[[Any, Any], None]] = {}  # noqa: RUF012 (filled once)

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
        self.on_interval_change: Callable[[VehicleCore, int], None] | None = None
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

    # ------------------------------------------------------------ state
    def _pos(self) -> tuple[float, float, float]:
        """Position of this vehicle, local NED about its home [m]."""
        x, y, z = self.phys.pos_ned_m[self.row].tolist()
        return x, y, z

    def kill(self) -> None:
        """The vehicle dies: stops answering and streaming (a fault)."""
        self.alive = False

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
