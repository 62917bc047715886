"""The phases of a flight, in order: discovery, set-up, launch, entry, formation, landing.

:class:`FlightPhases` is mixed into :class:`~gcs_formation.orchestrator.runner.FlightRunner`:
each phase builds its plan from :mod:`~gcs_formation.orchestrator.plans` (every vehicle's
steps, or a fleet-wide transit) and runs it on the runner's loop. The law's controller is
built at the entry points with the heap frozen out of the garbage collector, and thawed
when the formation ends, however it ends (:meth:`FlightPhases._frozen_heap`).

Frames and units: positions NED [m] in the mission frame, times [s] on the runner's clock.
"""

from __future__ import annotations

import gc
import math
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from typing import TYPE_CHECKING

import numpy as np

from gcs_formation.autopilots import AutopilotAdapter
from gcs_formation.autopilots.mavlink_ids import MAV_LANDED_STATE_ON_GROUND
from gcs_formation.errors import LinkTimeout, VehicleCommandError
from gcs_formation.geodesy import GeoPoint
from gcs_formation.logs import EventLog
from gcs_formation.mavlink.messages import Setpoint
from gcs_formation.mavlink.vehicle import VehicleSession
from gcs_formation.mission.schema import FlightConfig, Mission
from gcs_formation.models.limits import RowLimits
from gcs_formation.models.reference import PositionReference
from gcs_formation.orchestrator import plans
from gcs_formation.orchestrator.core import FleetObservation, FormationController
from gcs_formation.orchestrator.failsafes import FailsafeResponse
from gcs_formation.orchestrator.fleet import heard_s
from gcs_formation.orchestrator.ladder import Rung
from gcs_formation.orchestrator.plans import Phase, Transit, TransitCommand
from gcs_formation.orchestrator.roster import Roster
from gcs_formation.orchestrator.steps import VehiclePlan

if TYPE_CHECKING:
    from gcs_formation.orchestrator.runner import VehicleReport


