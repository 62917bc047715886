"""A mission's phases over time: which phase flies, when a transition starts and ends, and
where every slot is meanwhile (pure: no clock, no I/O; mission times [s]).

Every transition is planned before the flight, from the slots the previous phase ends in
(after its own re-assignment) to the next phase's shape: the slots are re-assigned by
least total squared travel and flown as synchronised, speed- and acceleration-limited
straight lines in the leader's frame (:func:`~gcs_formation.planning.transition.plan_transition`,
CAPT with its layer fallbacks). A transition that cannot be separated is an error before
anything flies. Slots are offsets from the leader, (n, 3) NED [m], in the law's formation
frame (:class:`~gcs_formation.laws.base.PhaseLaw`). A pigeon V's slots are planned at the
leader's initial course and turn with it, as a des_follower's in the 'course' frame.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gcs_formation.laws.base import PhaseLaw
from gcs_formation.mission.schema import Mission, PhaseConfig
from gcs_formation.planning.transition import TransitionPlan, capt_min_time_s, plan_transition


class PhasePlanError(ValueError):
    """A transition between two phases cannot be planned separated (``key``: its phase)."""

    def __init__(self, key: str, message: str) -> None:
        super().__init__(f"{key}: {message}")
        self.key = key


@dataclass(frozen=True)
class PlannedTransition:
    """The transition into phase ``into``: ``plan`` over the slot ``rows``; ``start_ned_m``
    and ``goal_ned_m`` (n, 3) the slots before and after (goal re-assigned; NaN rows: no slot)."""

    into: int
    rows: np.ndarray
    plan: TransitionPlan
    start_ned_m: np.ndarray
    goal_ned_m: np.ndarray
    capt_min_time_s: float

    def offsets_at(self, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Slots (n, 3) [m], their rates (n, 3) [m/s] and accelerations (n, 3) [m/s^2]
        ``t_s`` [s] into the transition."""
        pos, rate, accel = (
            self.goal_ned_m.copy(),
            np.zeros_like(self.goal_ned_m),
            np.zeros_like(self.goal_ned_m),
        )
        if t_s >= self.plan.duration_s:  # on the goal exactly (no round-off of p0 + (p1 - p0))
            return pos, rate, accel
        pos[self.rows] = self.plan.offsets_at(t_s)
        rate[self.rows] = self.plan.velocities_at(t_s)
        accel[self.rows] = self.plan.accelerations_at(t_s)
        return pos, rate, accel

    def summary(self) -> dict[str, Any]:
        """The plan's figures (metrics.json, events, ``plan``)."""
        p = self.plan
        return {
            "duration_s": round(p.duration_s, 3),
            "capt_min_time_s": round(self.capt_min_time_s, 3),
            "planned_min_separation_m": round(p.min_separation_m, 3),
            "required_separation_m": p.required_separation_m,
            "capt_condition_holds": p.capt_condition_holds,
            "fallback": p.fallback,
        }


def plan_phases(mission: Mission, laws: Sequence[PhaseLaw]) -> list[PlannedTransition]:
    """Plan every transition of ``mission`` (``laws[k]``: phase k's law, built from
    :meth:`Mission.phase_mission`); each next law's slots are re-assigned to the plan's
    goal (so it measures the formation the vehicles really fly into; a pigeon V re-derives
    its hierarchy from the assignment).

    Raises:
        PhasePlanError: a transition that cannot be separated (or whose slots coincide).
    """
    cfg = mission.transition
    d_min_m = mission.safety.min_separation_m or 0.0
    slots = laws[0].slot_offsets_ned_m()
    rows = np.flatnonzero(np.isfinite(slots).all(axis=1))
    out = []
    for k in range(1, len(laws)):
        goal = laws[k].slot_offsets_ned_m()
        try:
            plan = plan_transition(slots[rows], goal[rows], d_min_m, cfg.max_speed_m_s, cfg.max_accel_m_s2)
        except ValueError as exc:
            raise PhasePlanError(f"phases[{k}]", f"the transition into it: {exc}") from None
        assigned = np.full_like(goal, np.nan)
        assigned[rows] = goal[rows][plan.goal_of_start]
        laws[k].take_slots(assigned)
        best_s = capt_min_time_s(slots[rows], goal[rows], cfg.max_speed_m_s, cfg.max_accel_m_s2)
        out.append(PlannedTransition(k, rows, plan, slots, assigned, best_s))
        slots = assigned
    return out


@dataclass
class PhaseEvent:
    """``phase_started``, ``phase_timeout``, ``transition_started``, ``transition_timeout`` or
    ``transition_done`` at
    mission time ``t_s`` [s], with its fields."""

    name: str
    t_s: float
    fields: dict[str, Any] = field(default_factory=dict)


