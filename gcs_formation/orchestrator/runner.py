"""Flies a mission on MAVLink vehicles: discovery, preflight, entry, formation, landing.

One synchronous loop (``selectors``), not asyncio: the hot path (receive, tick, send) must
serve thousands of vehicle-messages per second on one core with no per-message task
switch, and a single loop with a manual clock makes the whole flight deterministic in
tests. Every step of every vehicle is a small state machine advanced by that loop, so
fleet-wide phases (set mode, arm, take off) run for all vehicles at once, each command
acknowledged, retried with backoff and verified from telemetry.

Time: ``clock()`` returns *simulated* seconds (wall seconds times the speed-up for the
embedded simulator, plain wall seconds for real vehicles). Every rate and timeout below is
in those seconds, exactly as real SITL scales them.
"""

from __future__ import annotations

import gc
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TypeAlias, cast

import numpy as np

from gcs_formation.autopilots import AutopilotAdapter, adapter_for_vehicle
from gcs_formation.autopilots.base import request_message
from gcs_formation.autopilots.mavlink_ids import (
    MAV_COMP_ID_AUTOPILOT1,
    MAV_LANDED_STATE_ON_GROUND,
    MAV_RESULT_NAMES,
    MSG_HOME_POSITION,
)
from gcs_formation.errors import LinkTimeout, VehicleCommandError
from gcs_formation.geodesy import GeoPoint
from gcs_formation.laws.graph import graph_adjacency, unreachable_from_pinned
from gcs_formation.laws.succession import formation_summary, succession_order
from gcs_formation.logs import EventLog
from gcs_formation.mavlink.messages import CommandAck, Heartbeat, Setpoint, StatusText
from gcs_formation.mavlink.router import FleetRouter
from gcs_formation.mavlink.vehicle import VehicleSession, mission_states, send_velocity_setpoints
from gcs_formation.mission.schema import BacksteppingFormation, Mission, PigeonFormation, VelocityLimitsConfig
from gcs_formation.models import velocity_lag_s
from gcs_formation.orchestrator.core import FleetObservation, FormationController
from gcs_formation.orchestrator.steps import (
    ActionStep,
    CommandStep,
    DelayStep,
    ParamStep,
    Step,
    StreamsStep,
    VehiclePlan,
    WaitStep,
)
from gcs_formation.orchestrator.timebase import FollowingClock
from gcs_formation.safety import SetpointShaper, fence_from_config

# A step's check of one vehicle (what the lambdas below bind their loop variables into)
_Check: TypeAlias = Callable[[VehicleSession], bool]


# --------------------------------------------------------------------------- runner


@dataclass
class VehicleReport:
    """Per-vehicle outcome, for the summary and metrics.json."""

    vehicle_id: int
    autopilot: str = "?"
    phase: str = "undiscovered"
    error: str | None = None
    final_mode: str | None = None
    final_armed: bool | None = None
    final_landed: bool | None = None
    failsafe: str = "ok"  # ladder rung reached: ok, predict, hold, land, rtl


class FailsafeAbort(Exception):
    """A failsafe policy ends the formation: ``action`` ('hold' or 'land') for every vehicle."""

    def __init__(self, reason: str, action: str) -> None:
        super().__init__(reason)
        self.action = action


@dataclass
class FlightResult:
    ok: bool
    controller: FormationController | None
    reports: dict[int, VehicleReport]
    counters: dict[str, Any] = field(default_factory=dict)
    error: str | None = None


