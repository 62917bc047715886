"""The ArduCopter flavour of the stub: its modes, arming, takeoff / land rules and timers.

:class:`ArduPilotVehicle` follows ``shared/design/autopilot_facts.md`` (observed ArduCopter
4.7 SITL): copter mode numbers (:data:`sitl_stub.modes.COPTER_MODES`), which modes it flies
and which need a position, 'PreArm:' / 'Arm:' refusals, an arming that takes
:attr:`~ArduPilotVehicle.ARM_DELAY_S`, NAV_TAKEOFF only armed in GUIDED, setpoints only in
GUIDED with all three axes of a vector, GUID_TIMEOUT braking, DISARM_DELAY, and the
SYS_STATUS / AUTOPILOT_VERSION it reports. Where a detail was not observed the code says so.
"""

from __future__ import annotations

from typing import Any

from gcs_formation.autopilots.mavlink_ids import (
    MAV_AUTOPILOT_ARDUPILOTMEGA,
    MAV_MODE_FLAG_SAFETY_ARMED,
)
from gcs_formation.autopilots.mavlink_ids import MAV_CMD_COMPONENT_ARM_DISARM as CMD_COMPONENT_ARM_DISARM
from gcs_formation.autopilots.mavlink_ids import MAV_MODE_FLAG_CUSTOM_MODE_ENABLED as MAV_MODE_FLAG_CUSTOM
from sitl_stub import physics as ph
from sitl_stub.modes import COPTER_GUIDED as GUIDED
from sitl_stub.modes import COPTER_LAND as LAND
from sitl_stub.modes import COPTER_MODES
from sitl_stub.modes import COPTER_RTL as RTL
from sitl_stub.params import ardupilot_params
from sitl_stub.vehicle_handlers import SimVehicle
from sitl_stub.wire import (
    _AP_ENABLED_EXTRA,
    _AP_PRESENT_EXTRA,
    _AP_PROXIMITY,
    _C,
    _CAP,
    _CAP_PARAM_C_CAST,
    _XY_CONTROL,
    _Z_CONTROL,
    ID_HEARTBEAT,
    MAV_MODE_FLAG_GUIDED,
    MAV_MODE_FLAG_MANUAL_INPUT,
    MAV_MODE_FLAG_STABILIZE,
    RESULT_ACCEPTED,
    RESULT_FAILED,
    SEV_WARNING,
    _finite,
)

# Streams a flavour sends without being asked, {msg id: interval [s]} in simulated time.
# ArduCopter streams nothing but HEARTBEAT until asked (SRn_ defaults are 0 for Copter).
ARDUPILOT_DEFAULT_INTERVALS: dict[int, float] = {ID_HEARTBEAT: 1.0}

# Mode numbers and names are the simulator's own (sitl_stub.modes.COPTER_MODES), not the adapter's.
COPTER_SUPPORTED = frozenset({0, 1, 2, 4, 5, 6, 9, 16, 17})
COPTER_NEEDS_POSITION = frozenset({3, 4, 5, 6, 7, 16, 17, 21})
COPTER_MANUAL = frozenset({0, 1})  # STABILIZE, ACRO: no altitude or position control
COPTER_NOT_ARMABLE = frozenset({3, 6, 7, 9, 17, 21})
COPTER_GUIDED_FLAG = frozenset({3, 4, 5, 6, 7, 16, 17, 21})
MSG_ID_SET_MODE = 11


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
    POS_TARGET_MOVES = True  # AC_PosControl::input_pos_vel_accel_xy advances the target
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