class PhaseClock:
    """Which phase flies at each law sample, and the slots during transitions.

    Call :meth:`advance` once per law sample, before the law runs, with whether the
    formation flown is formed at that sample (error <= tolerance; during a transition,
    every vehicle on its planned slot) and the leader's position (NED [m], mission frame;
    only read by a ``leader_reaches_ne_m`` end); it returns the events of that sample and,
    during a transition, the slots, rates and accelerations to fly (None otherwise). :meth:`wants_formed`
    says when ``formed`` is read (it costs a formation error to compute).

    A transition ends when its paths and ``settle_s`` are flown and the vehicles are formed
    on their new slots, or ``hand_over_timeout_s`` later at the latest (0: at the paths' end).
    """

    def __init__(
        self,
        phases: Sequence[PhaseConfig],
        transitions: Sequence[PlannedTransition],
        settle_s: float,
        hand_over_timeout_s: float = 0.0,
    ):
        self.phases = list(phases)
        self.transitions = list(transitions)
        self.settle_s = settle_s
        self.hand_over_timeout_s = hand_over_timeout_s
        self.phase = 0
        self.in_transition = False
        self.started_s = 0.0  # of the current phase or transition
        self._formed_since: float | None = None
        self._started = False
        #: why each phase ended so far, in order: after, formed, leader_reached or timeout
        self.ended_by: list[str] = []

    def wants_formed(self, t_s: float) -> bool:
        """:meth:`advance` at ``t_s`` reads ``formed``: a transition whose paths are flown
        (with a hand-over to wait for), or a phase that ends once formed."""
        if self.in_transition:
            planned_s = self.transitions[self.phase].plan.duration_s + self.settle_s
            return self.hand_over_timeout_s > 0.0 and t_s - self.started_s >= planned_s - 1e-9
        return self.phases[self.phase].end.formed_for_s is not None

    def _phase_over(self, t_s: float, formed: bool, leader_ne_m: np.ndarray | None) -> str | None:
        end = self.phases[self.phase].end
        elapsed = t_s - self.started_s
        if end.after_s is not None:
            return "after" if elapsed >= end.after_s - 1e-9 else None
        if end.formed_for_s is not None:
            if not formed:
                self._formed_since = None
            elif self._formed_since is None:
                self._formed_since = t_s
            if self._formed_since is not None and t_s - self._formed_since >= end.formed_for_s - 1e-9:
                return "formed"
        elif end.leader_reaches_ne_m is not None:
            if leader_ne_m is not None and np.all(np.isfinite(leader_ne_m)):
                gap_m = float(np.hypot(*(np.asarray(leader_ne_m[:2]) - end.leader_reaches_ne_m)))
                if gap_m <= end.within_m:
                    return "leader_reached"
        else:
            return None
        assert end.timeout_s is not None
        return "timeout" if elapsed >= end.timeout_s - 1e-9 else None

    def advance(
        self, t_s: float, formed: bool, leader_pos_ned_m: np.ndarray | None = None
    ) -> tuple[list[PhaseEvent], tuple[np.ndarray, np.ndarray, np.ndarray] | None]:
        events: list[PhaseEvent] = []
        if not self._started:
            self._started = True
            events.append(PhaseEvent("phase_started", t_s, {"phase": 0, "name": self.phases[0].name}))
        if self.in_transition:
            tr = self.transitions[self.phase]
            into = tr.into
            elapsed = t_s - self.started_s
            planned_s = tr.plan.duration_s + self.settle_s
            if elapsed < planned_s - 1e-9:
                return events, tr.offsets_at(elapsed)
            if not formed and self.hand_over_timeout_s > 0.0:
                if elapsed < planned_s + self.hand_over_timeout_s - 1e-9:
                    return events, tr.offsets_at(elapsed)  # on the goal: wait for the vehicles
                events.append(
                    PhaseEvent(
                        "transition_timeout", t_s, {"into": into, "waited_s": round(elapsed - planned_s, 3)}
                    )
                )
            self.in_transition, self.phase, self.started_s = False, into, t_s
            self._formed_since = None
            events.append(PhaseEvent("transition_done", t_s, {"into": into, "flown_s": round(elapsed, 3)}))
            events.append(PhaseEvent("phase_started", t_s, {"phase": into, "name": self.phases[into].name}))
            return events, (tr.goal_ned_m, np.zeros_like(tr.goal_ned_m), np.zeros_like(tr.goal_ned_m))
        if self.phase == len(self.phases) - 1:
            return events, None
        why = self._phase_over(t_s, formed, leader_pos_ned_m)
        if why is None:
            return events, None
        self.ended_by.append(why)
        if why == "timeout":
            events.append(
                PhaseEvent("phase_timeout", t_s, {"phase": self.phase, "name": self.phases[self.phase].name})
            )
        tr = self.transitions[self.phase]
        self.in_transition, self.started_s = True, t_s
        events.append(
            PhaseEvent(
                "transition_started",
                t_s,
                {
                    "from": self.phase,
                    "into": tr.into,
                    "name": self.phases[tr.into].name,
                    "ended_by": why,
                    **tr.summary(),
                },
            )
        )
        return events, tr.offsets_at(0.0)
