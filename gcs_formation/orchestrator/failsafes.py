"""What the flight does about a failsafe: the ladder's updates applied to the fleet.

:class:`FailsafeResponse` runs the watchdogs of the formation phase (HEARTBEAT, geofence,
the silence :class:`~gcs_formation.orchestrator.ladder.Ladder`) and acts on what they find:
events, the rung's mode command repeated until the vehicle reports it, the vehicle taken
out of the formation, and the mission's policy for a lost leader (hold, land, a virtual
leader, a promotion) or a lost follower (the formation goes on without it; a split
communication graph applies ``failsafe.graph_split``). A policy that ends the formation
raises :class:`FailsafeAbort`.

Times are the runner's clock [s]; positions NED [m] in the mission frame.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Protocol

import numpy as np

from gcs_formation.autopilots import AutopilotAdapter
from gcs_formation.laws.graph import graph_adjacency, unreachable_from_pinned
from gcs_formation.laws.succession import formation_summary, succession_order
from gcs_formation.logs import EventLog
from gcs_formation.mavlink.vehicle import VehicleSession
from gcs_formation.mission.schema import BacksteppingFormation, Mission, PigeonFormation
from gcs_formation.orchestrator.core import FleetObservation, FormationController
from gcs_formation.orchestrator.fleet import FleetEstimate, heard_s
from gcs_formation.orchestrator.ladder import Ladder, Rung, RungUpdate
from gcs_formation.orchestrator.prediction import prediction_uncertainty_m
from gcs_formation.safety import fence_from_config


class FailsafeAbort(Exception):
    """A failsafe policy ends the formation: ``action`` ('hold' or 'land') for every vehicle."""

    def __init__(self, reason: str, action: str) -> None:
        super().__init__(reason)
        self.action = action


class _Report(Protocol):
    """What a failsafe writes into a vehicle's report (the runner's VehicleReport)."""

    failsafe: str


class FailsafeResponse:
    """The formation phase's watchdogs, and the flight's answer to what they find.

    Shares the runner's ``sessions``, ``adapters`` and ``reports`` (by vehicle id, filled
    as vehicles are discovered); ``look(now_s)`` is the loop cycle's observation of
    ``fleet`` (made on first use: a rung entered before it already counts), ``t_of(now_s)``
    the event time of a clock time. :attr:`controller` is set by the runner once the law
    is built.
    """

    def __init__(
        self,
        mission: Mission,
        *,
        events: EventLog,
        fleet: FleetEstimate,
        look: Callable[[float], FleetObservation],
        sessions: dict[int, VehicleSession],
        adapters: dict[int, AutopilotAdapter],
        reports: Mapping[int, _Report],
        observed_only: set[int],
        t_of: Callable[[float], float],
    ) -> None:
        self.mission = mission
        self.ids = mission.vehicle_ids
        self.events = events
        self.fleet = fleet
        self._look = look
        self.sessions = sessions
        self.adapters = adapters
        self.reports = reports
        self.observed_only = observed_only
        self._t = t_of
        self.ladder = Ladder(mission.failsafe, self.ids, mission.flight.link_timeout_s)
        self.controller: FormationController | None = None
        #: vehicles a failsafe took out of the formation (no setpoints, no place in the law)
        self.out_of_formation: set[int] = set()
        self._heartbeat_stale: set[int] = set()
        self._fence = fence_from_config(mission.safety.geofence)
        self._breached: set[int] = set()
        self._returns_seen = 0  # of fleet.prediction.returns, written as events

    @property
    def leader_id(self) -> int | None:
        """The fleet leader now (another vehicle after a promotion; None: a virtual leader)."""
        if self.controller is not None:
            return self.controller.leader_id
        return self.mission.leader.vehicle_id

    # ------------------------------------------------------------------ watchdogs

    def watch(self, now_s: float, rows: list[VehicleSession | None]) -> None:
        """One pass of the watchdogs over the fleet (``rows``: sessions in mission order) at
        ``now_s`` [s]. Runs on the control loop, so the fleet-wide pass is one array of
        silences."""
        self._heartbeat_watch(now_s)
        self._fence_watch(now_s)
        heard = [heard_s(s) for s in rows if s is not None]
        if len(heard) != len(rows):
            return  # formation runs only once every vehicle is discovered
        self._prediction_watch(now_s)
        silent_s = now_s - np.array(heard)
        uncertainty_m = None
        if self.observed_only:
            uncertainty_m = prediction_uncertainty_m(self.fleet.prediction.manoeuvre_m_s2, silent_s)
        for update in self.ladder.assess(silent_s, uncertainty_m):
            if update.changed:
                self._enter(update, now_s)
                if update.lost:
                    self._on_lost(update.vehicle_id, now_s)
            if update.rung.out_of_formation and update.vehicle_id not in self.observed_only:
                self._repeat_command(self.sessions[update.vehicle_id], update.rung, now_s)

    def _prediction_watch(self, now_s: float) -> None:
        """Each return of an observed vehicle's data: how far its prediction was off, beside
        the uncertainty it had then (event ``prediction_checked``)."""
        returns = self.fleet.prediction.returns
        for ret in returns[self._returns_seen :]:
            self.events.write(
                "prediction_checked",
                self._t(ret.at_s),
                vehicle=self.ids[ret.row],
                silent_s=round(ret.silent_s, 3),
                miss_m=round(ret.miss_m, 3),
                uncertainty_m=round(ret.uncertainty_m, 3),
            )
        self._returns_seen = len(returns)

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

    def _fence_watch(self, now_s: float) -> None:
        """A vehicle found outside the geofence: reported, then ``breach_action``."""
        if self._fence is None:
            return
        obs = self._look(now_s)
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
            self._enter(self.ladder.breach(vid, Rung(action)), now_s)
            self._on_lost(vid, now_s)

    # ------------------------------------------------------------------ rungs

    def _enter(self, update: RungUpdate, now_s: float) -> None:
        """Put a vehicle on its new rung: event, report, and out of the formation from hold on."""
        vid, new = update.vehicle_id, update.rung
        self.ladder.enter(update)
        self.reports[vid].failsafe = new.value
        self.events.write(
            new.event,
            self._t(now_s),
            vehicle=vid,
            previous=update.previous.value,
            silent_s=round(update.silent_s, 3),
            # a predicted vehicle's uncertainty (prediction_checked gives it at the return)
            **(
                {}
                if new == Rung.OK or math.isnan(update.uncertainty_m)
                else {"uncertainty_m": round(update.uncertainty_m, 3)}
            ),
        )
        if new.out_of_formation:
            if vid not in self.out_of_formation:
                flown = vid not in self.observed_only
                if flown and self.controller is not None:
                    self.controller.take_out_of_formation(vid)
                # one we fly brakes to a stop: predicted standing, and an obstacle to the shield
                self.fleet.take_out(self.ids.index(vid), brakes=flown)
            self.out_of_formation.add(vid)
            self.events.flush()  # a failsafe is never lost with a crash

    def _repeat_command(self, s: VehicleSession, rung: Rung, now_s: float) -> None:
        """Send the rung's mode command until the vehicle reports that mode."""
        ad = self.adapters[s.vehicle_id]
        spec = {Rung.HOLD: ad.hold, Rung.LAND: ad.land, Rung.RTL: ad.rtl}[rung]()
        if ad.in_commanded_mode(s.custom_mode, spec) or not s.armed:
            return
        if self.ladder.command_due(s.vehicle_id, now_s):
            s.send_command(spec)

    def _on_lost(self, vid: int, now_s: float) -> None:
        if vid == self.leader_id:
            self._on_leader_lost(now_s)
        else:
            self._on_follower_lost(vid, now_s)

    # ------------------------------------------------------------------ losses

    def _on_leader_lost(self, now_s: float) -> None:
        policy = self.mission.failsafe.leader_loss
        leader = self.leader_id
        assert leader is not None
        if policy == "virtual" and self.controller is not None:
            r = self.ids.index(leader)
            obs = self._look(now_s)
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
        candidates.sort(key=lambda v: self.ladder.rung[v] != Rung.OK)  # stable: succession order kept
        if not candidates or len([v for v in self.ids if v not in out]) < 2:
            return "no vehicle left to lead"
        new = candidates[0]
        error = self._reform(new, lost, "leader_promoted", now_s)
        return f"no formation behind vehicle {new} ({error})" if error else ""

    def _reform(self, leader: int, lost: int, event: str, now_s: float) -> str:
        """The law re-derived among the survivors behind ``leader``, and the ``event`` that
        says so; '' when done, else why not (after a ``reform_failed`` event: never a
        traceback mid-flight)."""
        assert self.controller is not None
        try:
            epoch = self.controller.reform(leader, sorted(self.out_of_formation), self._look(now_s))
        except ValueError as exc:
            self.events.write("reform_failed", self._t(now_s), leader=leader, error=str(exc))
            return str(exc)
        self.events.write(
            event,
            self._t(now_s),
            lost=lost,
            leader=leader,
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
        the leader, and a back-stepping graph drops the lost vehicle's links by itself.
        If it cannot be built, the survivors fly on in the old hierarchy (and we say so)."""
        assert self.controller is not None
        leader = self.leader_id
        if leader is None or leader in self.out_of_formation:
            return  # the leader's own loss policy decides
        if len([v for v in self.ids if v not in self.out_of_formation]) < 2:
            return
        self._reform(leader, lost, "formation_reformed", now_s)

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
