"""ArduPilot Copter: GUIDED (custom mode 4), takeoff in GUIDED to an altitude above home.

Facts used (shared/design/autopilot_facts.md, observed on ArduCopter 4.7 SITL): streams
must be requested with SET_MESSAGE_INTERVAL; SET_POSITION_TARGET_* is obeyed only in GUIDED;
a velocity target is flown for GUID_TIMEOUT (3 s) after the last one, then the vehicle
brakes — which is the failsafe we rely on when our process stops streaming.
"""

from __future__ import annotations

from gcs_formation.autopilots.base import CommandSpec, StreamRequest, arm, command, gcs_streams
from gcs_formation.autopilots.mavlink_ids import (
    MAV_CMD_DO_SET_MODE,
    MAV_CMD_NAV_TAKEOFF,
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    MAV_PARAM_TYPE_REAL32,
)

COPTER_MODES = {
    0: "STABILIZE",
    1: "ACRO",
    2: "ALT_HOLD",
    3: "AUTO",
    4: "GUIDED",
    5: "LOITER",
    6: "RTL",
    7: "CIRCLE",
    9: "LAND",
    16: "POSHOLD",
    17: "BRAKE",
    20: "GUIDED_NOGPS",
    21: "SMART_RTL",
    23: "FOLLOW",
}
GUIDED, LOITER, RTL, LAND, BRAKE = 4, 5, 6, 9, 17


def _mode(custom_mode: int, name: str) -> CommandSpec:
    return command(MAV_CMD_DO_SET_MODE, f"set mode {name}", MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode)


class ArduPilotCopter:
    """Adapter for ArduPilot Copter."""

    name = "ardupilot"
    #: GUIDED takes setpoints as soon as it is entered
    setpoints_before_formation_mode_s = 0.0
    #: PSC_POSXY_P's default (Copter 4.x): GUIDED flies v + P (p_target - p), the target
    #: moving on by the velocity between our setpoints (AC_PosControl::input_pos_vel_accel_xy)
    position_gain_1_s = 1.0
    #: a GUIDED velocity step is 95 % done after 1.6 s: back-stepping flies velocities only
    slow_velocity_loop = False
    #: its reports agree with its positions to 2.5 % (a factor the targets take out);
    #: compensated anyway, the pigeon D-T1 on ArduCopter SITL did not form (2.06 m)
    velocity_estimate_drifts = False

    def mode_name(self, custom_mode: int) -> str:
        return COPTER_MODES.get(custom_mode, f"MODE{custom_mode}")

    def formation_mode(self) -> CommandSpec:
        return _mode(GUIDED, "GUIDED")

    def in_formation_mode(self, custom_mode: int) -> bool:
        return custom_mode == GUIDED

    def takeoff_mode(self) -> CommandSpec:
        return _mode(GUIDED, "GUIDED")

    def in_takeoff_mode(self, custom_mode: int) -> bool:
        return custom_mode == GUIDED

    def takeoff(self, alt_above_home_m: float, home_alt_amsl_m: float) -> CommandSpec:
        # ArduPilot's param7 is the altitude above home.
        return command(
            MAV_CMD_NAV_TAKEOFF, f"take off to {alt_above_home_m:g} m", 0, 0, 0, 0, 0, 0, alt_above_home_m
        )

    def hold(self) -> CommandSpec:
        return _mode(BRAKE, "BRAKE")

    def land(self) -> CommandSpec:
        return _mode(LAND, "LAND")

    def rtl(self) -> CommandSpec:
        return _mode(RTL, "RTL")

    def stream_requests(self, position_rate_hz: float) -> list[StreamRequest]:
        """ArduPilot streams nothing but HEARTBEAT until asked, one message at a time."""
        return gcs_streams(position_rate_hz)

    def commanded_mode(self, spec: CommandSpec) -> int:
        return int(spec.params[1])

    def in_commanded_mode(self, custom_mode: int | None, spec: CommandSpec) -> bool:
        return custom_mode is not None and custom_mode == self.commanded_mode(spec)

    def arm(self) -> CommandSpec:
        return arm()

    def setup_params(self) -> dict[str, float]:
        return {}

    def rtl_altitude_params(self, alt_above_home_m: float) -> dict[str, float]:
        """RTL_ALT is in centimetres above home."""
        return {"RTL_ALT": round(alt_above_home_m * 100.0)}

    def param_on_wire(self, name: str, value: float) -> tuple[float, int]:
        """ArduPilot carries every parameter as a float value."""
        return float(value), MAV_PARAM_TYPE_REAL32

    def param_from_wire(self, wire_value: float, param_type: int) -> float:
        return wire_value
