"""The MAVLink numbers (common message set) that the orchestrator, the adapters and the stub use.

These are the one place they are defined. Each is named as in the MAVLink XML (``MAV_CMD_*``,
``MAV_RESULT_*``, ...), and a message id is ``MSG_<MESSAGE NAME>``. Firmware-specific numbers
(ArduCopter's mode table, PX4's main/sub modes) are not here: they live in their adapter.

They are plain ``int`` constants, not enums, on purpose: they go onto the wire, into the event
log (JSON, ``repr``) and into hot-path comparisons exactly as the bare numbers did. This
package never imports pymavlink (only ``gcs_formation.mavlink`` does), so
``tests/unit/test_autopilot_modes.py`` checks every value here against pymavlink's tables.
"""

from __future__ import annotations

from typing import Final

# ------------------------------------------------------- MAV_AUTOPILOT (HEARTBEAT.autopilot)
MAV_AUTOPILOT_ARDUPILOTMEGA: Final = 3
MAV_AUTOPILOT_INVALID: Final = 8  # what a GCS (we) puts in its own HEARTBEAT
MAV_AUTOPILOT_PX4: Final = 12

# ------------------------------------------------------- MAV_COMPONENT (header component id)
MAV_COMP_ID_AUTOPILOT1: Final = 1  # the flight controller itself (not a camera, a gimbal...)

# ------------------------------------------------------- MAV_CMD (COMMAND_LONG.command)
MAV_CMD_NAV_RETURN_TO_LAUNCH: Final = 20
MAV_CMD_NAV_LAND: Final = 21
MAV_CMD_NAV_TAKEOFF: Final = 22
MAV_CMD_DO_SET_MODE: Final = 176
MAV_CMD_COMPONENT_ARM_DISARM: Final = 400
MAV_CMD_SET_MESSAGE_INTERVAL: Final = 511
MAV_CMD_REQUEST_MESSAGE: Final = 512
#: MAV_CMD_COMPONENT_ARM_DISARM param2 that skips the pre-arm checks (force arm)
FORCE_ARM_MAGIC: Final = 21196.0

# ------------------------------------------------------- MAV_RESULT (COMMAND_ACK.result)
MAV_RESULT_ACCEPTED: Final = 0
MAV_RESULT_TEMPORARILY_REJECTED: Final = 1
MAV_RESULT_DENIED: Final = 2
MAV_RESULT_UNSUPPORTED: Final = 3
MAV_RESULT_FAILED: Final = 4
MAV_RESULT_IN_PROGRESS: Final = 5
MAV_RESULT_CANCELLED: Final = 6
#: MAV_RESULT value -> its name without the prefix (for the event log and error messages)
MAV_RESULT_NAMES: Final[dict[int, str]] = {
    MAV_RESULT_ACCEPTED: "ACCEPTED",
    MAV_RESULT_TEMPORARILY_REJECTED: "TEMPORARILY_REJECTED",
    MAV_RESULT_DENIED: "DENIED",
    MAV_RESULT_UNSUPPORTED: "UNSUPPORTED",
    MAV_RESULT_FAILED: "FAILED",
    MAV_RESULT_IN_PROGRESS: "IN_PROGRESS",
    MAV_RESULT_CANCELLED: "CANCELLED",
}

# ------------------------------------------------------- MAV_MODE_FLAG (HEARTBEAT.base_mode bits)
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED: Final = 1
MAV_MODE_FLAG_SAFETY_ARMED: Final = 128

# ------------------------------------------------------- MAV_PARAM_TYPE (PARAM_SET.param_type)
MAV_PARAM_TYPE_INT32: Final = 6
MAV_PARAM_TYPE_REAL32: Final = 9

# ------------------------------------------------------- MAV_LANDED_STATE (EXTENDED_SYS_STATE)
MAV_LANDED_STATE_ON_GROUND: Final = 1

# ------------------------------------------------------- message ids
MSG_HEARTBEAT: Final = 0
MSG_SYS_STATUS: Final = 1
MSG_GPS_RAW_INT: Final = 24
MSG_LOCAL_POSITION_NED: Final = 32
MSG_GLOBAL_POSITION_INT: Final = 33
MSG_SET_POSITION_TARGET_LOCAL_NED: Final = 84
MSG_HOME_POSITION: Final = 242
MSG_EXTENDED_SYS_STATE: Final = 245
