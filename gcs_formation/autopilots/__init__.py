"""Autopilot dialects: one small adapter per firmware (modes, arming, takeoff, failsafes).

Adapters only build command specs and read heartbeats; they never touch a socket. Chosen
from the HEARTBEAT's autopilot field (MAV_AUTOPILOT: ArduPilot, PX4) or the mission. The
MAVLink numbers they and the orchestrator use are in :mod:`.mavlink_ids`.
"""

from __future__ import annotations

from gcs_formation.autopilots.ardupilot import ArduPilotCopter
from gcs_formation.autopilots.base import AutopilotAdapter, CommandSpec
from gcs_formation.autopilots.mavlink_ids import MAV_AUTOPILOT_ARDUPILOTMEGA, MAV_AUTOPILOT_PX4
from gcs_formation.autopilots.px4 import Px4

__all__ = [
    "MAV_AUTOPILOT_ARDUPILOTMEGA",
    "MAV_AUTOPILOT_PX4",
    "ArduPilotCopter",
    "AutopilotAdapter",
    "CommandSpec",
    "Px4",
    "adapter_for",
    "adapter_for_vehicle",
]


def adapter_for(autopilot: int | str) -> AutopilotAdapter:
    """The adapter for a HEARTBEAT autopilot id or a mission name ('ardupilot', 'px4')."""
    if autopilot in (MAV_AUTOPILOT_ARDUPILOTMEGA, "ardupilot"):
        return ArduPilotCopter()
    if autopilot in (MAV_AUTOPILOT_PX4, "px4"):
        return Px4()
    raise ValueError(
        f"unsupported autopilot {autopilot!r} (ArduPilot = {MAV_AUTOPILOT_ARDUPILOTMEGA} and "
        f"PX4 = {MAV_AUTOPILOT_PX4} are)"
    )


def adapter_for_vehicle(heartbeat_autopilot: int, mission_autopilot: str) -> AutopilotAdapter:
    """The adapter for the firmware a vehicle's HEARTBEAT names (its MAV_AUTOPILOT id), or,
    when that is an id without an adapter (e.g. MAV_AUTOPILOT_GENERIC), for the mission's
    ``flight.autopilot`` ('ardupilot', 'px4')."""
    if heartbeat_autopilot in (MAV_AUTOPILOT_ARDUPILOTMEGA, MAV_AUTOPILOT_PX4):
        return adapter_for(heartbeat_autopilot)
    return adapter_for(mission_autopilot)