class FlightRunner:
    """Flies ``mission`` over ``router``.

    Args:
        mission: the validated mission.
        router: links and sessions; ``link_of[vehicle_id]`` is the vehicle's link index.
        clock: simulated seconds (see the module docstring).
        idle: called with a deadline [s, clock time] when the loop has nothing to do; waits
            on the sockets (or, in tests, advances a manual clock and an in-process stub).
        events: the event log.
        on_tick: called about twice a second (wall) with the runner, for a live view.
        send_hook: called with every datagram we send (the tlog).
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
        self.sessions: dict[int, VehicleSession] = {}
        self.adapters: dict[int, AutopilotAdapter] = {}
        self.stream: dict[int, Setpoint] = {}
        self.stream_period_s = 1.0 / mission.timing.stream_rate_hz
        # what the separation shield must certify: a setpoint is held for a stream period,
        # and acts on a state it saw up to a telemetry period late (extrapolated)
        self.setpoint_hold_s = self.stream_period_s + 1.0 / self.flight.telemetry_rate_hz
        self.next_stream_s = 0.0
        self.next_heartbeat_s = 0.0
        self.phase = "discovery"
        self.controller: FormationController | None = None
        self.origin: GeoPoint | None = None
        self.frame_height_m = self.flight.frame_height_m
        self.late_stream_ticks = 0
        #: vehicles we observe but never command (an external leader)
        self.observed_only = {mission.leader.vehicle_id} if mission.leader.external else set()
        self._last_view = 0.0
        #: (link index, MAVLink system id) -> mission vehicle id: vehicles on different links
        #: may share a system id, so nothing is keyed by the system id alone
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
        # failsafe state (see _watchdog)
        self.rung: dict[int, str] = {vid: "ok" for vid in self.ids}
        self.out_of_formation: set[int] = set()
        self._rung_command_at: dict[int, float] = {}
        self._next_watchdog_s = 0.0
        self.fail_silent = False
        self._heartbeat_stale: set[int] = set()
        self._fence = fence_from_config(mission.safety.geofence)
        self._breached: set[int] = set()
        self._row_sessions_cache: list[VehicleSession | None] | None = None
        # dead reckoning of stale vehicles (see _dead_reckon): what we last commanded each
        # row in formation (NaN: nothing) and the displacement integrated since it went stale
        n = len(self.ids)
        self._last_command = np.full((n, 3), np.nan)
        self._dr_extra = np.zeros((n, 3))
        self._dr_vel = np.zeros((n, 3))
        self._dr_tau_s = np.array([velocity_lag_s(v) for v in mission.vehicles], dtype=float).reshape(n, 3)
        self._dr_at_s = 0.0
        #: setpoints of the entry phases (fly to the entry points, run-up), by vehicle id
        self._entry_command: Callable[[float], dict[int, Setpoint]] | None = None
        self._row_sessions_count = -1

    # ------------------------------------------------------------------ loop

    def _cycle(self, until_s: float) -> None:
        """One loop iteration: receive, housekeeping, stream, then idle until a deadline."""
        now = self.clock()
        for session, rec in self.router.poll(now, clock=self.clock):
            self._on_record(session, rec, now)
        now = max(now, self.clock())  # what was just received is not from our future
        if self.timebase is not None and now >= self._next_timebase_s:
            self._next_timebase_s = now + 1.0
            self._follow_vehicle_time(now)
        if now >= self.next_heartbeat_s:
            for s in self.sessions.values():
                s.send_heartbeat()
            self.next_heartbeat_s = now + 1.0
        if self.phase == "formation" and now >= self._next_watchdog_s:
            self._next_watchdog_s = now + 0.1
            self._watchdog(now)
        if now >= self.next_stream_s:
            late_s = now - self.next_stream_s
            if late_s > 2 * self.stream_period_s and self.next_stream_s > 0:
                self.late_stream_ticks += 1
            if self.phase == "formation" and late_s > self.stall_margin_s:
                self._go_silent(now, late_s)
            self._stream_tick(now)
            self.next_stream_s = max(self.next_stream_s + self.stream_period_s, now)
        if self.on_tick is not None and time.monotonic() - self._last_view > 0.5:
            self._last_view = time.monotonic()
            self.on_tick(self)
        self.events.maybe_flush()
        deadline = min(until_s, self.next_stream_s, self.next_heartbeat_s)
        if deadline > self.clock():
            self.idle(deadline)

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
        """Called at the stream rate: the formation tick, or the entry/hold setpoints."""
        if self.controller is not None and self.controller.t0_s is not None and self.phase == "formation":
            # hot path: fleet arrays in, one templated frame per vehicle out, no per-vehicle objects
            out = self.controller.tick_arrays(now_s, self.observe(now_s))
            if out is not None:
                self._last_command[out.rows] = out.vel_ned_m_s
                row_sessions = self._streamed_sessions()
                send_velocity_setpoints(
                    [row_sessions[r] for r in out.rows.tolist()],
                    out.vel_ned_m_s,
                    out.accel_ff_ned_m_s2,
                    out.yaw_rad,
                    int(now_s * 1000),
                )
            return
        if self._entry_command is not None:
            for vid, sp in self._entry_command(now_s).items():
                self.stream[vid] = sp
        for vid, sp in self.stream.items():
            s = self.sessions.get(vid)
            if s is not None:
                s.send_setpoint(sp, int(now_s * 1000))

    def pump_until(self, done: Callable[[], bool], timeout_s: float, what: str) -> None:
        deadline = self.clock() + timeout_s
        while not done():
            if self.clock() > deadline:
                raise LinkTimeout(f"{what}: not done after {timeout_s:g} s")
            self._cycle(min(deadline, self.clock() + 0.05))

    def run_plans(self, plans: dict[int, VehiclePlan], phase: str, *, keep_going: bool = False) -> None:
        """Advance every vehicle's plan until all are done; any failure raises (with
        ``keep_going``, after the other vehicles' plans have finished: landing one vehicle
        must not wait on another)."""
        self.phase = phase
        for vid in plans:
            self.reports[vid].phase = phase
        failed: VehicleCommandError | None = None
        plans = dict(plans)
        while not all(p.done for p in plans.values()):
            now = self.clock()
            for vid, plan in list(plans.items()):
                try:
                    finished = plan.advance(now)
                except VehicleCommandError as exc:
                    if keep_going:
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
                        failed = failed or exc
                        del plans[vid]
                        continue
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
                    raise
                if finished is not None:
                    self.events.write(
                        "step_done", self._t(now), vehicle=vid, step=finished.describe, sends=finished.sends
                    )
            self._cycle(now + 0.02)
        if failed is not None:
            raise failed

    def _t(self, now_s: float) -> float:
        if self.controller is not None and self.controller.t0_s is not None:
            return now_s - self.controller.t0_s
        return now_s

    # ------------------------------------------------------------------ records

    def _on_record(self, s: VehicleSession, rec: Any, now_s: float) -> None:
        link_index = self._link_index.get(id(s.link))
        if link_index is None:  # a link added after we started
            self._link_index = {id(link): i for i, link in enumerate(self.router.links)}
            link_index = self._link_index[id(s.link)]
        vid = self.vehicle_of.get((link_index, s.system_id))
        if vid is None:
            return
        if (
            vid not in self.sessions
            and isinstance(rec, Heartbeat)
            and rec.component_id == MAV_COMP_ID_AUTOPILOT1
        ):
            s.vehicle_id = vid
            self.sessions[vid] = s
            adapter = adapter_for_vehicle(rec.autopilot, self.flight.autopilot)
            self.adapters[vid] = adapter
            self.reports[vid].autopilot = adapter.name
            self.reports[vid].phase = "discovered"
            self.events.write(
                "discovered",
                self._t(now_s),
                vehicle=vid,
                autopilot=adapter.name,
                mode=adapter.mode_name(rec.custom_mode),
                armed=rec.armed,
                link=self.link_of[vid],
                system_id=s.system_id,
                addr=str(s.addr),
            )
            if self.origin is not None:
                s.set_origin(self.origin)
            return
        if isinstance(rec, Heartbeat) and vid in self.adapters and rec.component_id == MAV_COMP_ID_AUTOPILOT1:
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

    def _row_sessions(self) -> list[VehicleSession | None]:
        """Sessions in mission row order (None: not discovered); cached once all are known."""
        cached = self._row_sessions_cache
        if cached is None or len(self.sessions) != self._row_sessions_count:
            cached = [self.sessions.get(vid) for vid in self.ids]
            if all(s is not None for s in cached):
                self._row_sessions_cache, self._row_sessions_count = cached, len(self.sessions)
        return cached

    def _streamed_sessions(self) -> list[VehicleSession | None]:
        """:meth:`_row_sessions` without the vehicles the failsafe took out of the formation."""
        rows = self._row_sessions()
        if not self.out_of_formation:
            return rows
        return [None if vid in self.out_of_formation else s for vid, s in zip(self.ids, rows, strict=True)]

    # ------------------------------------------------------------------ failsafes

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

    def _heard_s(self, s: VehicleSession) -> float:
        """When the vehicle's newest position was taken [s]: the ladder's clock. (A fresh
        position proves the vehicle alive; 1 Hz HEARTBEATs are too sparse to drive the
        ladder: at 30 % loss five in a row go missing 0.24 % of seconds.)"""
        return max(s.local_sampled_s, s.global_sampled_s)

    def _silence_s(self, s: VehicleSession, now_s: float) -> float:
        """How long the vehicle has been quiet [s] (see :meth:`_heard_s`)."""
        return now_s - self._heard_s(s)

    def _heartbeat_watch(self, now_s: float) -> None:
        """HEARTBEAT watchdog: a vehicle whose positions arrive but whose HEARTBEAT is older
        than ``failsafe.heartbeat_timeout_s`` is reported (its autopilot state is unknown),
        once per loss; position silence itself is the ladder's business."""
        timeout_s = self.mission.failsafe.heartbeat_timeout_s
        for vid, s in self.sessions.items():
            stale = now_s - s.heartbeat_at_s > timeout_s
            if stale != (vid in self._heartbeat_stale):
                (self._heartbeat_stale.add if stale else self._heartbeat_stale.discard)(vid)
                self.events.write(
                    "heartbeat_lost" if stale else "heartbeat_restored",
                    self._t(now_s),
                    vehicle=vid,
                    age_s=round(now_s - s.heartbeat_at_s, 3),
                )

    def _watchdog(self, now_s: float) -> None:
        """Per-vehicle ladder: ok -> predict -> hold -> land/RTL (mission.failsafe).

        Runs on the control loop, so the fleet-wide pass is one list of times; only the
        vehicles that are quiet or already on the ladder are looked at one by one."""
        fs = self.mission.failsafe
        self._heartbeat_watch(now_s)
        self._fence_watch(now_s)
        rows = self._row_sessions()
        heard = [self._heard_s(s) for s in rows if s is not None]
        if len(heard) != len(rows):
            return  # formation runs only once every vehicle is discovered
        quiet_rows = np.flatnonzero(now_s - np.array(heard) > self.flight.link_timeout_s).tolist()
        candidates = {self.ids[r] for r in quiet_rows} | {v for v, r in self.rung.items() if r != "ok"}
        for vid in sorted(candidates, key=self.ids.index):  # mission order, for the event log
            s = self.sessions[vid]
            ladder = fs.ladder_for(vid)
            quiet = self._silence_s(s, now_s)
            rung = self.rung[vid]
            want: str
            if quiet > ladder.final_after_s:
                want = ladder.final_action
            elif quiet > ladder.hold_after_s or rung in ("hold", "land", "rtl"):
                want = "hold" if rung in ("ok", "predict", "hold") else rung  # latched from hold on
            elif quiet > self.flight.link_timeout_s:
                want = "predict"
            else:
                want = "ok"
            if want != rung:
                self._set_rung(vid, rung, want, quiet, now_s)
                if want == "hold" and rung in ("ok", "predict"):
                    if vid == self.leader_id:
                        self._on_leader_lost(now_s)
                    else:
                        self._on_follower_lost(vid, now_s)
            if want in ("hold", "land", "rtl") and vid not in self.observed_only:
                self._repeat_failsafe_command(s, want, now_s)

    def _fence_watch(self, now_s: float) -> None:
        """A vehicle found outside the geofence: reported, then ``breach_action``."""
        if self._fence is None:
            return
        obs = self.observe(now_s)
        outside = self._fence.breached(obs.pos_ned_m) & np.isfinite(obs.age_s)
        action = self.mission.safety.geofence.breach_action  # type: ignore[union-attr]
        for r in np.flatnonzero(outside).tolist():
            vid = self.ids[r]
            if vid in self._breached or vid in self.out_of_formation:
                continue
            self._breached.add(vid)
            self.events.write(
                "geofence_breach",
                self._t(now_s),
                vehicle=vid,
                action=action,
                pos_ned_m=[round(float(x), 3) for x in obs.pos_ned_m[r]],
            )
            self.events.flush()
            if action == "report" or vid in self.observed_only:
                continue
            self._set_rung(vid, self.rung[vid], action, 0.0, now_s)
            if vid == self.leader_id:
                self._on_leader_lost(now_s)
            else:
                self._on_follower_lost(vid, now_s)

    def _set_rung(self, vid: int, old: str, new: str, quiet_s: float, now_s: float) -> None:
        self.rung[vid] = new
        self.reports[vid].failsafe = new
        name = {"ok": "link_restored", "predict": "link_lost"}.get(new, f"failsafe_{new}")
        self.events.write(name, self._t(now_s), vehicle=vid, previous=old, silent_s=round(quiet_s, 3))
        if new in ("hold", "land", "rtl"):
            if vid not in self.out_of_formation and vid not in self.observed_only:
                # it brakes to a stop: predicted standing, and an obstacle to the shield
                self._last_command[self.ids.index(vid)] = 0.0
                if self.controller is not None:
                    self.controller.take_out_of_formation(vid)
            self.out_of_formation.add(vid)
            self.events.flush()  # a failsafe is never lost with a crash

    def _repeat_failsafe_command(self, s: VehicleSession, rung: str, now_s: float) -> None:
        """Send the rung's mode command once a second until the vehicle reports that mode."""
        ad = self.adapters[s.vehicle_id]
        spec = {"hold": ad.hold(), "land": ad.land(), "rtl": ad.rtl()}[rung]
        if ad.in_commanded_mode(s.custom_mode, spec) or not s.armed:
            return
        if now_s - self._rung_command_at.get(s.vehicle_id, -math.inf) >= 1.0:
            self._rung_command_at[s.vehicle_id] = now_s
            s.send_command(spec)

    @property
    def leader_id(self) -> int | None:
        """The fleet leader now (another vehicle after a promotion; None: a virtual leader)."""
        if self.controller is not None:
            return self.controller.leader_id
        return self.mission.leader.vehicle_id

    def _on_leader_lost(self, now_s: float) -> None:
        policy = self.mission.failsafe.leader_loss
        leader = self.leader_id
        assert leader is not None
        if policy == "virtual" and self.controller is not None:
            r = self.ids.index(leader)
            obs = self.observe(now_s)
            self.controller.carry_on_with_virtual_leader(obs.pos_ned_m[r], obs.vel_ned_m_s[r])
            self.events.write(
                "leader_virtual",
                self._t(now_s),
                lost=leader,
                pos_ned_m=[round(float(x), 3) for x in obs.pos_ned_m[r]],
            )
            self.events.flush()
            return
        why = ""
        if policy == "promote" and self.controller is not None:
            why = self._promote(leader, now_s)
            if not why:
                return
        self.events.write("leader_lost", self._t(now_s), vehicle=leader, policy=policy)
        self.events.flush()
        action = "hold" if policy == "promote" else policy  # a promotion that could not be made
        raise FailsafeAbort(
            f"leader {leader} lost: policy '{policy}'" + (f", {why}: holding" if why else ""), action
        )

    def _promote(self, lost: int, now_s: float) -> str:
        """Hand the lead to the first survivor of the succession (one whose link is up
        first); '' when done, else why not."""
        assert self.controller is not None
        out = self.out_of_formation | self.observed_only
        candidates = [v for v in succession_order(self.mission) if v not in out]
        candidates.sort(key=lambda v: self.rung[v] != "ok")  # stable: succession order kept
        if not candidates or len([v for v in self.ids if v not in out]) < 2:
            return "no vehicle left to lead"
        new = candidates[0]
        try:
            epoch = self.controller.reform(new, sorted(self.out_of_formation), self.observe(now_s))
        except ValueError as exc:  # never a traceback mid-flight: the policy falls back to hold
            self.events.write("reform_failed", self._t(now_s), leader=new, error=str(exc))
            return f"no formation behind vehicle {new} ({exc})"
        self.events.write(
            "leader_promoted",
            self._t(now_s),
            lost=lost,
            leader=new,
            vehicles=list(epoch.mission.vehicle_ids),
            from_t_s=round(epoch.t_start_s, 6),
            **formation_summary(epoch.mission, epoch.law),
        )
        self.events.flush()
        return ""

    def _reform_pigeon(self, lost: int, now_s: float) -> None:
        """The pigeon hierarchy re-derived among the survivors about the same leader: the
        lost vehicle's subordinates would otherwise go on tracking the last state received
        from it (D9 holds a silent superior's last state). DES followers each track only
        the leader, and a back-stepping graph drops the lost vehicle's links by itself."""
        assert self.controller is not None
        leader = self.leader_id
        if leader is None or leader in self.out_of_formation:
            return  # the leader's own loss policy decides
        if len([v for v in self.ids if v not in self.out_of_formation]) < 2:
            return
        try:
            epoch = self.controller.reform(leader, sorted(self.out_of_formation), self.observe(now_s))
        except ValueError as exc:  # the survivors fly on in the old hierarchy, and we say so
            self.events.write("reform_failed", self._t(now_s), leader=leader, error=str(exc))
            return
        self.events.write(
            "formation_reformed",
            self._t(now_s),
            lost=lost,
            leader=leader,
            vehicles=list(epoch.mission.vehicle_ids),
            from_t_s=round(epoch.t_start_s, 6),
            **formation_summary(epoch.mission, epoch.law),
        )
        self.events.flush()

    def _on_follower_lost(self, vid: int, now_s: float) -> None:
        """The formation goes on without ``vid`` (the law sees it as never heard); for a
        communication graph, check the survivors still hear a pinned vehicle."""
        self.events.write(
            "formation_without",
            self._t(now_s),
            vehicle=vid,
            survivors=[v for v in self.ids if v not in self.out_of_formation],
        )
        f = self.mission.formation
        if isinstance(f, PigeonFormation):
            self._reform_pigeon(vid, now_s)
        if not isinstance(f, BacksteppingFormation):
            return
        survivors = [v for v in self.ids if v not in self.out_of_formation]
        adjacency = graph_adjacency(f.graph, list(self.ids))
        rows = [self.ids.index(v) for v in survivors]
        sub = [[adjacency[i][j] for j in rows] for i in rows]
        pinned = [k for k, v in enumerate(survivors) if v in f.graph.pinned]
        cut_off = [survivors[k] for k in unreachable_from_pinned(sub, pinned)]
        if not cut_off:
            return
        policy = self.mission.failsafe.graph_split
        self.events.write("graph_split", self._t(now_s), lost=vid, cut_off=cut_off, policy=policy)
        self.events.flush()
        if policy != "continue":
            raise FailsafeAbort(
                f"vehicle {vid} lost: {cut_off} no longer hear a pinned vehicle; policy '{policy}'", policy
            )

    def observe(self, now_s: float) -> FleetObservation:
        """The fleet in the mission frame (rows in mission order), predicted to ``now_s``.

        Each report is up to one telemetry period old (50 ms at 20 Hz); at 12 m/s that
        staleness alone biases a tracking law by 0.3 m, so positions are extrapolated with
        the reported velocity over their age (bounded by the link timeout). The age is from
        the vehicle's own sample time (``time_boot_ms``), not from when we read it. Rows
        never heard are zeros with age inf.
        """
        pos, vel, sampled = mission_states(self._row_sessions())
        age = now_s - sampled
        known = np.isfinite(age)
        lead_s = np.clip(age, 0.0, self.flight.link_timeout_s)
        pos = pos + vel * lead_s[:, None]
        pos[:, 2] += self.frame_height_m
        if not known.all():
            pos[~known] = 0.0
            vel[~known] = 0.0
        self._dead_reckon(now_s, pos, vel, known & (age > self.flight.link_timeout_s))
        if self.out_of_formation:  # the law re-forms without them (hierarchy / graph links)
            age[[self.ids.index(v) for v in self.out_of_formation]] = np.inf
        return FleetObservation(pos, vel, age)

    def _dead_reckon(self, now_s: float, pos: np.ndarray, vel: np.ndarray, stale: np.ndarray) -> None:
        """Predict vehicles whose reports stopped (older than the link timeout), in place.

        Beyond the link timeout a vehicle we command is carried on with the velocity
        setpoints we keep sending it, through its own velocity lag (a scripted leader on a
        circle goes round, not off on its last tangent; one told to hold coasts to a stop,
        about tau v further, instead of stopping dead where it was predicted: that was 3 m
        for a pigeon leader at 3 m/s, and a follower came within 1.2 m of where the lost
        leader really was). One we do not command keeps its last velocity. Assumes our
        setpoints still reach it (the leader's *data* is lost, as in the papers): a vehicle
        cut off both ways flies its last setpoint until its own GUID_TIMEOUT / COM_OF_LOSS_T
        stops it, which the ladder's hold (after ``hold_after_s``) matches only when the two
        timeouts are alike.
        """
        dt_s = max(now_s - self._dr_at_s, 0.0)
        self._dr_at_s = now_s
        extra, dr_vel = self._dr_extra, self._dr_vel
        fresh = ~stale
        extra[fresh] = 0.0
        np.copyto(dr_vel, vel, where=fresh[:, None])  # a stale row starts from its last report
        if not stale.any():
            return
        commanded = stale & np.isfinite(self._last_command[:, 0])
        cmd, v0, tau = self._last_command[commanded], dr_vel[commanded], self._dr_tau_s[commanded]
        # first-order lag toward the held command, integrated exactly over dt
        decay = np.exp(-dt_s / np.maximum(tau, 1e-9))
        extra[commanded] += cmd * dt_s + (v0 - cmd) * tau * (1.0 - decay)
        dr_vel[commanded] = cmd + (v0 - cmd) * decay
        pos[commanded] += extra[commanded]
        vel[commanded] = dr_vel[commanded]

    # ------------------------------------------------------------------ phases

    def discover(self) -> None:
        self.phase = "discovery"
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
        plans = {}
        fs = self.mission.failsafe
        timeout = self.flight.setup_timeout_s
        for row, vid in enumerate(self.ids):
            s, adapter = self.sessions[vid], self.adapters[vid]
            # staggered RTL altitudes, so vehicles returning together do not meet
            rtl_alt_m = fs.rtl_altitude_base_m + row * fs.rtl_altitude_step_m
            params = (
                {}
                if vid in self.observed_only
                else {**adapter.setup_params(), **adapter.rtl_altitude_params(rtl_alt_m)}
            )
            # parameters first: they are taken at once, while streams of positions wait for
            # the autopilot's EKF (a real ArduCopter: ~40 s after boot)
            steps: list[Step] = [
                ParamStep(name, value, *adapter.param_on_wire(name, value), adapter.param_from_wire, timeout)
                for name, value in params.items()
            ]
            # status first (it comes at once), then the home (when the EKF has an origin:
            # a vehicle that never gets one fails there, saying so), then the positions
            streams = adapter.stream_requests(self.flight.telemetry_rate_hz)
            steps.append(StreamsStep([r for r in streams if not r.needs_position], timeout))
            steps.append(
                CommandStep(
                    request_message(MSG_HOME_POSITION),
                    lambda v: v.home is not None,
                    timeout,
                    hint=lambda v: (
                        "the vehicle has no home yet (no GPS fix / EKF origin"
                        + ("; its pre-arm checks are failing)" if v.prearm_ok is False else ")")
                    ),
                )
            )
            steps.append(StreamsStep([r for r in streams if r.needs_position], timeout))
            plans[vid] = VehiclePlan(s, steps)
        self.run_plans(plans, "prepare")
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

    def initial_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Mission initial positions (n, 3) and velocities (n, 3), mission frame."""
        pos = np.array([v.initial.position_ned_m for v in self.mission.vehicles], dtype=float)
        vel = np.array([v.initial.velocity() for v in self.mission.vehicles], dtype=float)
        return pos, vel

    def entry_points(self) -> np.ndarray:
        """Where each vehicle waits before the run-up: p0 - v0 * run_up (mission frame)."""
        pos, vel = self.initial_state()
        return pos - vel * self.flight.entry_run_up_s

    def _close_columns(self, rows: list[int], pos_ned_m: np.ndarray) -> list[tuple[int, int, float]]:
        """Pairs of ``rows`` (vehicle ids, horizontal distance [m]) closer horizontally than
        ``safety.min_separation_m``: vertical takeoffs or landings there could touch."""
        d_min = self.mission.safety.min_separation_m
        if d_min is None or len(rows) < 2:
            return []
        from scipy.spatial import cKDTree  # a fleet of thousands: no n x n matrix

        ne = pos_ned_m[rows, :2]
        pairs = cKDTree(ne).query_pairs(d_min, output_type="ndarray")
        out = []
        for a, b in sorted(pairs.tolist()):
            gap = float(np.linalg.norm(ne[a] - ne[b]))
            if gap < d_min:
                out.append((self.ids[rows[a]], self.ids[rows[b]], gap))
        return out

    def launch(self) -> None:
        """Mode, arm, take off to the entry altitude, then hover under our setpoints.

        Raises:
            VehicleCommandError: two vehicles stand closer than the minimum separation
                (their vertical takeoffs could touch); nothing is armed.
        """
        entry = self.entry_points()
        on_ground = self.observe(self.clock()).pos_ned_m
        known = [r for r, vid in enumerate(self.ids) if vid in self.sessions]
        close = self._close_columns(known, on_ground)
        if close:
            a, b, gap = close[0]
            self.events.write("takeoff_refused", self._t(self.clock()), pairs=[list(c) for c in close])
            raise VehicleCommandError(
                f"vehicles {a} and {b} stand {gap:.2f} m apart, closer than safety.min_separation_m "
                f"({self.mission.safety.min_separation_m:g} m): their takeoffs could touch; nothing "
                "was armed (place them further apart)"
            )
        timeout = self.flight.setup_timeout_s
        plans = {}
        for r, vid in enumerate(self.ids):
            s, ad = self.sessions[vid], self.adapters[vid]
            if vid in self.observed_only:
                plans[vid] = VehiclePlan(
                    s,
                    [
                        WaitStep(
                            "external leader airborne (flown by its pilot)",
                            lambda v: v.armed and (v.altitude_above_home_m() or 0.0) > 1.0,
                            timeout,
                        )
                    ],
                )
                continue
            alt = max(2.0, -(entry[r, 2] - self.frame_height_m) - self._home_height(s))
            home_amsl = s.home.alt_amsl_m if s.home is not None else 0.0
            # Mode and arming are retried for the whole setup time: a real ArduCopter needs
            # ~40 s of EKF/GPS warm-up and refuses both until then, saying why in a STATUSTEXT
            # that the error quotes if it never comes good.
            steps: list[Step] = [
                CommandStep(
                    ad.takeoff_mode(),
                    cast(_Check, lambda v, a=ad: a.in_takeoff_mode(v.custom_mode or 0)),
                    timeout,
                ),
                CommandStep(ad.arm(), lambda v: v.armed, timeout),
                CommandStep(
                    ad.takeoff(alt, home_amsl),
                    lambda v: (v.altitude_above_home_m() or 0) > 0.5,
                    timeout,
                    accept_ack=True,
                ),
                WaitStep(
                    f"takeoff altitude {alt:.1f} m",
                    cast(
                        _Check,
                        lambda v, a=alt: (v.altitude_above_home_m() or 0.0) >= a - max(0.5, 0.05 * a),
                    ),
                    max(60.0, 3 * alt),
                ),
                ActionStep("hover under our setpoints", lambda v: self._hold(v)),
            ]
            if ad.setpoints_before_formation_mode_s > 0:
                formation_mode_name = ad.mode_name(ad.commanded_mode(ad.formation_mode()))
                steps.append(
                    DelayStep(
                        f"stream setpoints before {formation_mode_name}", ad.setpoints_before_formation_mode_s
                    )
                )
            steps.append(
                CommandStep(
                    ad.formation_mode(),
                    cast(_Check, lambda v, a=ad: a.in_formation_mode(v.custom_mode or 0)),
                    timeout,
                )
            )
            plans[vid] = VehiclePlan(s, steps)
        self.run_plans(plans, "launch")

    def _home_height(self, s: VehicleSession) -> float:
        """Height of the vehicle's home above the mission origin's ground [m]."""
        offset = s.local_origin_in_mission_ned()
        if offset is None or s.home is None:
            return 0.0
        return float(-(offset[2] + s.home.pos_ned_m[2]))

    def _hold(self, v: VehicleSession) -> None:
        """Hover: zero velocity, altitude held by the autopilot's own zero vz."""
        self.stream[v.vehicle_id] = Setpoint(vel_ned_m_s=(0.0, 0.0, 0.0))

    def enter(self) -> None:
        """Fly to the entry points, then run up so mission time 0 starts at (p0, v0)."""
        entry = self.entry_points()
        p0, v0 = self.initial_state()
        vmax = self.flight.entry_speed_max_m_s
        moving = [r for r, vid in enumerate(self.ids) if vid not in self.observed_only]
        run_up = self.flight.entry_run_up_s if np.abs(v0[moving]).max() > 0 else 0.0
        k_goto, k_run = 0.6, 1.0
        state: dict[str, float | None] = {"t_start": None}
        flown = np.array([vid not in self.observed_only for vid in self.ids])
        entry_setpoints = self._transit_shaper(flown)
        run_up_setpoints = self._transit_shaper(flown, run_up=True)
        goto = self._goto(entry, entry_setpoints, k_goto)

        def run(now_s: float) -> dict[int, Setpoint]:
            t = now_s - cast(float, state["t_start"]) - run_up  # -run_up .. 0 (set before use)
            obs = self.observe(now_s)
            ref = p0 + v0 * t
            return run_up_setpoints(obs, v0 + _saturate_rows(k_run * (ref - obs.pos_ned_m), vmax))

        self.phase = "entry"
        self._entry_command = goto

        def arrived() -> bool:
            obs = self.observe(self.clock())
            gap = np.linalg.norm(obs.pos_ned_m - entry, axis=1)
            still = np.linalg.norm(obs.vel_ned_m_s, axis=1) < 0.5
            return bool(((gap < 1.0) & still)[flown].all())

        self.pump_until(
            arrived,
            max(120.0, float(np.linalg.norm(entry, axis=1).max() / vmax * 3)),
            "flying to the entry points",
        )
        self.events.write("entry_reached", self.clock())
        self._build_controller()
        if run_up > 0:
            state["t_start"] = self.clock()
            self._entry_command = run
            end = self.clock() + run_up
            self.pump_until(lambda: self.clock() >= end - 0.5 * self.stream_period_s, run_up + 5.0, "run-up")

    def _transit_shaper(
        self, flown: np.ndarray, run_up: bool = False
    ) -> Callable[[FleetObservation, np.ndarray], dict[int, Setpoint]]:
        """Setpoints of a transit (to the entry points, to the landing spots) for the
        ``flown`` rows (n,) heard so far, shaped by the safety layer (separation, fence,
        acceleration limits) within the entry speed: not within the formation's velocity
        set Pi, whose minimum forward speed (pigeon: 1 m/s East) would never let a vehicle
        stop at its point. Rows not flown are obstacles. The ``run_up`` onto the mission's
        initial state is shaped within Pi itself: it must reach the initial velocities (Z-T1:
        10-14 m/s), which the entry speed (5 m/s) would cap."""
        safety = self.mission.safety
        shaper = (
            SetpointShaper(self.mission if run_up else self._entry_mission(), hold_s=self.setpoint_hold_s)
            if safety.min_separation_m or safety.geofence
            else None
        )

        def setpoints(obs: FleetObservation, vel: np.ndarray) -> dict[int, Setpoint]:
            rows = np.flatnonzero(flown & np.isfinite(obs.age_s))
            if shaper is not None and rows.size:
                vel = shaper.shape(obs.pos_ned_m, vel.copy(), rows, obs.vel_ned_m_s)
            return {
                self.ids[r]: Setpoint(
                    vel_ned_m_s=cast("tuple[float, float, float]", tuple(float(x) for x in vel[r]))
                )
                for r in rows.tolist()
            }

        return setpoints

    def _goto(
        self,
        targets_ned_m: np.ndarray,
        setpoints: Callable[[FleetObservation, np.ndarray], dict[int, Setpoint]],
        gain_1_s: float,
    ) -> Callable[[float], dict[int, Setpoint]]:
        """Stream command flying every row toward ``targets_ned_m`` (n, 3), mission frame."""
        vmax = self.flight.entry_speed_max_m_s

        def goto(now_s: float) -> dict[int, Setpoint]:
            obs = self.observe(now_s)
            return setpoints(obs, _saturate_rows(gain_1_s * (targets_ned_m - obs.pos_ned_m), vmax))

        return goto

    def _entry_mission(self) -> Mission:
        """The mission with every vehicle's velocity set replaced by the entry speed (its
        acceleration limit kept): what the safety layer shapes the entry flight within."""
        vmax = self.flight.entry_speed_max_m_s
        vehicles = [
            v.model_copy(
                update={
                    "limits": VelocityLimitsConfig(max_speed_m_s=vmax, max_accel_m_s2=v.limits.max_accel_m_s2)
                }
            )
            for v in self.mission.vehicles
        ]
        return self.mission.model_copy(update={"vehicles": vehicles})

    def _build_controller(self) -> None:
        """The law and its controller, built while the vehicles still hover at their entry
        points (not between the run-up and mission time 0: at speed-up 15 the build and the
        collection below took 3.7 simulated seconds without setpoints, and GUID_TIMEOUT
        stopped the vehicles the run-up had just brought up to speed)."""
        self.controller = FormationController(
            self.mission, link_timeout_s=self.flight.link_timeout_s, setpoint_hold_s=self.setpoint_hold_s
        )
        # why: a full collection walking the set-up objects mid-formation is a multi-ms stall
        # of the control tick; freeze them out of the collector for the formation phase.
        gc.collect()
        gc.freeze()

    def formation(self) -> None:
        """Run the law until the mission's duration is flown."""
        if self.controller is None:
            self._build_controller()
        assert self.controller is not None
        self._entry_command = None
        self.stream.clear()
        now = self.clock()
        self.controller.start(now)
        self.phase = "formation"
        for vid in self.ids:
            self.reports[vid].phase = "formation"
        self.events.write("formation_start", 0.0, law=self.mission.formation.law)
        self.next_stream_s = now
        try:
            self.pump_until(
                lambda: self.controller is not None and self.controller.finished,
                self.mission.timing.duration_s + 30.0,
                "formation",
            )
        finally:
            gc.unfreeze()
        self.events.write(
            "formation_end", self._t(self.clock()), skipped_law_samples=self.controller.skipped_law_samples
        )

    def _spread_before_landing(self) -> None:
        """Vehicles that would land within ``safety.min_separation_m`` of each other (one
        over another: their descents meet) first fly, shaped by the safety layer, to the
        spots they took off from (checked apart by :meth:`launch`) at their altitude; the
        vehicles they were close to are obstacles, the rest hover. Vehicles we cannot move
        (out of the formation in hold, or unreachable) stay where they are."""
        if self.mission.safety.min_separation_m is None:
            return
        now = self.clock()
        obs = self.observe(now)
        sessions = self._row_sessions()
        airborne = [
            r for r, s in enumerate(sessions) if s is not None and s.armed and math.isfinite(self._heard_s(s))
        ]
        close = self._close_columns(airborne, obs.pos_ned_m)
        if not close:
            return
        movable = {
            self.ids[r]
            for r in airborne
            if self.ids[r] not in self.out_of_formation
            and self.ids[r] not in self.observed_only
            and self._silence_s(sessions[r], now) <= self.flight.link_timeout_s  # type: ignore[arg-type]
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
        self.phase = "end:spread"
        self._entry_command = self._goto(targets, self._transit_shaper(flown), 0.6)
        rows = [self.ids.index(v) for v in movers]

        def spread() -> bool:
            o = self.observe(self.clock())
            return bool((np.linalg.norm(o.pos_ned_m[rows, :2] - targets[rows, :2], axis=1) < 0.5).all())

        gap = float(np.linalg.norm(obs.pos_ned_m[rows, :2] - targets[rows, :2], axis=1).max())
        try:
            self.pump_until(
                spread, 30.0 + 3.0 * gap / self.flight.entry_speed_max_m_s, "flying apart before landing"
            )
        except LinkTimeout as exc:  # land anyway: never leave the vehicles in the air
            self.events.write("landing_spread_incomplete", self._t(self.clock()), error=str(exc))
        finally:
            self._entry_command = None
            self.stream.clear()

    def finish(self, action: str | None = None) -> None:
        """Stop streaming; land / RTL / hold every airborne vehicle; wait for the ground.

        Before landing, vehicles over one another first fly apart
        (:meth:`_spread_before_landing`)."""
        action = action or self.flight.end_action
        self.phase = f"end:{action}"
        self.stream.clear()
        self._entry_command = None
        if action == "land" and not self.fail_silent:
            self._spread_before_landing()
            self.phase = f"end:{action}"
        plans = {}
        for vid, s in self.sessions.items():
            ad = self.adapters[vid]
            if not s.armed or vid in self.observed_only:
                continue
            if self._silence_s(s, self.clock()) > self.flight.link_timeout_s:
                # unreachable: its ladder already told it to hold/land and its own failsafe acts
                self.events.write(
                    "end_unreachable", self._t(self.clock()), vehicle=vid, failsafe=self.rung.get(vid)
                )
                continue
            spec = {"land": ad.land(), "rtl": ad.rtl(), "hold": ad.hold()}[action]
            steps: list[Step] = [
                CommandStep(
                    spec,
                    cast(_Check, lambda v, a=ad, c=spec: a.in_commanded_mode(v.custom_mode, c)),
                    self.flight.setup_timeout_s,
                )
            ]
            if action != "hold":
                steps.append(
                    # disarmed, not only on the ground: ArduCopter and PX4 report ON_GROUND
                    # (EXTENDED_SYS_STATE) at touchdown and disarm a few seconds later
                    WaitStep("landed and disarmed", lambda v: not v.armed, 300.0)
                )
            plans[vid] = VehiclePlan(s, steps)
        try:
            self.run_plans(plans, f"end:{action}", keep_going=True)
        finally:
            for vid, s in self.sessions.items():
                rep = self.reports[vid]
                rep.final_armed = s.armed
                rep.final_mode = self.adapters[vid].mode_name(s.custom_mode or 0)
                rep.final_landed = (not s.armed) or s.landed_state == MAV_LANDED_STATE_ON_GROUND

    def fly(self) -> FlightResult:
        """The whole flight. Never raises for a vehicle problem: the result says what failed."""
        error: str | None = None
        ok = False
        end_action: str | None = None
        try:
            self.discover()
            self.prepare()
            self.launch()
            self.enter()
            self.formation()
            ok = True
        except (VehicleCommandError, LinkTimeout) as exc:
            error = str(exc)
            self.events.write("abort", self._t(self.clock()), phase=self.phase, error=error)
        except FailsafeAbort as exc:
            error = str(exc)
            self.events.write("failsafe_abort", self._t(self.clock()), error=error, action=exc.action)
            self.events.flush()
            end_action = exc.action
        except KeyboardInterrupt as exc:  # Ctrl-C, or a signal (orchestrator/signals.py)
            name = getattr(exc, "signal_name", "SIGINT")
            by = "the operator (Ctrl-C)" if name == "SIGINT" else name
            error = f"interrupted by {by}: holding, then landing"
            self.events.write("interrupt", self._t(self.clock()), phase=self.phase, signal=name)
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
        lost = [v for v, r in self.rung.items() if r in ("hold", "land", "rtl")]
        if ok and lost:  # the formation flew on, but a lost vehicle is never a clean mission
            ok = False
            error = (
                f"vehicle {', '.join(map(str, lost))} lost during the formation (failsafe: "
                + ", ".join(self.rung[v] for v in lost)
                + ")"
            )
        self.events.flush()
        counters = {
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
            "failsafe_rungs": {str(v): r for v, r in self.rung.items() if r != "ok"},
            "fail_silent": self.fail_silent,
            # our clock's rate at the end [simulated s per wall s], when it followed the vehicles'
            "vehicle_clock": None
            if self.timebase is None
            else {"rate": round(self.timebase.rate, 5), "adjustments": self.timebase.adjustments},
        }
        return FlightResult(ok, self.controller, self.reports, counters, error)


def _saturate_rows(v: np.ndarray, vmax: float) -> np.ndarray:
    """Each row (n, 3) scaled down to at most ``vmax`` in norm."""
    speed = np.linalg.norm(v, axis=1)
    return v * np.minimum(1.0, vmax / np.maximum(speed, 1e-12))[:, None]


def wall_clock(speedup: float) -> Callable[[], float]:
    """Simulated seconds since now: wall time scaled by ``speedup``."""
    start = time.monotonic()
    return lambda: (time.monotonic() - start) * speedup
