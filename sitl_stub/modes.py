"""The simulator's own flight-mode numbers: ArduCopter's mode table and PX4's main/sub encoding.

Written from the firmwares' facts (ArduCopter ``mode.h``, PX4 ``px4_custom_mode.h``), not
imported from :mod:`gcs_formation.autopilots`: the stub is what the adapters are tested
against, so a wrong number in an adapter must not be wrong here too. Both this module and
the adapters are checked against pymavlink's tables in ``tests/unit/test_autopilot_modes.py``.
"""

from __future__ import annotations

#: ArduCopter custom_mode -> name (the modes the stub knows of; it flies fewer).
COPTER_MODES: dict[int, str] = {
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
COPTER_GUIDED, COPTER_RTL, COPTER_LAND = 4, 6, 9

#: PX4 main modes (custom_mode bits 16..23).
PX4_MAIN_MODES: dict[int, str] = {
    1: "MANUAL",
    2: "ALTCTL",
    3: "POSCTL",
    4: "AUTO",
    5: "ACRO",
    6: "OFFBOARD",
    7: "STABILIZED",
}
#: PX4 AUTO sub modes (custom_mode bits 24..31).
PX4_AUTO_SUB_MODES: dict[int, str] = {
    1: "READY",
    2: "TAKEOFF",
    3: "LOITER",
    4: "MISSION",
    5: "RTL",
    6: "LAND",
}


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """HEARTBEAT custom_mode of PX4 main mode ``main`` and sub mode ``sub``."""
    return (main << 16) | (sub << 24)


def px4_split_mode(custom_mode: int) -> tuple[int, int]:
    """(main, sub) of a PX4 HEARTBEAT custom_mode."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
