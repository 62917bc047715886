"""PX4: OFFBOARD (main mode 6) after > 1 s of streamed setpoints; takeoff in AUTO.TAKEOFF.

Facts used (shared/design/autopilot_facts.md, observed on PX4 SITL): custom_mode =
main << 16 | sub << 24; DO_SET_MODE(1, main, sub); NAV_TAKEOFF param7 is an altitude AMSL;
arming is refused from a mode that cannot arm, so select Hold (AUTO.LOITER) first; when
setpoints stop for COM_OF_LOSS_T (1 s) the offboard-loss action COM_OBL_RC_ACT fires; we
set it to Hold (5) deliberately instead of relying on the default.
"""

from __future__ import annotations

import struct

from gcs_formation.autopilots.base import CommandSpec, StreamRequest, arm, command, gcs_streams
from gcs_formation.autopilots.mavlink_ids import (
    MAV_CMD_DO_SET_MODE,
    MAV_CMD_NAV_TAKEOFF,
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    MAV_PARAM_TYPE_INT32,
    MAV_PARAM_TYPE_REAL32,
)

MAIN_MODES = {
    1: "MANUAL",
    2: "ALTCTL",
    3: "POSCTL",
    4: "AUTO",
    5: "ACRO",
    6: "OFFBOARD",
    7: "STABILIZED",
    8: "RATTITUDE",
}
AUTO_SUB = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND"}
#: the main mode whose sub modes (AUTO_SUB) are named "AUTO.<sub>"
AUTO_MAIN_MODE = 4
OFFBOARD = (6, 0)
HOLD = (AUTO_MAIN_MODE, 3)
TAKEOFF = (AUTO_MAIN_MODE, 2)
LAND = (AUTO_MAIN_MODE, 6)
RTL = (AUTO_MAIN_MODE, 5)
COM_OBL_RC_ACT_HOLD = 5.0
#: our setpoints stream this long [s] before OFFBOARD is asked for: PX4 refuses it until
#: they have for > 1 s (the rest is margin for a lossy link)
SETPOINTS_BEFORE_OFFBOARD_S = 1.5
_INT32_PARAMS = {"COM_OBL_RC_ACT", "MAV_SYS_ID", "COM_RC_IN_MODE", "NAV_DLL_ACT", "NAV_RCL_ACT"}


def int_param_on_wire(value: int) -> float:
    """PX4 carries an INT32 parameter bytewise in PARAM_SET's float field."""
    return float(struct.unpack("<f", struct.pack("<i", int(value)))[0])


def int_param_from_wire(wire_value: float) -> int:
    return int(struct.unpack("<i", struct.pack("<f", wire_value))[0])


def custom_mode(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


def split_mode(mode: int) -> tuple[int, int]:
    return (mode >> 16) & 0xFF, (mode >> 24) & 0xFF


def _mode(main_sub: tuple[int, int], name: str) -> CommandSpec:
    return command(
        MAV_CMD_DO_SET_MODE, f"set mode {name}", MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main_sub[0], main_sub[1]
    )


class Px4:
    """Adapter for PX4 multicopters."""

    name = "px4"
    setpoints_before_formation_mode_s = SETPOINTS_BEFORE_OFFBOARD_S
    #: MPC_XY_P's default: OFFBOARD flies v + P (p_target - p), the target held between
    #: our setpoints
    position_gain_1_s = 0.95
    #: SIH answers an OFFBOARD velocity step only 88 % after 5 s; back-stepping's Z-T1 at
    #: copter scale (15-20 s) flew 3.6-4.1 m with position targets, 6.2-7.2 m without
    slow_velocity_loop = True
    #: SIH's velocity estimate wanders 0.1-0.4 m/s off its positions' motion; sent in its
    #: terms, the diamond's vehicles sit 0.08-0.15 m from their targets instead of 0.32-0.47 m
    velocity_estimate_drifts = True

    def mode_name(self, custom_mode_value: int) -> str:
        main, sub = split_mode(custom_mode_value)
        if main == AUTO_MAIN_MODE:
            return f"AUTO.{AUTO_SUB.get(sub, sub)}"
        return MAIN_MODES.get(main, f"MODE{main}")

    def formation_mode(self) -> CommandSpec:
        return _mode(OFFBOARD, "OFFBOARD")

    def in_formation_mode(self, custom_mode_value: int) -> bool:
        return split_mode(custom_mode_value)[0] == OFFBOARD[0]

    def takeoff_mode(self) -> CommandSpec:
        return _mode(HOLD, "AUTO.LOITER (Hold)")

    def in_takeoff_mode(self, custom_mode_value: int) -> bool:
        return split_mode(custom_mode_value) in (HOLD, TAKEOFF)

    def takeoff(self, alt_above_home_m: float, home_alt_amsl_m: float) -> CommandSpec:
        # PX4's param7 is AMSL (observed: home 489.4 m, param7 499.4 climbed to 9.9 m).
        return command(
            MAV_CMD_NAV_TAKEOFF,
            f"take off to {alt_above_home_m:g} m",
            0,
            0,
            0,
            float("nan"),
            float("nan"),
            float("nan"),
            home_alt_amsl_m + alt_above_home_m,
        )

    def hold(self) -> CommandSpec:
        return _mode(HOLD, "AUTO.LOITER (Hold)")

    def land(self) -> CommandSpec:
        return _mode(LAND, "AUTO.LAND")

    def rtl(self) -> CommandSpec:
        return _mode(RTL, "AUTO.RTL")

    def stream_requests(self, position_rate_hz: float) -> list[StreamRequest]:
        return gcs_streams(position_rate_hz)

    def commanded_mode(self, spec: CommandSpec) -> int:
        return custom_mode(int(spec.params[1]), int(spec.params[2]))

    def in_commanded_mode(self, custom_mode_value: int | None, spec: CommandSpec) -> bool:
        return custom_mode_value is not None and custom_mode_value == self.commanded_mode(spec)

    def arm(self) -> CommandSpec:
        return arm()

    def setup_params(self) -> dict[str, float]:
        return {"COM_OBL_RC_ACT": COM_OBL_RC_ACT_HOLD}

    def rtl_altitude_params(self, alt_above_home_m: float) -> dict[str, float]:
        """RTL_RETURN_ALT is in metres above home."""
        return {"RTL_RETURN_ALT": float(alt_above_home_m)}

    def param_on_wire(self, name: str, value: float) -> tuple[float, int]:
        """(wire value, MAV_PARAM_TYPE) for PARAM_SET; PX4's integer parameters are INT32."""
        if name in _INT32_PARAMS:
            return int_param_on_wire(int(value)), MAV_PARAM_TYPE_INT32
        return float(value), MAV_PARAM_TYPE_REAL32

    def param_from_wire(self, wire_value: float, param_type: int) -> float:
        return float(int_param_from_wire(wire_value)) if param_type == MAV_PARAM_TYPE_INT32 else wire_value
