"""A mission in phases, on the controller: the phase clock advanced at every law sample,
the live law's slots moved along the planned transitions, the live law changed where a
phase flies another law or other gains, one :class:`LawEpoch` per phase and per
transition (so the recording's formation error is each stretch's own), and the per-phase
metrics.

Which law flies: a phase whose formation differs from the one flying only in its
geometry goes on with the live law (its slots moved, its estimator states kept); another
law or other gains start a fresh instance of the phase's own law when the phase starts. A
transition is flown by a law with slots: the previous phase's, or, out of a pigeon V
(whose slots follow from its hierarchy), the next phase's, started at the V's slots.

Times are mission times [s]; states NED [m], [m/s] in the mission frame.
"""

from __future__ import annotations

import copy
import itertools
from typing import Any, cast

import numpy as np

from gcs_formation.laws import build_law
from gcs_formation.laws.base import LeaderSample, PhaseLaw, Recording, SlotLaw
from gcs_formation.metrics import formation_time_s, min_pairwise_separation_m
from gcs_formation.mission.schema import Mission
from gcs_formation.orchestrator.epochs import LawEpoch
from gcs_formation.orchestrator.sensing import FleetObservation
from gcs_formation.planning.phases import PhaseClock, PhaseEvent, PlannedTransition, plan_phases


class TransitionError:
    """The formation error during a transition: each vehicle's distance from its slot
    where the plan has it at that time (a copy of the phase law, its slots moved per
    sample), so a transition is judged on what it was meant to fly."""

    name = "transition"

    def __init__(self, law: SlotLaw, transition: PlannedTransition, t_start_s: float) -> None:
        self._law = copy.deepcopy(law)
        self._transition = transition
        self._t_start_s = t_start_s

    def formation_error_m(
        self,
        t_s: np.ndarray,
        pos_ned_m: np.ndarray,
        vel_ned_m_s: np.ndarray,
        leader_pos_ned_m: np.ndarray,
        leader_vel_ned_m_s: np.ndarray,
        leader_yaw_rad: np.ndarray | None = None,
    ) -> np.ndarray:
        """(K, n) [m] of states (K, n, 3) at mission times ``t_s`` (K,)."""
        out = np.empty(np.shape(pos_ned_m)[:2])
        for k, t in enumerate(np.asarray(t_s, dtype=float)):
            self._law.move_slots(*self._transition.offsets_at(float(t) - self._t_start_s))
            s = slice(k, k + 1)
            yaw = None if leader_yaw_rad is None else leader_yaw_rad[s]
            out[s] = self._law.formation_error_m(
                t_s[s], pos_ned_m[s], vel_ned_m_s[s], leader_pos_ned_m[s], leader_vel_ned_m_s[s], yaw
            )
        return out


# What a phase may change without a fresh law: its geometry.
_GEOMETRY = {"shape", "setpoints_body_m", "offsets_ned_m"}


