"""The synchronous orchestrator core: ``tick(now_s, fleet) -> setpoints``.

No sockets, no clock: the caller passes its monotonic time and the fleet as last heard, in
the mission's shared NED frame. The core runs the mission's law at its own sample time
(catching up when ticks are slower than the law), flies a scripted fleet leader or a
virtual leader, saturates every setpoint to the vehicles' limits (Pi of laws.md D3) and
records what it saw and sent. It is the one law-sample engine: ``fly`` ticks it with
telemetry, ``simulate`` runs it sample by sample (:meth:`FormationController.run_law_sample`)
on the vehicle models' true states, measured through :mod:`~gcs_formation.orchestrator.sensing`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, cast

import numpy as np

from gcs_formation.comm import link_status
from gcs_formation.errors import SimulationError
from gcs_formation.evaluation import law_metrics
from gcs_formation.laws import build_law
from gcs_formation.laws.base import FormationLaw, LawInput, LawOutput, LeaderSample, PhaseLaw, Recording
from gcs_formation.laws.succession import reformed_mission
from gcs_formation.leader import ScriptedLeader, VirtualLeader
from gcs_formation.metrics import core_metrics
from gcs_formation.mission.schema import Mission
from gcs_formation.models import velocity_lag_s
from gcs_formation.orchestrator.epochs import LawEpoch, cut_epochs, epochs_formation_error_m, scatter_output
from gcs_formation.orchestrator.phasing import PhaseRun
from gcs_formation.orchestrator.sensing import FleetObservation, Observed, Sensing
from gcs_formation.recording import RecordingBuilder, run_metrics
from gcs_formation.safety import SetpointShaper

__all__ = [
    "FleetObservation",
    "FleetSetpoints",
    "FormationController",
    "LawEpoch",
    "VelocitySetpoint",
]


#: How hard an external leader's virtual stand-in brakes to a hover [m/s^2]: gentle, so the
#: followers (3 m/s saturated DES, multirotor limits) slow down with it in formation.
STAND_IN_BRAKE_M_S2 = 0.5


def _heading(fleet: FleetObservation, row: int) -> tuple[float, float]:
    """Row ``row``'s heading [rad] and its rate [rad/s] in ``fleet`` (NaN, 0: not known)."""
    if fleet.yaw_rad is None:
        return math.nan, 0.0
    rate = 0.0 if fleet.yaw_rate_rad_s is None else float(fleet.yaw_rate_rad_s[row])
    return float(fleet.yaw_rad[row]), rate


@dataclass(frozen=True)
class FleetSetpoints:
    """One tick's setpoints as arrays, for the batch send path.

    ``rows`` (m,) are mission rows commanded; ``vel_ned_m_s`` (m, 3) [m/s];
    ``accel_ff_ned_m_s2`` (m, 3) [m/s^2] with NaN rows where none is sent (or None);
    ``yaw_rad`` (m,) [rad], NaN = not sent (or None); ``shielded`` (m,) True where the
    separation shield changed the setpoint (sent as a velocity only: no feed-forward, no
    position target), or None without a shield.
    """

    rows: np.ndarray
    vel_ned_m_s: np.ndarray
    accel_ff_ned_m_s2: np.ndarray | None
    yaw_rad: np.ndarray | None
    shielded: np.ndarray | None = None


@dataclass(frozen=True)
class VelocitySetpoint:
    """A NED velocity setpoint [m/s] with optional acceleration feed-forward [m/s^2] and
    yaw [rad from North toward East] for one vehicle."""

    vehicle_id: int
    vel_ned_m_s: tuple[float, float, float]
    accel_ff_ned_m_s2: tuple[float, float, float] | None = None
    yaw_rad: float | None = None


