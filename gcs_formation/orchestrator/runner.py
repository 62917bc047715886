"""Flies a mission on MAVLink vehicles: discovery, preflight, entry, formation, landing.

One synchronous loop (``selectors``), not asyncio: the hot path (receive, tick, send) must
serve thousands of vehicle-messages per second on one core with no per-message task
switch, and a single loop with a manual clock makes the whole flight deterministic in
tests. Every step of every vehicle is a small state machine advanced by that loop, so
fleet-wide phases (set mode, arm, take off) run for all vehicles at once, each command
acknowledged, retried with backoff and verified from telemetry.

This module is the scheduler: the loop (:meth:`FlightRunner._cycle`), the phases in order
(:meth:`FlightRunner.fly`), and the wiring of its parts: who is who on the links
(:mod:`~gcs_formation.orchestrator.roster`), the fleet estimate
(:mod:`~gcs_formation.orchestrator.fleet`), the failsafes
(:mod:`~gcs_formation.orchestrator.failsafes` on :mod:`~gcs_formation.orchestrator.ladder`),
and the phases (:mod:`~gcs_formation.orchestrator.phases`, mixed in) that run the
choreography of :mod:`~gcs_formation.orchestrator.plans`.

Time: ``clock()`` returns *simulated* seconds (wall seconds times the speed-up for the
embedded simulator, plain wall seconds for real vehicles). Every rate and timeout below is
in those seconds, exactly as real SITL scales them.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gcs_formation.errors import LinkTimeout, VehicleCommandError
from gcs_formation.geodesy import GeoPoint
from gcs_formation.logs import EventLog
from gcs_formation.mavlink.fleet_io import send_velocity_setpoints
from gcs_formation.mavlink.messages import Setpoint
from gcs_formation.mavlink.router import FleetRouter
from gcs_formation.mavlink.vehicle import VehicleSession
from gcs_formation.mission.schema import Mission
from gcs_formation.models import velocity_lag_s
from gcs_formation.models.limits import RowLimits
from gcs_formation.models.reference import PositionReference
from gcs_formation.orchestrator.core import FleetObservation, FleetSetpoints, FormationController
from gcs_formation.orchestrator.failsafes import FailsafeAbort, FailsafeResponse
from gcs_formation.orchestrator.fleet import FleetEstimate
from gcs_formation.orchestrator.ladder import Rung
from gcs_formation.orchestrator.phases import FlightPhases
from gcs_formation.orchestrator.phasing import PhaseRun
from gcs_formation.orchestrator.plans import Phase, Transit, TransitCommand
from gcs_formation.orchestrator.roster import Roster
from gcs_formation.orchestrator.steps import VehiclePlan
from gcs_formation.orchestrator.timebase import FollowingClock

__all__ = ["FailsafeAbort", "FlightResult", "FlightRunner", "VehicleReport", "wall_clock"]

#: the loop's own periods [s]: our HEARTBEAT (MAVLink's 1 Hz), the failsafe watchdog (a
#: tenth of the default 1 s link timeout, so a rung is entered within 0.1 s of its time),
#: feeding the timebase the vehicles' clocks, and the live view [s, wall]
HEARTBEAT_PERIOD_S = 1.0
WATCHDOG_PERIOD_S = 0.1
TIMEBASE_PERIOD_S = 1.0
VIEW_PERIOD_WALL_S = 0.5
#: (why a module name: looking up an Enum member costs 0.2 us, on the loop's hot path)
_FORMATION = Phase.FORMATION
#: longest idle between two checks of a phase's condition, and of the vehicles' plans [s]
PUMP_SLICE_S = 0.05
PLAN_SLICE_S = 0.02


@dataclass
class VehicleReport:
    """Per-vehicle outcome, for the summary and metrics.json."""

    vehicle_id: int
    autopilot: str = "?"
    phase: str = Phase.UNDISCOVERED.value
    error: str | None = None
    final_mode: str | None = None
    final_armed: bool | None = None
    final_landed: bool | None = None
    failsafe: str = Rung.OK.value  # ladder rung reached: ok, predict, hold, land, rtl


@dataclass
class FlightResult:
    ok: bool
    controller: FormationController | None
    reports: dict[int, VehicleReport]
    counters: dict[str, Any] = field(default_factory=dict)
    error: str | None = None


class FlightRunner(FlightPhases):
    """Flies ``mission`` over ``router``.

    Args:
        mission: the validated mission.
        router: links and sessions; ``link_of[vehicle_id]`` is the vehicle's link index.
        clock: simulated seconds (see the module docstring).
        idle: called with a deadline [s, clock time] when the loop has nothing to do; waits
            on the sockets (or, in tests, advances a manual clock and an in-process stub).
        events: the event log.
        on_tick: called about twice a second (wall) with the runner, for a live view.
        speedup: the simulator's time scale (widens the stall margin, see below).
        timebase: our clock, when it follows the vehicles' own.
    """

    def __init__(
        self,
        mission: Mission,
        router: FleetRouter,
        link_of: dict[int, int],
        *,
        clock: Callable[[], float],
        idle: Callable[[float], None],
        events: EventLog,
        on_tick: Callable[[FlightRunner], None] | None = None,
        speedup: float = 1.0,
        timebase: FollowingClock | None = None,
    ) -> None:
        self.mission = mission
        #: our clock, when it follows the vehicles' own (fed here once a second)
        self.timebase = timebase
        self._next_timebase_s = 0.0
        # why the floor: at speed-up K an OS scheduling hiccup of 0.1 s wall (busy machine)
        # is a K times longer simulated stall; never call less than 0.25 s wall a stall.
        self.stall_margin_s = max(mission.failsafe.stall_margin_s, 0.25 * speedup)
        self.flight = mission.flight
        self.router = router
        self.link_of = link_of
        self.clock = clock
        self.idle = idle
        self.events = events
        self.on_tick = on_tick
        self.ids = mission.vehicle_ids
        self.reports = {vid: VehicleReport(vid) for vid in self.ids}
        self.roster = Roster(mission, router, link_of, events=events, reports=self.reports, t_of=self._t)
        #: by vehicle id, as discovered (the roster's)
        self.sessions = self.roster.sessions
        self.adapters = self.roster.adapters
        #: (link index, MAVLink system id) -> mission vehicle id
        self.vehicle_of = self.roster.vehicle_of
        #: setpoints streamed outside the formation (hover, transits), by vehicle id
        self.stream: dict[int, Setpoint] = {}
        self.stream_period_s = 1.0 / mission.timing.stream_rate_hz
        # what the separation shield certifies: a setpoint is held for a stream period, plus
        # a telemetry period of slack for a tick that comes late or a state seen late (the
        # state's own age is charged separately, SetpointShaper.shape's age_s)
        self.setpoint_hold_s = self.stream_period_s + 1.0 / self.flight.telemetry_rate_hz
        self.next_stream_s = 0.0
        self.next_heartbeat_s = 0.0
        self.phase = Phase.DISCOVERY
        self.controller: FormationController | None = None
        #: the formation's position targets (``flight.tracking``), built with the controller
        self.reference: PositionReference | None = None
        #: the limits the sent velocities are kept in, when offsets are compensated (built
        #: with the controller; None: sent as commanded)
        self.sent_limits: RowLimits | None = None
        self.frame_height_m = self.flight.frame_height_m
        self.late_stream_ticks = 0
        self.fail_silent = False
        #: vehicles we observe but never command (an external leader)
        leader = mission.leader.vehicle_id
        self.observed_only: set[int] = {leader} if mission.leader.external and leader is not None else set()
        self._last_view = 0.0
        n = len(self.ids)
        lag_tau_s = np.array([velocity_lag_s(v) for v in mission.vehicles], dtype=float).reshape(n, 3)
        observed = np.array([vid in self.observed_only for vid in self.ids])
        self.fleet = FleetEstimate(
            lag_tau_s,
            self.flight.link_timeout_s,
            self.frame_height_m,
            observed,
            headings=mission.turns_with_leader_heading,
        )
        self.failsafes = FailsafeResponse(
            mission,
            events=events,
            fleet=self.fleet,
            look=self._look,
            sessions=self.sessions,
            adapters=self.adapters,
            reports=self.reports,
            observed_only=self.observed_only,
            t_of=self._t,
        )
        self._next_watchdog_s = 0.0
        self._cycles = 0  # loop cycles run, and the one whose fleet observation was made
        self._looked_in = -1
        #: the stream command of the transit being flown (entry, run-up, spread)
        self._transit: TransitCommand | None = None
        self._frozen_depth = 0  # open :meth:`_frozen_heap` blocks
        self._heap_frozen = False
        self.unreachable_at_end: list[int] = []  # armed, silent and not landed by finish()

    # ------------------------------------------------------------------ the parts, for callers

    @property
    def origin(self) -> GeoPoint | None:
        """The mission frame's geodetic origin (set before :meth:`fly` to impose one)."""
        return self.roster.origin

    @origin.setter
    def origin(self, origin: GeoPoint | None) -> None:
        self.roster.origin = origin

    @property
    def out_of_formation(self) -> set[int]:
        """Vehicles a failsafe took out of the formation."""
        return self.failsafes.out_of_formation

    @property
    def leader_id(self) -> int | None:
        """The fleet leader now (another vehicle after a promotion; None: a virtual leader)."""
        return self.failsafes.leader_id

    @property
    def rung(self) -> dict[int, Rung]:
        """Each vehicle's failsafe rung."""
        return self.failsafes.ladder.rung

    def observe(self, now_s: float) -> FleetObservation:
        """The fleet as the loop last observed it (mission frame, rows in mission order; see
        :class:`~gcs_formation.orchestrator.fleet.FleetEstimate`). A read: it advances
        nothing, whatever ``now_s`` (kept for the live view's call)."""
        return self.fleet.observation

    # ------------------------------------------------------------------ loop

    def _cycle(self, until_s: float) -> None:
        """One loop iteration: receive, housekeeping, the watchdog and the stream tick (on
        one observation of the fleet, :meth:`_look`), then idle until a deadline."""
        self._cycles += 1  # a new cycle: the fleet is not looked at yet
        now = self.clock()
        for session, rec in self.router.poll(now, clock=self.clock):
            self.roster.on_record(session, rec, now)
        now = max(now, self.clock())  # what was just received is not from our future
        if self.timebase is not None and now >= self._next_timebase_s:
            self._next_timebase_s = now + TIMEBASE_PERIOD_S
            self._follow_vehicle_time(now)
        if now >= self.next_heartbeat_s:
            for s in self.sessions.values():
                s.send_heartbeat()
            self.next_heartbeat_s = now + HEARTBEAT_PERIOD_S
        if self.phase == _FORMATION and now >= self._next_watchdog_s:
            self._next_watchdog_s = now + WATCHDOG_PERIOD_S
            self.failsafes.watch(now, self.roster.row_sessions())
        if now >= self.next_stream_s:
            late_s = now - self.next_stream_s
            if late_s > 2 * self.stream_period_s and self.next_stream_s > 0:
                self.late_stream_ticks += 1
            if self.phase == _FORMATION and late_s > self.stall_margin_s:
                self._go_silent(now, late_s)
            self._stream_tick(now)
            self.next_stream_s = max(self.next_stream_s + self.stream_period_s, now)
        if self.on_tick is not None and time.monotonic() - self._last_view > VIEW_PERIOD_WALL_S:
            self._last_view = time.monotonic()
            self.on_tick(self)
        self.events.maybe_flush()
        deadline = min(until_s, self.next_stream_s, self.next_heartbeat_s)
        if deadline > self.clock():
            self.idle(deadline)

    def _observe(self, now_s: float) -> FleetObservation:
        """Advance the fleet estimate to ``now_s`` on what was last received."""
        return self.fleet.update(now_s, self.roster.row_sessions())

    def _look(self, now_s: float) -> FleetObservation:
        """This loop cycle's observation of the fleet, at ``now_s``: made by its first user
        (the watchdog or the stream tick), read by the others. Before it, a rung entered
        this cycle already counts (a vehicle told to hold is dead-reckoned braking)."""
        if self._looked_in != self._cycles:
            self._looked_in = self._cycles
            return self._observe(now_s)
        return self.fleet.observation

    def _follow_vehicle_time(self, now_s: float) -> None:
        """Feed the timebase each vehicle's newest position stamp; log a rate change."""
        assert self.timebase is not None
        stamps = [
            (vid, s._local_fields[0] * 1e-3, s.local_at_s)
            for vid, s in self.sessions.items()
            if s._local_fields is not None
        ]
        rate = self.timebase.observe(stamps)
        if rate is not None:
            self.events.write(
                "clock_rate", self._t(now_s), rate=round(rate, 5), adjustments=self.timebase.adjustments
            )

    def _stream_tick(self, now_s: float) -> None:
        """Called at the stream rate: the formation tick, or the transit/hover setpoints."""
        if self.controller is not None and self.controller.t0_s is not None and self.phase == _FORMATION:
            # hot path: fleet arrays in, one templated frame per vehicle out, no per-vehicle objects
            out = self.controller.tick_arrays(now_s, self._look(now_s))
            if out is not None:
                self.fleet.record_command(out.rows, out.vel_ned_m_s)
                row_sessions = self._streamed_sessions()
                sessions = [row_sessions[r] for r in out.rows.tolist()]
                pos = self._position_targets(now_s, out)
                vel = self._sent_velocities(out)
                accel = out.accel_ff_ned_m_s2
                send_velocity_setpoints(sessions, vel, accel, out.yaw_rad, int(now_s * 1000), pos)
            if self.controller.phases is not None and self.controller.phases.events:
                self._write_phase_events(self.controller.phases)
            return
        if self._transit is not None:
            self.stream.update(self._transit(now_s, self._look(now_s)))
        for vid, sp in self.stream.items():
            s = self.sessions.get(vid)
            if s is not None:
                s.send_setpoint(sp, int(now_s * 1000))

    def _sent_velocities(self, out: FleetSetpoints) -> np.ndarray:
        """The velocities (m, 3) [m/s] sent for ``out``'s: in each vehicle's reported terms
        when ``flight.tracking.velocity_offset`` compensates (:meth:`VelocityScale.to_reported`:
        the vehicle then moves as commanded), and inside the velocity limits again; else as
        commanded. What the law commanded is what is recorded."""
        if self.sent_limits is None:
            return out.vel_ned_m_s
        vel = self.fleet.velocity_scale.to_reported(out.rows, out.vel_ned_m_s)
        return self.sent_limits.of(out.rows).project(vel)

    def _position_targets(self, now_s: float, out: FleetSetpoints) -> np.ndarray | None:
        """The position targets (m, 3) sent with ``out``'s velocities, in the frame of the
        vehicles' own reports (the mission frame before ``frame_height_m`` lifts it; the
        send shifts each into its vehicle's LOCAL_POSITION_NED frame) [m]; None when
        ``flight.tracking`` sends velocities only. (The commanded velocities' own rate of
        change is not fed forward with them: on ArduCopter SITL it changed the diamond by
        0.6 mm, and smoothed enough to be quiet it lags Z-T1's fast transients.)"""
        if self.reference is None:
            return None
        rows = out.rows
        ref = self.reference.advance(now_s, rows, self.fleet.observation.pos_ned_m[rows], out.vel_ned_m_s)
        ref[:, 2] -= self.frame_height_m
        if out.shielded is not None and out.shielded.any():
            # the shield certified these velocities flown alone: no position loop on top,
            # and the target starts again from the vehicle once the shield lets go
            ref[out.shielded] = np.nan
            for r in rows[out.shielded].tolist():
                self.reference.forget(r)
        return ref

    def _write_phase_events(self, phases: PhaseRun) -> None:
        """The mission phases' events since the last tick (mission times), flushed: each
        changes what the fleet flies."""
        for ev in phases.events:
            self.events.write(ev.name, round(ev.t_s, 6), **ev.fields)
        phases.events.clear()
        self.events.flush()

    def pump_until(self, done: Callable[[], bool], timeout_s: float, what: str) -> None:
        """Run the loop until ``done()``; :class:`LinkTimeout` after ``timeout_s`` [s]."""
        deadline = self.clock() + timeout_s
        while not done():
            if self.clock() >= deadline:  # >=: a manual clock stops exactly on it
                raise LinkTimeout(f"{what}: not done after {timeout_s:g} s")
            self._cycle(min(deadline, self.clock() + PUMP_SLICE_S))

    def _fly_transit(self, transit: Transit, phase: Phase) -> None:
        """Stream ``transit`` until it is done (judged on the fleet as of each check)."""
        self.phase = phase
        self._transit = transit.command

        def done() -> bool:
            now_s = self.clock()
            return transit.done(now_s, self._observe(now_s))

        self.pump_until(done, transit.timeout_s, transit.what)

    def run_plans(self, plans: dict[int, VehiclePlan], phase: str, *, keep_going: bool = False) -> None:
        """Advance every vehicle's plan until all are done; any failure raises (with
        ``keep_going``, after the other vehicles' plans have finished: landing one vehicle
        must not wait on another)."""
        self.phase = Phase(phase)
        for vid in plans:
            self.reports[vid].phase = str(phase)
        failed: VehicleCommandError | None = None
        plans = dict(plans)
        while not all(p.done for p in plans.values()):
            now = self.clock()
            for vid, plan in list(plans.items()):
                try:
                    finished = plan.advance(now)
                except VehicleCommandError as exc:
                    self.reports[vid].error = str(exc)
                    self.events.write(
                        "vehicle_failed",
                        self._t(now),
                        vehicle=vid,
                        phase=phase,
                        error=str(exc),
                        status_text=exc.status_text,
                    )
                    self.events.flush()
                    if not keep_going:
                        raise
                    failed = failed or exc
                    del plans[vid]
                    continue
                if finished is not None:
                    self.events.write(
                        "step_done", self._t(now), vehicle=vid, step=finished.describe, sends=finished.sends
                    )
            self._cycle(now + PLAN_SLICE_S)
        if failed is not None:
            raise failed

    def _t(self, now_s: float) -> float:
        """The event time of clock time ``now_s``: mission time once the formation started."""
        if self.controller is not None and self.controller.t0_s is not None:
            return now_s - self.controller.t0_s
        return now_s

    def _streamed_sessions(self) -> list[VehicleSession | None]:
        """The sessions in mission row order without the vehicles the failsafe took out of the formation."""
        rows = self.roster.row_sessions()
        out = self.out_of_formation
        if not out:
            return rows
        return [None if vid in out else s for vid, s in zip(self.ids, rows, strict=True)]

    def _go_silent(self, now_s: float, late_s: float) -> None:
        """Our loop stalled: never send a setpoint again (the autopilots' own timeouts act)."""
        self.fail_silent = True
        self.events.write(
            "fail_silent", self._t(now_s), late_s=round(late_s, 3), margin_s=self.stall_margin_s
        )
        self.events.flush()
        raise FailsafeAbort(
            f"control loop stalled {late_s:.2f} s (margin {self.stall_margin_s:g} s): stopped streaming",
            "land",
        )

    def fly(self) -> FlightResult:
        """The whole flight. Never raises for a vehicle problem: the result says what failed."""
        error: str | None = None
        ok = False
        end_action: str | None = None
        try:
            self.discover()
            self.prepare()
            self.launch()
            with self._frozen_heap():  # from the law's build to the formation's end
                self.enter()
                self.formation()
            ok = True
        except (VehicleCommandError, LinkTimeout) as exc:
            error = str(exc)
            self.events.write("abort", self._t(self.clock()), phase=self.phase.value, error=error)
        except FailsafeAbort as exc:
            error = str(exc)
            self.events.write("failsafe_abort", self._t(self.clock()), error=error, action=exc.action)
            self.events.flush()
            end_action = exc.action
        except KeyboardInterrupt as exc:  # Ctrl-C, or a signal (orchestrator/signals.py)
            name = getattr(exc, "signal_name", "SIGINT")
            by = "the operator (Ctrl-C)" if name == "SIGINT" else name
            error = f"interrupted by {by}: holding, then landing"
            self.events.write("interrupt", self._t(self.clock()), phase=self.phase.value, signal=name)
            try:
                self.finish("hold")
            except (VehicleCommandError, LinkTimeout) as exc:
                self.events.write("end_failed", self._t(self.clock()), error=str(exc))
        try:
            self.finish(None if ok else end_action or "land")
        except (VehicleCommandError, LinkTimeout) as exc:
            ok = False
            error = error or str(exc)
            self.events.write("end_failed", self._t(self.clock()), error=str(exc))
        lost = self.failsafes.ladder.lost()
        left = [v for v in self.unreachable_at_end if v not in lost]
        if ok and left:
            ok = False
            error = (
                f"vehicle {', '.join(map(str, left))} unreachable at the end: not landed, "
                "left to its own failsafe"
            )
        if ok and lost:  # the formation flew on, but a lost vehicle is never a clean mission
            ok = False
            error = (
                f"vehicle {', '.join(map(str, lost))} lost during the formation (failsafe: "
                + ", ".join(self.rung[v].value for v in lost)
                + ")"
            )
        self.events.flush()
        return FlightResult(ok, self.controller, self.reports, self._counters(), error)

    def _counters(self) -> dict[str, Any]:
        """The flight's counters, for metrics.json."""
        return {
            "late_stream_ticks": self.late_stream_ticks,
            "invalid_datagrams": self.router.invalid_datagrams(),
            "unexpected_systems": {
                f"link{k[0]}:sys{k[1]}": c for k, c in self.router.unexpected_systems.items()
            },
            "foreign_address_frames": {
                f"link{k[0]}:sys{k[1]}": c for k, c in self.router.foreign_address_frames.items()
            },
            "setpoints_sent": {str(v): s.setpoints_sent for v, s in self.sessions.items()},
            "skipped_law_samples": self.controller.skipped_law_samples if self.controller else None,
            # the formation's shield: vehicle-samples it changed, samples it could not certify
            # even by braking (the certificate is on reported states: see safety/shield.py)
            "separation_shield": None
            if self.controller is None or self.controller.shaper.separation is None
            else {
                "min_separation_m": self.controller.shaper.separation.min_separation_m,
                "corrections": self.controller.shaper.separation_corrections,
                "uncertified_samples": self.controller.shaper.separation_uncertified,
            },
            "failsafe_rungs": {str(v): r.value for v, r in self.rung.items() if r != Rung.OK},
            # each return of an observed vehicle's data: its prediction's miss and uncertainty
            "predictions_checked": [
                {
                    "vehicle": self.ids[r.row],
                    "t_s": round(self._t(r.at_s), 3),
                    "silent_s": round(r.silent_s, 3),
                    "miss_m": round(r.miss_m, 3),
                    "uncertainty_m": round(r.uncertainty_m, 3),
                }
                for r in self.fleet.prediction.returns
            ],
            "fail_silent": self.fail_silent,
            # our clock's rate at the end [simulated s per wall s], when it followed the
            # vehicles', and the time each vehicle's clock lost against ours in steps [s]
            # (BootClock.lost_s: a simulator starved by its host)
            "vehicle_clock": None
            if self.timebase is None
            else {
                "rate": round(self.timebase.rate, 5),
                "adjustments": self.timebase.adjustments,
                "time_lost_s": {str(v): round(s.boot_clock.lost_s, 3) for v, s in self.sessions.items()},
            },
        }


def wall_clock(speedup: float) -> Callable[[], float]:
    """Simulated seconds since now: wall time scaled by ``speedup``."""
    start = time.monotonic()
    return lambda: (time.monotonic() - start) * speedup