class PhaseRun:
    """The phases of ``mission``, starting with ``law`` (the controller's live law, built
    from phase 0's formation); :attr:`law` is the law to fly at each sample. Raises
    :class:`~gcs_formation.planning.phases.PhasePlanError` when a transition cannot be
    planned separated."""

    def __init__(self, mission: Mission, law: PhaseLaw) -> None:
        assert mission.phases is not None
        self.mission = mission
        self.law = law
        self._law_of_phase = 0  # the phase whose formation the live law was built from
        # each phase's own law, its slots re-assigned as planned: it measures that phase
        # (and a copy of it flies the phase when the law changes)
        self.phase_laws = [
            cast(PhaseLaw, build_law(mission.phase_mission(k))) for k in range(len(mission.phases))
        ]
        self.transitions = plan_phases(mission, self.phase_laws)
        cfg = mission.transition
        self.clock = PhaseClock(mission.phases, self.transitions, cfg.settle_s, cfg.hand_over_timeout_s)
        #: rows that hold a slot (promotions are refused with phases: the leader stays)
        self._followers = np.array(
            [r for r, vid in enumerate(mission.vehicle_ids) if vid != mission.leader.vehicle_id], dtype=int
        )
        self.events: list[PhaseEvent] = []  # not yet written (the runner drains them)
        self.log: list[PhaseEvent] = []  # all, for the metrics

    @property
    def name(self) -> str:
        """The phase flown now (or the transition into it)."""
        assert self.mission.phases is not None
        name = self.mission.phases[self.clock.phase].name
        return (
            f"transition to {self.mission.phases[self.clock.phase + 1].name}"
            if self.clock.in_transition
            else name
        )

    def first_epoch(self, leader_id: int | None, n: int) -> LawEpoch:
        return LawEpoch(self.mission, self.phase_laws[0], np.arange(n), leader_id, 0.0, 0)

    def before_sample(
        self, t_s: float, fleet: FleetObservation, leader: LeaderSample, epoch: LawEpoch, first_sample: int
    ) -> LawEpoch | None:
        """Advance the phases to the law sample at ``t_s`` (``fleet`` as the law will see it,
        ``epoch`` the one flown so far); moves the live law's slots and returns the new
        epoch when a phase or transition starts at this sample."""
        formed = self._formed(t_s, fleet, leader, epoch)
        events, slots = self.clock.advance(t_s, formed, np.asarray(leader.pos_ned_m, dtype=float))
        self.events.extend(events)
        self.log.extend(events)
        new: LawEpoch | None = None
        for ev in events:
            if ev.name == "transition_started":
                before, into = ev.fields["from"], ev.fields["into"]
                if not isinstance(self.law, SlotLaw):  # out of a pigeon V: the next law flies
                    self._fly_law_of(into)
                slotted = self.phase_laws[before]
                judge = TransitionError(
                    slotted if isinstance(slotted, SlotLaw) else cast(SlotLaw, self.phase_laws[into]),
                    self.transitions[before],
                    t_s,
                )
                new = LawEpoch(self.mission, judge, epoch.rows, epoch.leader_id, t_s, first_sample)  # type: ignore[arg-type]
            elif ev.name == "phase_started" and ev.fields["phase"] > 0:
                k = ev.fields["phase"]
                if self._law_of_phase != k and not self._same_law(self._law_of_phase, k):
                    self._fly_law_of(k)
                self._law_of_phase = k
                new = LawEpoch(
                    self.mission, self.phase_laws[k], epoch.rows, epoch.leader_id, t_s, first_sample
                )
        if slots is not None and isinstance(self.law, SlotLaw):
            self.law.move_slots(*slots)
        return new

    def _fly_law_of(self, k: int) -> None:
        """From now on a fresh instance of phase ``k``'s own law flies (its slots as planned)."""
        self.law = copy.deepcopy(self.phase_laws[k])
        self._law_of_phase = k

    def _same_law(self, a: int, b: int) -> bool:
        """Phases ``a`` and ``b`` fly the same law with the same gains (geometry aside)."""
        fa, fb = self.mission.phase_formation(a), self.mission.phase_formation(b)
        return fa.model_dump(exclude=_GEOMETRY) == fb.model_dump(exclude=_GEOMETRY)

    def _formed(self, t_s: float, fleet: FleetObservation, leader: LeaderSample, epoch: LawEpoch) -> bool:
        """The formation flown formed at ``t_s``: the phase's, or during a transition every
        vehicle on its planned slot (only computed when the clock reads it)."""
        if not self.clock.wants_formed(t_s):
            return False
        t = np.array([t_s])
        err = epoch.law.formation_error_m(
            t,
            fleet.pos_ned_m[None],
            fleet.vel_ned_m_s[None],
            np.asarray(leader.pos_ned_m, dtype=float)[None],
            np.asarray(leader.vel_ned_m_s, dtype=float)[None],
            np.array([leader.yaw_rad]),
        )[0]
        return bool(np.nanmax(err[self._followers]) <= self.mission.timing.formation_tolerance_m)

    def metrics(self, rec: Recording, epochs: list[LawEpoch]) -> list[dict[str, Any]]:
        """Per phase and transition, in order: name, start/end [s], formation time, error
        figures; transitions also their plan and the true minimum separation flown."""
        tolerance_m = self.mission.timing.formation_tolerance_m
        ends = [e.t_start_s for e in epochs[1:]] + [float(rec.t_s[-1]) + 1e-9]
        starts = {ev.t_s: ev for ev in self.log if ev.name == "transition_started"}
        out = []
        assert self.mission.phases is not None
        ended_by = self.clock.ended_by
        timed_out = {ev.fields["into"] for ev in self.log if ev.name == "transition_timeout"}
        phase = 0
        for epoch, end in zip(epochs, ends, strict=True):
            sel = (rec.t_s >= epoch.t_start_s - 1e-9) & (rec.t_s < end - 1e-9)
            err = rec.formation_error_m[sel][:, rec.follower_rows]
            err = np.where(np.isnan(err), 0.0, err)
            t = rec.t_s[sel]
            row: dict[str, Any] = {
                "t_start_s": round(epoch.t_start_s, 6),
                "t_end_s": round(min(end, float(rec.t_s[-1])), 6),
            }
            if not t.size:
                continue
            worst = err.max(axis=1)
            if isinstance(epoch.law, TransitionError):
                ev = starts[epoch.t_start_s]
                planned_end_s = epoch.t_start_s + ev.fields["duration_s"] + self.mission.transition.settle_s
                row |= {
                    "kind": "transition",
                    "name": f"transition to {ev.fields['name']}",
                    "plan": {k: ev.fields[k] for k in self.transitions[0].summary()},
                    # after the paths: waiting for every vehicle on its slot (or timed out)
                    "hand_over_wait_s": round(max(row["t_end_s"] - planned_end_s, 0.0), 6),
                    "hand_over": "timeout" if ev.fields["into"] in timed_out else "formed",
                    "max_error_from_planned_slot_m": float(worst.max()),
                    "min_separation_m": min_pairwise_separation_m(rec.pos_ned_m[sel]),
                }
            else:
                t_form = formation_time_s(t, err, tolerance_m)
                after = worst[t >= t_form] if t_form is not None else np.array([])
                row |= {
                    "kind": "phase",
                    "name": self.mission.phases[phase].name,
                    "law": self.mission.phase_formation(phase).law,
                    "formation_time_s": None if t_form is None else round(t_form - epoch.t_start_s, 6),
                    "max_formation_error_after_formed_m": float(after.max()) if after.size else None,
                    "final_formation_error_m": float(worst[-1]),
                    "min_separation_m": min_pairwise_separation_m(rec.pos_ned_m[sel]),
                    "ended_by": ended_by[phase] if phase < len(ended_by) else "mission_end",
                }
                phase += 1
            out.append(row)
        for tr_row, nxt in itertools.pairwise(out):  # a transition lasts until formed
            if tr_row["kind"] == "transition" and nxt["formation_time_s"] is not None:
                flown_s = nxt["t_start_s"] - tr_row["t_start_s"] + nxt["formation_time_s"]
                tr_row["formed_after_s"] = round(flown_s, 6)
                best_s = tr_row["plan"]["capt_min_time_s"]
                tr_row["formed_after_over_capt_min"] = round(flown_s / best_s, 4) if best_s > 0 else None
        return out