class FormationController:
    """Runs one mission's law against observed vehicles.

    Args:
        mission: the validated mission.
        link_timeout_s: a vehicle whose report is older than this counts as not heard
            (its data link is down for the law's purposes: DES predicts the leader).
        max_catchup_s: law samples run in one tick span at most this much mission time
            (each sees the fleet predicted to its own time, so a short hiccup of the loop is
            smoothed over, not a jump in the law's input); beyond that the law time jumps
            ahead and :attr:`skipped_law_samples` counts what was dropped.
        setpoint_hold_s: how long each setpoint is held on the wire (the stream period
            when it exceeds the law period): what the separation shield certifies.
        sensing: how the law measures the fleet it is given (default :class:`Observed`:
            as given). The recording and the scripted leader's own command use the fleet
            as given (the truth offline); the law and the shaper see the measurement.
        leader_step_s: the virtual leader is integrated in steps of this [s] (the models'
            integration step offline); None: one step per law period.
        script_external_leader: fly an external leader's profile as if it were scripted
            (offline, the profile stands in for the pilot); else it is only observed.
        refuse_non_finite: raise :class:`SimulationError` when a law sample's setpoints
            (the law's and the scripted leader's, before the safety layer) are not finite.
        sends_feedforward, position_loop_m_s: how the setpoints go out (``fly``): the
            law's feed-forward beside them, and a position target whose loop adds at most
            this velocity [m/s]; what the shield certifies (:class:`SetpointShaper`).
    """

    def __init__(
        self,
        mission: Mission,
        *,
        law: FormationLaw | None = None,
        link_timeout_s: float = 1.0,
        max_catchup_s: float = 1.0,
        setpoint_hold_s: float | None = None,
        sensing: Sensing | None = None,
        leader_step_s: float | None = None,
        script_external_leader: bool = False,
        refuse_non_finite: bool = False,
        sends_feedforward: bool = False,
        position_loop_m_s: np.ndarray | float | None = None,
    ) -> None:
        self.mission = mission
        self.law = law or build_law(mission.phase_mission(0) if mission.phases else mission)
        #: the mission's phases (schema v2), None for a one-phase mission
        self.phases = PhaseRun(mission, cast(PhaseLaw, self.law)) if mission.phases else None
        self.ids = mission.vehicle_ids
        self.n = len(self.ids)
        self.period_s = mission.timing.law_period_s
        self.link_timeout_s = link_timeout_s
        self.max_catchup_samples = max(1, round(max_catchup_s / self.period_s))
        self.shaper = SetpointShaper(
            mission,
            hold_s=setpoint_hold_s,
            sends_feedforward=sends_feedforward,
            position_loop_m_s=position_loop_m_s,
        )
        self.sensing: Sensing = sensing or Observed()
        self.leader_step_s = leader_step_s or self.period_s
        self._leader_steps = max(1, round(self.period_s / self.leader_step_s))
        self.refuse_non_finite = refuse_non_finite
        self.leader_row: int | None = None
        self.scripted: ScriptedLeader | None = None
        self.virtual: VirtualLeader | None = None
        if mission.leader.vehicle_id is not None:
            self.leader_row = self.ids.index(mission.leader.vehicle_id)
            # an external leader is observed, never commanded (but offline, where its profile
            # stands in for the pilot)
            if mission.leader.profile is not None and (not mission.leader.external or script_external_leader):
                lag = velocity_lag_s(mission.vehicles[self.leader_row])
                self.scripted = ScriptedLeader(mission.leader.profile, np.where(lag > 0, lag, self.period_s))
        else:
            assert mission.leader.virtual is not None
            self.virtual = VirtualLeader(mission.leader.virtual)
        self.commanded_rows = np.array(
            [r for r in range(self.n) if r != self.leader_row or self.scripted is not None], dtype=int
        )
        follower_rows = np.array([r for r in range(self.n) if r != self.leader_row], dtype=int)
        self.recorder = RecordingBuilder(self.ids, follower_rows)
        self.t0_s: float | None = None
        self.next_sample = 0
        self.skipped_law_samples = 0
        self._last: LawOutput | None = None
        self._command = np.zeros((self.n, 3))
        #: (position, velocity) of a virtual stand-in for a lost fleet leader, mission frame
        self._stand_in: tuple[np.ndarray, np.ndarray] | None = None
        #: law samples flown on a predicted external leader (its data lost) [mission s]
        self.leader_predicted_t_s: list[float] = []
        #: the laws flown so far, the current one last (more than one after a promotion)
        self.epochs: list[LawEpoch] = [
            LawEpoch(mission, self.law, np.arange(self.n), mission.leader.vehicle_id, 0.0, 0)
            if self.phases is None
            else self.phases.first_epoch(mission.leader.vehicle_id, self.n)
        ]

    # ------------------------------------------------------------------ time

    def start(self, now_s: float) -> None:
        """Mission time 0 is ``now_s``."""
        self.t0_s = now_s
        self.next_sample = 0

    def mission_time_s(self, now_s: float) -> float:
        if self.t0_s is None:
            raise RuntimeError("start() the controller first")
        return now_s - self.t0_s

    @property
    def finished(self) -> bool:
        """All law samples of the mission's duration have run."""
        return self.next_sample * self.period_s > self.mission.timing.duration_s + 1e-9

    # ------------------------------------------------------------------ tick

    def _leader_sample(self, t_s: float, fleet: FleetObservation) -> LeaderSample:
        if self.virtual is not None:
            return self.virtual.sample()
        assert self.leader_row is not None
        r = self.leader_row
        accel = self.scripted.input_accel_ned_m_s2(t_s) if self.scripted else np.zeros(3)
        return LeaderSample(fleet.pos_ned_m[r], fleet.vel_ned_m_s[r], accel, *_heading(fleet, r))

    def carry_on_with_virtual_leader(self, pos_ned_m: np.ndarray, vel_ned_m_s: np.ndarray) -> None:
        """Replace the (lost) fleet leader by a virtual one computed here: it starts from
        the leader's last known (or predicted) state and flies the leader's scripted profile
        as a perfect vehicle; an external leader's stand-in, with no plan to fly, brakes
        along its path to a hover at :data:`STAND_IN_BRAKE_M_S2`. The followers see it as
        the leader, always heard."""
        if self.leader_row is None or (self.scripted is None and not self.mission.leader.external):
            raise ValueError("a virtual stand-in needs a fleet leader, scripted or external")
        self._stand_in = (np.array(pos_ned_m, dtype=float), np.array(vel_ned_m_s, dtype=float))

    @property
    def leader_is_virtual_stand_in(self) -> bool:
        return self._stand_in is not None

    @property
    def leader_id(self) -> int | None:
        """The fleet leader flown now (another vehicle after a promotion; None: virtual)."""
        return self.epochs[-1].leader_id

    def take_out_of_formation(self, vehicle_id: int) -> None:
        """``vehicle_id`` is no longer commanded (a failsafe holds or lands it): from now on
        the shaper treats it as an obstacle flying its measured velocity, not as a vehicle
        that will follow the setpoints the law still computes for it."""
        row = self.ids.index(vehicle_id)
        self.commanded_rows = self.commanded_rows[self.commanded_rows != row]

    def reform(self, leader_id: int, lost_ids: Sequence[int], fleet: FleetObservation) -> LawEpoch:
        """The survivors (the fleet minus ``lost_ids``) fly the formation re-derived among
        themselves behind ``leader_id`` (:func:`reformed_mission`), from the next law sample
        on: a promotion when ``leader_id`` is not the current leader (it then flies the old
        leader's scripted plan from where it is). ``fleet`` is the fleet now (mission frame).

        Raises:
            ValueError: no scripted fleet leader, or no formation would be left.
        """
        current = self.epochs[-1]
        if self.scripted is None or current.leader_id is None:
            raise ValueError("re-forming needs a scripted fleet leader")
        rows_now = np.array([self.ids.index(v) for v in current.mission.vehicle_ids], dtype=int)
        derived = reformed_mission(
            current.mission,
            leader_id,
            lost_ids,
            fleet.pos_ned_m[rows_now],
            fleet.vel_ned_m_s[rows_now],
            self.scripted.next_waypoint,
        )
        law = build_law(derived)
        rows = np.array([self.ids.index(v) for v in derived.vehicle_ids], dtype=int)
        epoch = LawEpoch(derived, law, rows, leader_id, self.next_sample * self.period_s, len(self.recorder))
        self.epochs.append(epoch)
        self.law = law
        if leader_id != current.leader_id:
            self.leader_row = new_row = self.ids.index(leader_id)
            assert derived.leader.profile is not None
            lag = velocity_lag_s(self.mission.vehicles[new_row])
            self.scripted = ScriptedLeader(derived.leader.profile, np.where(lag > 0, lag, self.period_s))
            self._stand_in = None
        self.commanded_rows = rows.copy()  # the leader on its profile; the lost are obstacles
        return epoch

    def _stand_in_state(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """The virtual stand-in's (position, velocity) at ``t_s``; it then flies the
        scripted command for one law period, as a perfect vehicle."""
        assert self._stand_in is not None
        p, v = self._stand_in
        if self.scripted is None:  # an external leader's: brake to a hover, straight on
            speed = float(np.linalg.norm(v))
            slower = max(speed - STAND_IN_BRAKE_M_S2 * self.period_s, 0.0)
            v_next = v * (slower / speed) if speed > 0.0 else v
            self._stand_in = (p + 0.5 * (v + v_next) * self.period_s, v_next)
            return p, v
        command = self.scripted.command(t_s, p, v)
        self._stand_in = (p + command * self.period_s, command)
        return p, v

    def _with_stand_in(
        self, fleet: FleetObservation, pos_ned_m: np.ndarray, vel_ned_m_s: np.ndarray
    ) -> FleetObservation:
        assert self.leader_row is not None
        r = self.leader_row
        pos, vel, age = fleet.pos_ned_m.copy(), fleet.vel_ned_m_s.copy(), fleet.age_s.copy()
        pos[r], vel[r], age[r] = pos_ned_m, vel_ned_m_s, 0.0
        yaw = fleet.yaw_rad
        if yaw is not None:  # the stand-in reports no heading: its course stands for it
            yaw = yaw.copy()
            yaw[r] = np.nan
        return FleetObservation(pos, vel, age, yaw, fleet.yaw_rate_rad_s)

    def run_law_sample(self, fleet: FleetObservation, *, sent: bool = True) -> tuple[LawOutput, np.ndarray]:
        """Run the next law sample (mission time ``next_sample * law_period_s``) on ``fleet``
        as of that time, whatever the clock (``simulate``'s step; ``tick`` calls it for each
        sample due). Returns the law's output in mission rows and the shaped setpoints
        (n, 3) [m/s] of every row (those outside :attr:`commanded_rows` are not sent).
        ``sent`` False: a later sample of the same tick supersedes it before anything is
        sent, so the shield does not certify it (the limits still apply)."""
        t_k = self.next_sample * self.period_s
        self._last, self._command = self._law_sample(t_k, fleet, sent)
        self.next_sample += 1
        return self._last, self._command

    def _law_sample(
        self, t_s: float, fleet: FleetObservation, sent: bool = True
    ) -> tuple[LawOutput, np.ndarray]:
        measured = self.sensing.states(fleet)
        real = measured  # what the shaper protects: a lost leader where it really is
        if self._stand_in is not None:
            p, v = self._stand_in_state(t_s)
            exact = measured is fleet
            fleet = self._with_stand_in(fleet, p, v)
            measured = fleet if exact else self._with_stand_in(measured, p, v)
        leader = self._leader_sample(t_s, fleet)  # the truth: recorded
        seen = leader  # the law's: a fleet leader as measured, with its scripted input
        if measured is not fleet and self.leader_row is not None:
            r = self.leader_row
            seen = LeaderSample(
                measured.pos_ned_m[r], measured.vel_ned_m_s[r], leader.accel_ned_m_s2, *_heading(measured, r)
            )
        if self.phases is not None:  # may move the law's slots, start a phase or transition
            started = self.phases.before_sample(t_s, measured, seen, self.epochs[-1], len(self.recorder))
            if started is not None:
                self.epochs.append(started)
            self.law = self.phases.law  # a phase may fly another law
        epoch = self.epochs[-1]
        rows = epoch.rows
        whole = rows.size == self.n  # the mission's own law (rows 0..n-1): no copies
        relative = self.sensing.relative(
            self.law.relative_measurement(
                fleet.pos_ned_m if whole else fleet.pos_ned_m[rows], leader.pos_ned_m
            )
        )
        if self._leader_only_predicted(measured):
            self.leader_predicted_t_s.append(t_s)
            if relative is not None:
                # our "camera" is the leader's own telemetry: with it lost, there is no
                # measurement, and a prediction must not be filtered as one (the law coasts)
                relative = np.full_like(relative, np.nan)
        heard = (measured.age_s if whole else measured.age_s[rows]) <= self.link_timeout_s
        leader_up, neighbor_up = link_status(epoch.mission, t_s)
        neighbor_up = neighbor_up & heard[None, :]
        if self.leader_row is not None:
            leader_up = leader_up & bool(measured.age_s[self.leader_row] <= self.link_timeout_s)
        out = self.law.step(
            LawInput(
                t_s=t_s,
                pos_ned_m=measured.pos_ned_m if whole else measured.pos_ned_m[rows],
                vel_ned_m_s=measured.vel_ned_m_s if whole else measured.vel_ned_m_s[rows],
                leader=seen,
                leader_link_up=leader_up,
                neighbor_link_up=neighbor_up,
                relative_measurement=relative,
            )
        )
        if not whole:
            out = scatter_output(out, rows, self.n)
        command = self._with_leader(t_s, out.vel_sp_ned_m_s, fleet, out.accel_ff_ned_m_s2, real, sent)
        self.recorder.append(
            t_s,
            fleet.pos_ned_m,
            fleet.vel_ned_m_s,
            command,
            leader.pos_ned_m,
            leader.vel_ned_m_s,
            out.diagnostics,
            leader.yaw_rad,
        )
        if self.virtual is not None:
            for _ in range(self._leader_steps):
                self.virtual.advance(self.leader_step_s)
        return out, command

    def leader_predicted_metrics(self, rec: Recording) -> dict[str, Any]:
        """While an external leader's data was lost: how long [s], in which windows
        [mission s], and the largest formation error then - *estimated*, against the
        predicted leader, not measured (what the vehicles really did shows when the data
        comes back)."""
        t = np.asarray(self.leader_predicted_t_s)
        windows: list[list[float]] = []
        for k, t_k in enumerate(t):
            if k and t_k - t[k - 1] <= 1.5 * self.period_s:
                windows[-1][1] = float(t_k)
            else:
                windows.append([float(t_k), float(t_k)])
        during = np.isin(rec.t_s, t)
        err = rec.formation_error_m[during][:, rec.follower_rows]
        return {
            "seconds": round(t.size * self.period_s, 6),
            "windows_s": windows,
            "formation_error_estimated_max_m": float(np.nanmax(err)) if err.size else None,
        }

    def _leader_only_predicted(self, measured: FleetObservation) -> bool:
        """True while an observed-only (external) fleet leader's reports are older than the
        link timeout: its state in ``measured`` is then our prediction, not a measurement."""
        return (
            self.leader_row is not None
            and self.scripted is None
            and self._stand_in is None
            and bool(measured.age_s[self.leader_row] > self.link_timeout_s)
        )

    def _with_leader(
        self,
        t_s: float,
        vel_sp: np.ndarray,
        fleet: FleetObservation,
        accel_ff: np.ndarray | None = None,
        real: FleetObservation | None = None,
        sent: bool = True,
    ) -> np.ndarray:
        """The law's setpoints plus the scripted leader's (from ``fleet``, the fleet as
        given, with a virtual stand-in in the leader's row), shaped against the ``real``
        (measured, no stand-in) fleet."""
        command = np.array(vel_sp, dtype=float)
        if self.scripted is not None and self.leader_row is not None:
            r = self.leader_row
            command[r] = self.scripted.command(t_s, fleet.pos_ned_m[r], fleet.vel_ned_m_s[r])
        if self.refuse_non_finite and not np.isfinite(command).all():
            raise SimulationError(
                f"{self.mission.name}: law produced a non-finite setpoint at t = {t_s:.3f} s"
            )
        real = real or fleet
        age = None
        if sent and self.shaper.separation is not None:  # only the shield reads it
            # A report is extrapolated over its age up to the link timeout, dead-reckoned
            # through the lag beyond (no constant-velocity error there): the shield charges the first.
            age = np.clip(np.nan_to_num(real.age_s, nan=0.0, posinf=0.0), 0.0, self.link_timeout_s)
        return self.shaper.shape(
            real.pos_ned_m, command, self.commanded_rows, real.vel_ned_m_s, accel_ff, certify=sent, age_s=age
        )

    def tick(self, now_s: float, fleet: FleetObservation) -> list[VelocitySetpoint]:
        """Run every law sample due by ``now_s`` and return the setpoints to stream now.

        The setpoints repeat the last law sample's output between law samples (zero-order
        hold, as in ``simulate``; the autopilots need >= 10 Hz).
        """
        arrays = self.tick_arrays(now_s, fleet)
        if arrays is None:
            return []
        out = []
        accel, yaw = arrays.accel_ff_ned_m_s2, arrays.yaw_rad
        for k, r in enumerate(arrays.rows.tolist()):
            has_ff = accel is not None and bool(np.isfinite(accel[k]).any())
            ff = (
                cast("tuple[float, float, float]", tuple(float(x) for x in accel[k]))
                if has_ff and accel is not None  # has_ff implies accel is not None
                else None
            )
            y = None if yaw is None or not np.isfinite(yaw[k]) else float(yaw[k])
            v = arrays.vel_ned_m_s[k]
            out.append(VelocitySetpoint(self.ids[r], (float(v[0]), float(v[1]), float(v[2])), ff, y))
        return out

    def tick_arrays(self, now_s: float, fleet: FleetObservation) -> FleetSetpoints | None:
        """:meth:`tick` as arrays (no per-vehicle objects: the hot path of ``fly``); None
        before the first law sample."""
        t = self.mission_time_s(now_s)
        ran = 0
        while self.next_sample * self.period_s <= t + 1e-9 and not self.finished:
            if ran == self.max_catchup_samples:
                behind = math.floor(t / self.period_s + 1e-9) + 1 - self.next_sample
                if behind > 0:
                    self.skipped_law_samples += behind
                    self.next_sample += behind
                    if self.virtual is not None:
                        self.virtual.advance(behind * self.period_s)
                break
            # only the tick's last sample is sent (and held): the shield certifies that one,
            # from the setpoint flown before it (the ones in between never reach a vehicle)
            after = (self.next_sample + 1) * self.period_s
            sent = (
                after > t + 1e-9
                or after > self.mission.timing.duration_s + 1e-9
                or ran + 1 == self.max_catchup_samples
            )
            self.run_law_sample(fleet.at(self.next_sample * self.period_s - t), sent=sent)
            ran += 1
        if self._last is None:
            return None
        rows = self.commanded_rows
        # folded into the velocity setpoint by the shaper (as in simulate), or sent separately
        accel = None if self.shaper.folds_feedforward else self._last.accel_ff_ned_m_s2
        if accel is not None:
            accel = np.array(accel[rows], dtype=float)
            if self.leader_row is not None:
                accel[rows == self.leader_row] = np.nan  # the scripted leader flies no law ff
        shielded = None
        if self.shaper.separation is not None:
            shielded = self.shaper.changed_rows[rows]
            if accel is not None and shielded.any():
                accel[shielded] = np.nan  # its certified velocity only
        yaw = self._last.yaw_rad
        if yaw is not None:
            yaw = np.asarray(yaw, dtype=float)[rows]
        return FleetSetpoints(rows, self._command[rows], accel, yaw, shielded)

    def formation_error_m(
        self,
        t_s: np.ndarray,
        pos_ned_m: np.ndarray,
        vel_ned_m_s: np.ndarray,
        leader_pos_ned_m: np.ndarray | None = None,
        leader_vel_ned_m_s: np.ndarray | None = None,
        leader_yaw_rad: np.ndarray | None = None,
    ) -> np.ndarray:
        """Formation error (K, n) [m] of states (K, n, 3) at mission times (K,), each sample
        measured by the law of its epoch (NaN for a vehicle outside that epoch's
        formation). Leader states (K, 3) default to each epoch's leader row of the states
        (for true states; the recording has the leader as the law saw it); its heading
        (K,) [rad] to none (a heading frame then turns with the course)."""
        t = np.asarray(t_s, dtype=float)
        if len(self.epochs) == 1 and leader_pos_ned_m is not None:
            assert leader_vel_ned_m_s is not None
            law = self.epochs[0].law
            return law.formation_error_m(
                t, pos_ned_m, vel_ned_m_s, leader_pos_ned_m, leader_vel_ned_m_s, leader_yaw_rad
            )
        return epochs_formation_error_m(
            self.epochs,
            self.ids,
            t,
            pos_ned_m,
            vel_ned_m_s,
            leader_pos_ned_m,
            leader_vel_ned_m_s,
            leader_yaw_rad,
        )

    def recording(self) -> Recording:
        """What the law(s) saw and sent, one row per law sample run, in mission rows."""
        return self.recorder.build(self.law, formation_error=self.formation_error_m)

    def metrics(self, rec: Recording | None = None) -> dict[str, Any]:
        """metrics.json's formation part (as ``simulate`` writes it) of ``rec`` (default:
        :meth:`recording`). After a promotion, ``law_metrics`` are the mission law's on its
        own stretch, and ``epochs`` has each law's core and own metrics on its stretch and
        vehicles."""
        rec = rec or self.recording()
        first_law = self.epochs[0].law
        metrics = run_metrics(rec, self.mission, first_law)
        if self.phases is not None:
            metrics["law_metrics"] = law_metrics(first_law, self.epoch_recordings(rec)[0][1])
            metrics["phases"] = self.phases.metrics(rec, self.epochs)
        elif len(self.epochs) > 1:
            epochs = self.epoch_recordings(rec)
            metrics["law_metrics"] = law_metrics(first_law, epochs[0][1])
            tolerance_m = self.mission.timing.formation_tolerance_m
            metrics["epochs"] = [
                {
                    "leader": e.leader_id,
                    "vehicles": list(e.mission.vehicle_ids),
                    "t_start_s": e.t_start_s,
                    **core_metrics(sub, tolerance_m),
                    "law_metrics": law_metrics(e.law, sub),
                }
                for e, sub in epochs
            ]
        return metrics

    def epoch_recordings(self, rec: Recording | None = None) -> list[tuple[LawEpoch, Recording]]:
        """Each epoch's samples in its own rows and follower rows (what its law's metrics
        expect), cut from ``rec`` (default: :meth:`recording`); the first epoch only when
        there was no promotion."""
        return cut_epochs(self.epochs, self.ids, rec or self.recording())
