"""Autopilot state machines of the stub: ArduPilot Copter and PX4, as seen on the wire.

One vehicle per MAVLink system id (:func:`make_vehicle`). It decodes datagrams with its own
codec, answers commands, parameters and stream requests, keeps mode / arming / landed state,
and writes its guidance into one row of :class:`sitl_stub.physics.FleetPhysics`. Frames: the
vehicle's local NED about its own home (EKF origin); geodetic around that home.

This module is the vehicles' public face: :func:`make_vehicle` and the names other code uses.
The machinery is one class per concern, each layer a subclass of the one before:

- :mod:`sitl_stub.vehicle_core`: :class:`VehicleSpec`, :class:`VehicleCounters`, state,
  parameters, sending, the message pump and signing refusals;
- :mod:`sitl_stub.vehicle_telemetry`: stream intervals, stream commands, message builders;
- :mod:`sitl_stub.vehicle_guidance`: holds, climbs, landings, RTL, the periodic tick;
- :mod:`sitl_stub.vehicle_setpoints`: SET_POSITION_TARGET_* validation and frames;
- :mod:`sitl_stub.vehicle_handlers`: :class:`SimVehicle`, commands, parameters, routing;
- :mod:`sitl_stub.vehicle_ardupilot` and :mod:`sitl_stub.vehicle_px4`: the two flavours'
  modes, arming, takeoff / land rules and failsafe timers;
- :mod:`sitl_stub.wire`: the MAVLink numbers and message classes they share.

The behaviour follows ``shared/design/autopilot_facts.md`` (observed ArduCopter 4.7 and
PX4 SITL); where a detail was not observed the code says so. Everything that is not a
valid message for us (bad bytes, wrong target, unknown ids, non-finite values, frames or
masks the autopilot would not take) is counted in :class:`VehicleCounters` and ignored.

Signing (``signing=`` a :class:`~gcs_formation.mavlink.signing.SigningSetup`): the vehicle
signs everything it sends; frames with a bad signature or a replayed/stale timestamp, and
unsigned frames when the setup requires signatures, never reach a handler (so they change
no state, heartbeats included). Each is counted (``rejected_unsigned``,
``rejected_bad_signature``, ``rejected_replay``) and, except for heartbeats, answered with
a STATUSTEXT at most once per :data:`SIGNING_TEXT_PERIOD_S`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from sitl_stub import physics as ph
from sitl_stub.modes import COPTER_GUIDED as GUIDED
from sitl_stub.modes import COPTER_LAND as LAND
from sitl_stub.modes import COPTER_RTL as RTL
from sitl_stub.vehicle_ardupilot import (
    ARDUPILOT_DEFAULT_INTERVALS,
    COPTER_GUIDED_FLAG,
    COPTER_MANUAL,
    COPTER_NEEDS_POSITION,
    COPTER_NOT_ARMABLE,
    COPTER_SUPPORTED,
    ArduPilotVehicle,
)
from sitl_stub.vehicle_core import MAX_HELD_MESSAGES, SIGNING_TEXT_PERIOD_S, VehicleCounters, VehicleSpec
from sitl_stub.vehicle_handlers import SimVehicle
from sitl_stub.vehicle_px4 import HOLD, PX4_DEFAULT_INTERVALS, PX4_HEALTH_TEXT, PX4_MODES, Px4Vehicle
from sitl_stub.vehicle_telemetry import STREAMABLE

__all__ = [
    "ARDUPILOT_DEFAULT_INTERVALS",
    "COPTER_GUIDED_FLAG",
    "COPTER_MANUAL",
    "COPTER_NEEDS_POSITION",
    "COPTER_NOT_ARMABLE",
    "COPTER_SUPPORTED",
    "GUIDED",
    "HOLD",
    "LAND",
    "MAX_HELD_MESSAGES",
    "PX4_DEFAULT_INTERVALS",
    "PX4_HEALTH_TEXT",
    "PX4_MODES",
    "RTL",
    "SIGNING_TEXT_PERIOD_S",
    "STREAMABLE",
    "ArduPilotVehicle",
    "Px4Vehicle",
    "SimVehicle",
    "VehicleCounters",
    "VehicleSpec",
    "make_vehicle",
]


def make_vehicle(
    flavour: str,
    spec: VehicleSpec,
    phys: ph.FleetPhysics,
    row: int,
    send: Callable[[bytes], None],
    **kwargs: Any,
) -> SimVehicle:
    """A vehicle of flavour ``ardupilot`` or ``px4``."""
    cls = {"ardupilot": ArduPilotVehicle, "px4": Px4Vehicle}.get(flavour)
    if cls is None:
        raise ValueError(f"unknown autopilot flavour {flavour!r} (ardupilot or px4)")
    return cls(spec, phys, row, send, **kwargs)