class FlightPhases:
    """The phases, on the loop and the state of the runner they are mixed into."""

    # the runner's state the phases use (see FlightRunner.__init__)
    mission: Mission
    flight: FlightConfig
    ids: tuple[int, ...]
    clock: Callable[[], float]
    events: EventLog
    roster: Roster
    sessions: dict[int, VehicleSession]
    adapters: dict[int, AutopilotAdapter]
    reports: dict[int, VehicleReport]
    observed_only: set[int]
    failsafes: FailsafeResponse
    controller: FormationController | None
    reference: PositionReference | None
    sent_limits: RowLimits | None
    stream: dict[int, Setpoint]
    stream_period_s: float
    setpoint_hold_s: float
    next_stream_s: float
    frame_height_m: float
    fail_silent: bool
    phase: Phase
    _transit: TransitCommand | None
    _frozen_depth: int
    _heap_frozen: bool
    unreachable_at_end: list[int]

    if TYPE_CHECKING:  # the runner's loop (FlightRunner)

        @property
        def origin(self) -> GeoPoint | None: ...
        @origin.setter
        def origin(self, origin: GeoPoint | None) -> None: ...
        @property
        def out_of_formation(self) -> set[int]: ...
        @property
        def rung(self) -> dict[int, Rung]: ...

        def pump_until(self, done: Callable[[], bool], timeout_s: float, what: str) -> None: ...
        def run_plans(
            self, plans: dict[int, VehiclePlan], phase: str, *, keep_going: bool = False
        ) -> None: ...
        def _fly_transit(self, transit: Transit, phase: Phase) -> None: ...
        def _observe(self, now_s: float) -> FleetObservation: ...
        def _t(self, now_s: float) -> float: ...

    def discover(self) -> None:
        self.phase = Phase.DISCOVERY
        self.pump_until(
            lambda: all(v in self.sessions for v in self.ids),
            self.flight.setup_timeout_s,
            f"discovery of vehicles {list(self.ids)} (heard: {sorted(self.sessions)})",
        )

    def prepare(self) -> None:
        """Streams, parameters, home, the shared origin, readiness."""
        if self.flight.origin is not None:
            o = self.flight.origin
            self.origin = GeoPoint(o.lat_deg, o.lon_deg, o.alt_amsl_m)
        setup = {
            vid: VehiclePlan(
                self.sessions[vid],
                plans.setup_steps(
                    self.adapters[vid], row, self.mission, observed_only=vid in self.observed_only
                ),
            )
            for row, vid in enumerate(self.ids)
        }
        self.run_plans(setup, Phase.PREPARE)
        if self.origin is None:
            home = self.sessions[self.ids[0]].home
            assert home is not None
            self.origin = GeoPoint(home.lat_deg, home.lon_deg, home.alt_amsl_m)
        for s in self.sessions.values():
            s.set_origin(self.origin)
        self.events.write(
            "origin",
            0.0,
            lat_deg=self.origin.lat_deg,
            lon_deg=self.origin.lon_deg,
            alt_m=self.origin.alt_m,
            frame_height_m=self.frame_height_m,
        )

    def launch(self) -> None:
        """Mode, arm, take off to the entry altitude, then hover under our setpoints.

        Raises:
            VehicleCommandError: two vehicles stand closer than the minimum separation
                (their vertical takeoffs could touch); nothing is armed.
        """
        entry = plans.entry_points(self.mission)
        on_ground = self._observe(self.clock()).pos_ned_m
        known = [r for r, vid in enumerate(self.ids) if vid in self.sessions]
        d_min_m = self.mission.safety.separation_m
        close = plans.close_columns(self.ids, known, on_ground, d_min_m)
        if close:
            a, b, gap = close[0]
            self.events.write("takeoff_refused", self._t(self.clock()), pairs=[list(c) for c in close])
            raise VehicleCommandError(
                f"vehicles {a} and {b} stand {gap:.2f} m apart, closer than safety.min_separation_m "
                f"({d_min_m:g} m): their takeoffs could touch; nothing was armed (place them further apart)"
            )
        launch = {}
        for r, vid in enumerate(self.ids):
            s, ad = self.sessions[vid], self.adapters[vid]
            if vid in self.observed_only:
                launch[vid] = VehiclePlan(s, plans.external_leader_steps(self.flight))
                continue
            alt_m = max(
                self.flight.takeoff.min_alt_m, -(entry[r, 2] - self.frame_height_m) - self._home_height(s)
            )
            home_amsl_m = s.home.alt_amsl_m if s.home is not None else 0.0
            launch[vid] = VehiclePlan(s, plans.launch_steps(ad, alt_m, home_amsl_m, self.flight, self._hover))
        self.run_plans(launch, Phase.LAUNCH)

    def _home_height(self, s: VehicleSession) -> float:
        """Height of the vehicle's home above the mission origin's ground [m]."""
        offset = s.local_origin_in_mission_ned()
        if offset is None or s.home is None:
            return 0.0
        return float(-(offset[2] + s.home.pos_ned_m[2]))

    def _hover(self, v: VehicleSession) -> None:
        """Hover: zero velocity, altitude held by the autopilot's own zero vz."""
        self.stream[v.vehicle_id] = Setpoint(vel_ned_m_s=(0.0, 0.0, 0.0))

    def enter(self) -> None:
        """Fly to the entry points, build the law there, then run up so mission time 0
        starts at (p0, v0)."""
        with self._frozen_heap():
            flown = np.array([vid not in self.observed_only for vid in self.ids])
            run_up_s = plans.run_up_s(self.mission, flown)
            to_points = plans.transit_shaper(self.mission, flown, hold_s=self.setpoint_hold_s)
            onto_initial = plans.transit_shaper(self.mission, flown, hold_s=self.setpoint_hold_s, run_up=True)
            self._fly_transit(plans.to_entry_points(self.mission, flown, to_points), Phase.ENTRY)
            self.events.write("entry_reached", self.clock())
            self._build_controller()
            if run_up_s > 0:
                run_up = plans.run_up(self.mission, onto_initial, self.clock(), self.stream_period_s)
                self._fly_transit(run_up, Phase.ENTRY)

    def _build_controller(self) -> None:
        """The law and its controller, built while the vehicles still hover at their entry
        points (not between the run-up and mission time 0: at speed-up 15 the build and the
        collection below took 3.7 simulated seconds without setpoints, and GUID_TIMEOUT
        stopped the vehicles the run-up had just brought up to speed)."""
        tracking = self.flight.tracking
        wants_targets = tracking.setpoint == "position_velocity" or (
            tracking.setpoint == "auto" and self._auto_wants_targets()
        )
        gains = np.array(
            [
                self.adapters[vid].position_gain_1_s if vid in self.adapters else 1.0
                for vid in self.mission.vehicle_ids
            ],
            dtype=float,
        )
        # the shield certifies each setpoint as flown: feed-forward and the position loop's
        # correction (at most gain x leash) included; a row it changes goes out velocity only
        self.controller = FormationController(
            self.mission,
            link_timeout_s=self.flight.link_timeout_s,
            setpoint_hold_s=self.setpoint_hold_s,
            sends_feedforward=True,
            position_loop_m_s=gains * tracking.leash_m if wants_targets else None,
        )
        self.failsafes.controller = self.controller
        compensate = tracking.velocity_offset == "compensate" or (
            tracking.velocity_offset == "auto" and self._all_adapters("velocity_estimate_drifts")
        )
        if compensate:
            self.sent_limits = RowLimits(self.controller.shaper.limits)
        if wants_targets:
            self.reference = PositionReference(self.controller.shaper.limits, gains, tracking.leash_m)
        self.events.write(
            "tracking",
            self.clock(),
            setpoint="position_velocity" if wants_targets else "velocity",
            velocity_offset="compensate" if compensate else "ignore",
            why=f"flight.tracking: {tracking.setpoint}",
        )
        # why: a full collection walking the set-up objects mid-formation is a multi-ms stall
        # of the control tick; freeze them out of the collector until the formation ends.
        assert self._frozen_depth > 0, "build the controller inside _frozen_heap()"
        gc.collect()
        gc.freeze()
        self._heap_frozen = True

    def _auto_wants_targets(self) -> bool:
        """``flight.tracking.setpoint: auto``: position targets behind a DES follower (its
        ~0.2 1/s position gain leaves a real velocity loop's deficit standing), and behind
        back-stepping on autopilots whose velocity loop is slow (it closes a firm position
        loop itself: on the stub a second one doubled Z-T1's error at 10 s)."""
        law = self.mission.formation.law
        if law == "des_follower":
            return True
        return law == "backstepping" and self._all_adapters("slow_velocity_loop")

    def _all_adapters(self, fact: str) -> bool:
        """Whether the mission's vehicles have adapters and each says ``fact`` (a boolean
        attribute of :class:`AutopilotAdapter`)."""
        adapters = [self.adapters[vid] for vid in self.mission.vehicle_ids if vid in self.adapters]
        return bool(adapters) and all(bool(getattr(a, fact)) for a in adapters)

    @contextmanager
    def _frozen_heap(self) -> Iterator[None]:
        """The heap frozen by :meth:`_build_controller` inside this block is unfrozen when
        the outermost such block ends, however it ends (an abort in the run-up included)."""
        self._frozen_depth += 1
        try:
            yield
        finally:
            self._frozen_depth -= 1
            if self._frozen_depth == 0 and self._heap_frozen:
                self._heap_frozen = False
                gc.unfreeze()

    def formation(self) -> None:
        """Run the law until the mission's duration is flown."""
        with self._frozen_heap():
            if self.controller is None:
                self._build_controller()
            controller = self.controller
            assert controller is not None
            self._transit = None
            self.stream.clear()
            now = self.clock()
            controller.start(now)
            self.phase = Phase.FORMATION
            for vid in self.ids:
                self.reports[vid].phase = Phase.FORMATION.value
            self.events.write("formation_start", 0.0, law=self.mission.formation.law)
            self._warn_without_leader_heading(now)
            self.next_stream_s = now
            self.pump_until(
                lambda: controller.finished,
                self.mission.timing.duration_s + self.flight.timeouts.formation_margin_s,
                "formation",
            )
        self.events.write(
            "formation_end", self._t(self.clock()), skipped_law_samples=controller.skipped_law_samples
        )

    def _warn_without_leader_heading(self, now_s: float) -> None:
        """``formation.frame: heading`` behind a leader that has reported no heading
        (GLOBAL_POSITION_INT not received, or its hdg unknown): say so once; the formation
        turns with the leader's course until it reports one."""
        leader = self.mission.leader.vehicle_id
        if leader is None or not self.mission.turns_with_leader_heading:
            return
        yaw = self._observe(now_s).yaw_rad
        if yaw is None or not math.isfinite(float(yaw[self.ids.index(leader)])):
            self.events.write(
                "no_leader_heading",
                0.0,
                vehicle=leader,
                why="formation.frame: heading, and no heading reported yet: the slots turn with its course",
            )

    def _spread_before_landing(self) -> None:
        """Vehicles that would land within ``safety.min_separation_m`` of each other (one
        over another: their descents meet) first fly, shaped by the safety layer, to the
        spots they took off from (checked apart by :meth:`launch`) at their altitude; the
        vehicles they were close to are obstacles, the rest hover. Vehicles we cannot move
        (out of the formation in hold, or unreachable) stay where they are."""
        d_min_m = self.mission.safety.separation_m
        if d_min_m is None:
            return
        now = self.clock()
        obs = self._observe(now)
        airborne = {
            r: s
            for r, s in enumerate(self.roster.row_sessions())
            if s is not None and s.armed and math.isfinite(heard_s(s))
        }
        close = plans.close_columns(self.ids, list(airborne), obs.pos_ned_m, d_min_m)
        if not close:
            return
        stay = self.out_of_formation | self.observed_only
        movable = {
            self.ids[r]
            for r, s in airborne.items()
            if self.ids[r] not in stay and now - heard_s(s) <= self.flight.link_timeout_s
        }
        movers = sorted({v for pair in close for v in pair[:2] if v in movable}, key=self.ids.index)
        self.events.write(
            "landing_spread", self._t(now), pairs=[[a, b, round(g, 3)] for a, b, g in close], moving=movers
        )
        if not movers:
            return
        targets = obs.pos_ned_m.copy()
        for vid in movers:
            r, s = self.ids.index(vid), self.sessions[vid]
            offset = s.local_origin_in_mission_ned()
            if s.home is not None and offset is not None:
                targets[r, :2] = (offset + np.asarray(s.home.pos_ned_m))[:2]
        flown = np.array([vid in movable for vid in self.ids])
        rows = [self.ids.index(v) for v in movers]
        gap_m = float(np.linalg.norm(obs.pos_ned_m[rows, :2] - targets[rows, :2], axis=1).max())
        shaped = plans.transit_shaper(self.mission, flown, hold_s=self.setpoint_hold_s)
        try:
            self._fly_transit(plans.apart(self.mission, targets, rows, gap_m, shaped), Phase.SPREAD)
        except LinkTimeout as exc:  # land anyway: never leave the vehicles in the air
            self.events.write("landing_spread_incomplete", self._t(self.clock()), error=str(exc))
        finally:
            self._transit = None
            self.stream.clear()

    def _silent(self, s: VehicleSession) -> bool:
        """No position from the vehicle for longer than ``flight.link_timeout_s``."""
        return self.clock() - heard_s(s) > self.flight.link_timeout_s

    def _catch_up_on_telemetry(self) -> None:
        """Read the links, for up to ``flight.link_timeout_s``, until every armed vehicle has
        been heard within it: after a busy moment (on real firmware, right at the
        formation's end) every last report we read is old while fresh ones wait in the
        links, and judged on those the vehicles would be left in the air as unreachable."""
        armed = [s for v, s in self.sessions.items() if s.armed and v not in self.observed_only]
        if not any(self._silent(s) for s in armed):
            return
        with suppress(LinkTimeout):
            self.pump_until(
                lambda: not any(self._silent(s) for s in armed),
                self.flight.link_timeout_s,
                "telemetry before landing",
            )

    def finish(self, action: str | None = None) -> None:
        """Stop streaming; land / RTL / hold every airborne vehicle; wait for the ground.

        Before landing, vehicles over one another first fly apart
        (:meth:`_spread_before_landing`)."""
        action = action or self.flight.end_action
        self.phase = Phase.end(action)
        self.stream.clear()
        self._transit = None
        self._catch_up_on_telemetry()
        if action == "land" and not self.fail_silent:
            self._spread_before_landing()
            self.phase = Phase.end(action)
        landing = {}
        self.unreachable_at_end = []
        for vid, s in self.sessions.items():
            if not s.armed or vid in self.observed_only:
                continue
            if self._silent(s):
                # unreachable: its ladder told it to hold/land if it had the time; its own
                # failsafe acts (GUID_TIMEOUT, COM_OF_LOSS_T, then the GCS failsafe)
                self.unreachable_at_end.append(vid)
                self.events.write(
                    "end_unreachable", self._t(self.clock()), vehicle=vid, failsafe=self.rung[vid].value
                )
                continue
            landing[vid] = VehiclePlan(s, plans.landing_steps(self.adapters[vid], action, self.flight))
        try:
            self.run_plans(landing, Phase.end(action), keep_going=True)
        finally:
            for vid, s in self.sessions.items():
                rep = self.reports[vid]
                rep.final_armed = s.armed
                rep.final_mode = self.adapters[vid].mode_name(s.custom_mode or 0)
                rep.final_landed = (not s.armed) or s.landed_state == MAV_LANDED_STATE_ON_GROUND
