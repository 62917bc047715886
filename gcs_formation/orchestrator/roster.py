"""Who is who: the mission's vehicles found on the links, and what they say, logged.

Vehicles on different links may share a MAVLink system id (SITL instances, radios), so a
vehicle is known by (link index, system id), never by its system id alone. A vehicle is
discovered by its autopilot's first HEARTBEAT; from then on its mode changes, command
acknowledgements and STATUSTEXTs go to the event log.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any, Protocol

from gcs_formation.autopilots import AutopilotAdapter, adapter_for_vehicle
from gcs_formation.autopilots.mavlink_ids import MAV_COMP_ID_AUTOPILOT1, MAV_RESULT_NAMES
from gcs_formation.geodesy import GeoPoint
from gcs_formation.logs import EventLog
from gcs_formation.mavlink.messages import CommandAck, Heartbeat, StatusText
from gcs_formation.mavlink.router import FleetRouter
from gcs_formation.mavlink.vehicle import VehicleSession
from gcs_formation.mission.schema import Mission
from gcs_formation.orchestrator.plans import Phase


class _Report(Protocol):
    """What discovery writes into a vehicle's report (the runner's VehicleReport)."""

    autopilot: str
    phase: str


class Roster:
    """The mission's vehicles on ``router``'s links (``link_of[vehicle_id]``: link index).

    ``sessions`` and ``adapters`` (by vehicle id) fill as vehicles are discovered; a vehicle
    discovered after :attr:`origin` is known gets it at once. ``t_of(now_s)`` is the event
    time of a clock time [s].
    """

    def __init__(
        self,
        mission: Mission,
        router: FleetRouter,
        link_of: dict[int, int],
        *,
        events: EventLog,
        reports: Mapping[int, _Report],
        t_of: Callable[[float], float],
    ) -> None:
        self.ids = mission.vehicle_ids
        self.autopilot = mission.flight.autopilot
        self.router = router
        self.link_of = link_of
        self.events = events
        self.reports = reports
        self._t = t_of
        self.sessions: dict[int, VehicleSession] = {}
        self.adapters: dict[int, AutopilotAdapter] = {}
        #: the mission frame's geodetic origin, once known
        self.origin: GeoPoint | None = None
        #: (link index, MAVLink system id) -> mission vehicle id
        self.vehicle_of: dict[tuple[int, int], int] = {}
        for v in mission.vehicles:
            key = (link_of[v.id], v.mavlink_system_id)
            if key in self.vehicle_of:
                raise ValueError(
                    f"vehicles {self.vehicle_of[key]} and {v.id} are both system id {key[1]} on link {key[0]}"
                )
            self.vehicle_of[key] = v.id
            router.expect(*key)
        self._link_index = {id(link): i for i, link in enumerate(router.links)}
        self._rows_cache: list[VehicleSession | None] | None = None
        self._rows_count = -1

    def row_sessions(self) -> list[VehicleSession | None]:
        """Sessions in mission row order (None: not discovered); cached once all are known."""
        cached = self._rows_cache
        if cached is None or len(self.sessions) != self._rows_count:
            cached = [self.sessions.get(vid) for vid in self.ids]
            if all(s is not None for s in cached):
                self._rows_cache, self._rows_count = cached, len(self.sessions)
        return cached

    def on_record(self, s: VehicleSession, rec: Any, now_s: float) -> None:
        """A record received on ``s`` at ``now_s`` [s]: a vehicle discovered, or a mode
        change, an acknowledgement, a STATUSTEXT logged."""
        link_index = self._link_index.get(id(s.link))
        if link_index is None:  # a link added after we started
            self._link_index = {id(link): i for i, link in enumerate(self.router.links)}
            link_index = self._link_index[id(s.link)]
        vid = self.vehicle_of.get((link_index, s.system_id))
        if vid is None:
            return
        autopilot_heartbeat = isinstance(rec, Heartbeat) and rec.component_id == MAV_COMP_ID_AUTOPILOT1
        if vid not in self.sessions and autopilot_heartbeat:
            self._discovered(vid, s, rec, now_s)
        elif autopilot_heartbeat and vid in self.adapters:
            previous = getattr(s, "_logged_mode", None)
            state = (rec.custom_mode, rec.armed)
            if previous != state:
                s._logged_mode = state  # type: ignore[attr-defined]
                self.events.write(
                    "mode",
                    self._t(now_s),
                    vehicle=vid,
                    mode=self.adapters[vid].mode_name(rec.custom_mode),
                    armed=rec.armed,
                )
        elif isinstance(rec, CommandAck):
            self.events.write(
                "ack",
                self._t(now_s),
                vehicle=vid,
                command=rec.command,
                result=MAV_RESULT_NAMES.get(rec.result, rec.result),
            )
        elif isinstance(rec, StatusText):
            self.events.write("statustext", self._t(now_s), vehicle=vid, severity=rec.severity, text=rec.text)

    def _discovered(self, vid: int, s: VehicleSession, hb: Heartbeat, now_s: float) -> None:
        """Vehicle ``vid``'s first autopilot HEARTBEAT: its session and adapter."""
        s.vehicle_id = vid
        self.sessions[vid] = s
        adapter = adapter_for_vehicle(hb.autopilot, self.autopilot)
        self.adapters[vid] = adapter
        self.reports[vid].autopilot = adapter.name
        self.reports[vid].phase = Phase.DISCOVERED.value
        self.events.write(
            "discovered",
            self._t(now_s),
            vehicle=vid,
            autopilot=adapter.name,
            mode=adapter.mode_name(hb.custom_mode),
            armed=hb.armed,
            link=self.link_of[vid],
            system_id=s.system_id,
            addr=str(s.addr),
        )
        if self.origin is not None:
            s.set_origin(self.origin)
