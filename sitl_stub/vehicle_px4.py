"""The PX4 flavour of the stub: its main / sub modes, OFFBOARD rules, arming and timers.

:class:`Px4Vehicle` follows ``shared/design/autopilot_facts.md`` (observed PX4 SITL): main /
sub mode numbers (:mod:`sitl_stub.modes`) and the names PX4 prints, no manual modes (no RC),
OFFBOARD only after 1 s of setpoints, the COM_OF_LOSS_T / COM_OBL_RC_ACT failsafe,
NAV_TAKEOFF altitude AMSL, COM_DISARM_LAND / COM_DISARM_PRFLT, MPC_* velocity limits,
bytewise integer parameters, and the SYS_STATUS / AUTOPILOT_VERSION of PX4 SIH. Where a
detail was not observed the code says so.
"""

from __future__ import annotations

import math
from typing import Any

from gcs_formation.autopilots.mavlink_ids import (
    MAV_AUTOPILOT_PX4,
    MAV_MODE_FLAG_SAFETY_ARMED,
)
from gcs_formation.autopilots.mavlink_ids import MAV_CMD_DO_SET_MODE as CMD_DO_SET_MODE
from gcs_formation.autopilots.mavlink_ids import MAV_MODE_FLAG_CUSTOM_MODE_ENABLED as MAV_MODE_FLAG_CUSTOM
from gcs_formation.autopilots.mavlink_ids import MSG_EXTENDED_SYS_STATE as ID_EXTENDED_SYS_STATE
from gcs_formation.autopilots.mavlink_ids import MSG_GLOBAL_POSITION_INT as ID_GLOBAL_POSITION_INT
from gcs_formation.autopilots.mavlink_ids import MSG_GPS_RAW_INT as ID_GPS_RAW_INT
from gcs_formation.autopilots.mavlink_ids import MSG_HOME_POSITION as ID_HOME_POSITION
from gcs_formation.autopilots.mavlink_ids import MSG_LOCAL_POSITION_NED as ID_LOCAL_POSITION_NED
from gcs_formation.autopilots.mavlink_ids import MSG_SYS_STATUS as ID_SYS_STATUS
from sitl_stub.modes import PX4_AUTO_SUB_MODES, PX4_MAIN_MODES, px4_custom_mode, px4_split_mode
from sitl_stub.params import px4_params
from sitl_stub.vehicle_handlers import SimVehicle
from sitl_stub.wire import (
    _AP_BATTERY,
    _AP_LOGGING,
    _AP_RC,
    _C,
    _CAP,
    _CAP_PARAM_BYTEWISE,
    _GPS_BIT,
    _XY_CONTROL,
    ID_ATTITUDE,
    ID_HEARTBEAT,
    ID_VFR_HUD,
    MAV_MODE_FLAG_AUTO,
    MAV_MODE_FLAG_GUIDED,
    MAV_MODE_FLAG_MANUAL_INPUT,
    MAV_MODE_FLAG_STABILIZE,
    PREARM_BIT,
    RESULT_ACCEPTED,
    RESULT_DENIED,
    RESULT_TEMP_REJECTED,
    RESULT_UNSUPPORTED,
    SEV_CRITICAL,
    SEV_WARNING,
    _finite,
)

# Streams a flavour sends without being asked, {msg id: interval [s]} in simulated time.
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
# SYS_STATUS bits of PX4 SIH (May 2026): present 0x0200402f, enabled + RC, health 0x0320c83f
_PX4_PRESENT = 1 | 2 | 4 | 8 | _GPS_BIT | _XY_CONTROL | _AP_BATTERY
_PX4_HEALTH = _PX4_PRESENT | 0x10 | 0x800 | 0x8000 | 0x200000 | _AP_LOGGING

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
