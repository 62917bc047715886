"""MAVLink numbers and message classes the stub's vehicles put on the wire.

The MAVLink enum values the adapters in :mod:`gcs_formation.autopilots` do not define
(vehicle type, system states, command results, STATUSTEXT severities, landed states, a few
command and message ids), the SYS_STATUS sensor bits and AUTOPILOT_VERSION capability bits
both flavours report, and the pymavlink message classes the vehicles build (``_C[name]``).
Shared by the ``sitl_stub.vehicle_*`` modules; constants and one validity test, no state.
"""

from __future__ import annotations

import math

from gcs_formation.mavlink.codec import message_class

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
_GPS_BIT = 32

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
    """Are all ``values`` finite numbers (no NaN, no infinity, nothing but int / float)?"""
    return all(isinstance(v, (int, float)) and math.isfinite(v) for v in values)


# SYS_STATUS bits ArduCopter 4.7 SITL adds to the common ones: RC receiver, terrain, battery,
# propulsion present, enabled and healthy; geofence and logging present and healthy but not
# enabled (FENCE_ENABLE 0: MAVProxy reports no "fence breach"); proximity healthy only.
_AP_RC, _AP_FENCE, _AP_TERRAIN, _AP_LOGGING = 0x10000, 0x100000, 0x400000, 0x1000000
_AP_BATTERY, _AP_PROXIMITY, _AP_PROPULSION = 0x2000000, 0x4000000, 0x40000000
_AP_ENABLED_EXTRA = _AP_RC | _AP_TERRAIN | _AP_BATTERY | _AP_PROPULSION
_AP_PRESENT_EXTRA = _AP_ENABLED_EXTRA | _AP_FENCE | _AP_LOGGING
_Z_CONTROL, _XY_CONTROL = 0x2000, 0x4000

# AUTOPILOT_VERSION capabilities of both flavours, and the parameter encoding bits
_CAP = 1 | 2 | 4 | 8 | 128 | 256 | 8192  # mission float/int, param float, COMMAND_INT,
#                                             SET_POSITION_TARGET_LOCAL/GLOBAL, MAVLINK2
_CAP_PARAM_BYTEWISE = 16
_CAP_PARAM_C_CAST = 131072
