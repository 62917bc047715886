"""Autopilot dialects: one small adapter per firmware (modes, arming, takeoff, failsafes).

Adapters only build command specs and read heartbeats; they never touch a socket. Chosen
from the HEARTBEAT's autopilot field (3 = ArduPilot, 12 = PX4) or the mission.
"""

from __future__ import annotations

from gcs_formation.autopilots.ardupilot import ArduPilotCopter
from gcs_formation.autopilots.base import AutopilotAdapter, CommandSpec
from gcs_formation.autopilots.px4 import Px4

MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12

__all__ = ["ArduPilotCopter", "AutopilotAdapter", "CommandSpec", "Px4", "adapter_for"]


def adapter_for(autopilot: int | str) -> AutopilotAdapter:
    """The adapter for a HEARTBEAT autopilot id or a mission name ('ardupilot', 'px4')."""
    if autopilot in (MAV_AUTOPILOT_ARDUPILOTMEGA, "ardupilot"):
        return ArduPilotCopter()
    if autopilot in (MAV_AUTOPILOT_PX4, "px4"):
        return Px4()
    raise ValueError(f"unsupported autopilot {autopilot!r} (ArduPilot = 3 and PX4 = 12 are)")
