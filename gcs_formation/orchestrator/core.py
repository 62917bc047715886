"""The synchronous orchestrator core: ``tick(now_s, fleet) -> setpoints``.

No sockets, no clock: the caller passes its monotonic time and the fleet as last heard, in
the mission's shared NED frame. The core runs the mission's law at its own sample time
(catching up when ticks are slower than the law), flies a scripted fleet leader or a
virtual leader, saturates every setpoint to the vehicles' limits (Pi of laws.md D3) and
records what it saw and sent, for the same metrics as ``simulate``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any, cast

import numpy as np

from gcs_formation.comm import link_status
from gcs_formation.evaluation import law_metrics
from gcs_formation.laws import build_law
from gcs_formation.laws.base import FormationLaw, LawInput, LawOutput, LeaderSample, Recording
from gcs_formation.laws.succession import reformed_mission
from gcs_formation.leader import ScriptedLeader, VirtualLeader
from gcs_formation.metrics import core_metrics
from gcs_formation.mission.schema import Mission
from gcs_formation.models import velocity_lag_s
from gcs_formation.recording import RecordingBuilder, run_metrics
from gcs_formation.safety import SetpointShaper


@dataclass(frozen=True)
class FleetObservation:
    """The fleet as last heard, rows in mission vehicle order.

    ``pos_ned_m``/``vel_ned_m_s`` (n, 3) are in the mission frame; ``age_s`` (n,) is how old
    each vehicle's latest position report is [s] (inf if never heard).
    """

    pos_ned_m: np.ndarray
    vel_ned_m_s: np.ndarray
    age_s: np.ndarray

    def at(self, dt_s: float) -> FleetObservation:
        """The same fleet predicted ``dt_s`` later (constant velocity; ``dt_s`` <= 0 when a
        law sample that fell due before now is caught up): the law sees positions of the
        sample's own time, not of the tick's, which at 12 m/s and a 10 ms law period is
        up to 0.12 m."""
        if dt_s == 0.0:
            return self
        return FleetObservation(self.pos_ned_m + self.vel_ned_m_s * dt_s, self.vel_ned_m_s, self.age_s - dt_s)


@dataclass(frozen=True)
class FleetSetpoints:
    """One tick's setpoints as arrays, for the batch send path.

    ``rows`` (m,) are mission rows commanded; ``vel_ned_m_s`` (m, 3) [m/s];
    ``accel_ff_ned_m_s2`` (m, 3) [m/s^2] with NaN rows where none is sent (or None);
    ``yaw_rad`` (m,) [rad], NaN = not sent (or None).
    """

    rows: np.ndarray
    vel_ned_m_s: np.ndarray
    accel_ff_ned_m_s2: np.ndarray | None
    yaw_rad: np.ndarray | None


@dataclass(frozen=True)
class VelocitySetpoint:
    """A NED velocity setpoint [m/s] with optional acceleration feed-forward [m/s^2] and
    yaw [rad from North toward East] for one vehicle."""

    vehicle_id: int
    vel_ned_m_s: tuple[float, float, float]
    accel_ff_ned_m_s2: tuple[float, float, float] | None = None
    yaw_rad: float | None = None


@dataclass(frozen=True)
class LawEpoch:
    """A stretch of the formation flown by one law: the mission's own, or the one the
    survivors fly after a re-formation (:meth:`FormationController.reform`).

    ``rows`` (m,) are the controller's (full mission) rows the law's rows stand for, in the
    law's row order; ``t_start_s`` the mission time of its first law sample [s];
    ``first_sample`` that sample's index in the controller's recording.
    """

    mission: Mission
    law: FormationLaw
    rows: np.ndarray
    leader_id: int | None
    t_start_s: float
    first_sample: int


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
    """

    def __init__(
        self,
        mission: Mission,
        *,
        law: FormationLaw | None = None,
        link_timeout_s: float = 1.0,
        max_catchup_s: float = 1.0,
        setpoint_hold_s: float | None = None,
    ) -> None:
        self.mission = mission
        self.law = law or build_law(mission)
        self.ids = mission.vehicle_ids
        self.n = len(self.ids)
        self.period_s = mission.timing.law_period_s
        self.link_timeout_s = link_timeout_s
        self.max_catchup_samples = max(1, round(max_catchup_s / self.period_s))
        self.shaper = SetpointShaper(mission, hold_s=setpoint_hold_s)
        self.leader_row: int | None = None
        self.scripted: ScriptedLeader | None = None
        self.virtual: VirtualLeader | None = None
        if mission.leader.vehicle_id is not None:
            self.leader_row = self.ids.index(mission.leader.vehicle_id)
            if not mission.leader.external:  # an external leader is observed, never commanded
                assert mission.leader.profile is not None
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
        #: the laws flown so far, the current one last (more than one after a promotion)
        self.epochs: list[LawEpoch] = [
            LawEpoch(mission, self.law, np.arange(self.n), mission.leader.vehicle_id, 0.0, 0)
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
        return LeaderSample(fleet.pos_ned_m[r], fleet.vel_ned_m_s[r], accel)

    def carry_on_with_virtual_leader(self, pos_ned_m: np.ndarray, vel_ned_m_s: np.ndarray) -> None:
        """Replace the (lost) fleet leader by a virtual one computed here: it starts from
        the leader's last known state and flies the leader's scripted profile as a perfect
        vehicle; the followers see it as the leader, always heard."""
        if self.scripted is None or self.leader_row is None:
            raise ValueError("a virtual stand-in needs a scripted fleet leader")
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

    def _with_stand_in(self, t_s: float, fleet: FleetObservation) -> FleetObservation:
        assert self._stand_in is not None and self.scripted is not None and self.leader_row is not None
        p, v = self._stand_in
        r = self.leader_row
        pos, vel, age = fleet.pos_ned_m.copy(), fleet.vel_ned_m_s.copy(), fleet.age_s.copy()
        pos[r], vel[r], age[r] = p, v, 0.0
        command = self.scripted.command(t_s, p, v)
        self._stand_in = (p + command * self.period_s, command)
        return FleetObservation(pos, vel, age)

    def _law_sample(self, t_s: float, fleet: FleetObservation) -> tuple[LawOutput, np.ndarray]:
        real = fleet  # what the shaper protects: the lost leader where it really is
        if self._stand_in is not None:
            fleet = self._with_stand_in(t_s, fleet)
        leader = self._leader_sample(t_s, fleet)
        epoch = self.epochs[-1]
        rows = epoch.rows
        whole = rows.size == self.n  # the mission's own law (rows 0..n-1): no copies
        pos = fleet.pos_ned_m if whole else fleet.pos_ned_m[rows]
        vel = fleet.vel_ned_m_s if whole else fleet.vel_ned_m_s[rows]
        heard = (fleet.age_s if whole else fleet.age_s[rows]) <= self.link_timeout_s
        leader_up, neighbor_up = link_status(epoch.mission, t_s)
        neighbor_up = neighbor_up & heard[None, :]
        if self.leader_row is not None:
            leader_up = leader_up & bool(fleet.age_s[self.leader_row] <= self.link_timeout_s)
        out = self.law.step(
            LawInput(
                t_s=t_s,
                pos_ned_m=pos,
                vel_ned_m_s=vel,
                leader=leader,
                leader_link_up=leader_up,
                neighbor_link_up=neighbor_up,
                relative_measurement=self.law.relative_measurement(pos, leader.pos_ned_m),
            )
        )
        if not whole:
            out = _scatter(out, rows, self.n)
        command = self._with_leader(t_s, out.vel_sp_ned_m_s, fleet, out.accel_ff_ned_m_s2, real)
        self.recorder.append(
            t_s,
            fleet.pos_ned_m,
            fleet.vel_ned_m_s,
            command,
            leader.pos_ned_m,
            leader.vel_ned_m_s,
            out.diagnostics,
        )
        if self.virtual is not None:
            self.virtual.advance(self.period_s)
        return out, command

    def _with_leader(
        self,
        t_s: float,
        vel_sp: np.ndarray,
        fleet: FleetObservation,
        accel_ff: np.ndarray | None = None,
        real: FleetObservation | None = None,
    ) -> np.ndarray:
        """The law's setpoints plus the scripted leader's (from ``fleet``, which has a
        virtual stand-in in the leader's row), shaped against the ``real`` fleet."""
        command = np.array(vel_sp, dtype=float)
        if self.scripted is not None and self.leader_row is not None:
            r = self.leader_row
            command[r] = self.scripted.command(t_s, fleet.pos_ned_m[r], fleet.vel_ned_m_s[r])
        real = real or fleet
        return self.shaper.shape(real.pos_ned_m, command, self.commanded_rows, real.vel_ned_m_s, accel_ff)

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
            t_k = self.next_sample * self.period_s
            self._last, self._command = self._law_sample(t_k, fleet.at(t_k - t))
            self.next_sample += 1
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
        yaw = self._last.yaw_rad
        if yaw is not None:
            yaw = np.asarray(yaw, dtype=float)[rows]
        return FleetSetpoints(rows, self._command[rows], accel, yaw)

    def formation_error_m(
        self,
        t_s: np.ndarray,
        pos_ned_m: np.ndarray,
        vel_ned_m_s: np.ndarray,
        leader_pos_ned_m: np.ndarray | None = None,
        leader_vel_ned_m_s: np.ndarray | None = None,
    ) -> np.ndarray:
        """Formation error (K, n) [m] of states (K, n, 3) at mission times (K,), each sample
        measured by the law of its epoch (NaN for a vehicle outside that epoch's
        formation). Leader states (K, 3) default to each epoch's leader row of the states
        (for true states; the recording has the leader as the law saw it)."""
        t = np.asarray(t_s, dtype=float)
        if len(self.epochs) == 1 and leader_pos_ned_m is not None:
            assert leader_vel_ned_m_s is not None
            return self.law.formation_error_m(t, pos_ned_m, vel_ned_m_s, leader_pos_ned_m, leader_vel_ned_m_s)
        err = np.full(np.shape(pos_ned_m)[:2], np.nan)
        ends = [e.t_start_s for e in self.epochs[1:]] + [math.inf]
        for k, (epoch, end) in enumerate(zip(self.epochs, ends, strict=True)):
            start = -math.inf if k == 0 else epoch.t_start_s
            sel = np.flatnonzero((t >= start - 1e-9) & (t < end - 1e-9))
            if sel.size == 0:
                continue
            if leader_pos_ned_m is None or leader_vel_ned_m_s is None:
                if epoch.leader_id is None:
                    raise ValueError("a virtual leader's states must be given")
                r = self.ids.index(epoch.leader_id)
                lead_pos, lead_vel = pos_ned_m[sel, r], vel_ned_m_s[sel, r]
            else:
                lead_pos, lead_vel = leader_pos_ned_m[sel], leader_vel_ned_m_s[sel]
            err[np.ix_(sel, epoch.rows)] = epoch.law.formation_error_m(
                t[sel], pos_ned_m[sel][:, epoch.rows], vel_ned_m_s[sel][:, epoch.rows], lead_pos, lead_vel
            )
        return err

    def recording(self) -> Recording:
        """What the law(s) saw and sent, one row per law sample run, in mission rows."""
        return self.recorder.build(self.law, formation_error=self.formation_error_m)

    def metrics(self) -> dict[str, Any]:
        """metrics.json's formation part (as ``simulate`` writes it). After a promotion,
        ``law_metrics`` are the mission law's on its own stretch, and ``epochs`` has each
        law's core and own metrics on its stretch and vehicles."""
        rec = self.recording()
        first_law = self.epochs[0].law
        metrics = run_metrics(rec, self.mission, first_law)
        if len(self.epochs) > 1:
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
        rec = rec or self.recording()
        bounds = [e.first_sample for e in self.epochs] + [rec.t_s.size]
        out = []
        for epoch, a, b in zip(self.epochs, bounds[:-1], bounds[1:], strict=True):
            if b <= a:
                continue
            rows = epoch.rows
            local_followers = np.array(
                [k for k, r in enumerate(rows.tolist()) if self.ids[r] != epoch.leader_id], dtype=int
            )
            if len(self.epochs) == 1:
                local_followers = rec.follower_rows

            def cut(a_: np.ndarray, rows_: np.ndarray = rows, lo: int = a, hi: int = b) -> np.ndarray:
                return a_[lo:hi][:, rows_] if a_.ndim >= 2 and a_.shape[1] == self.n else a_[lo:hi]

            out.append(
                (
                    epoch,
                    replace(
                        rec,
                        vehicle_ids=tuple(self.ids[r] for r in rows.tolist()),
                        follower_rows=local_followers,
                        t_s=rec.t_s[a:b],
                        pos_ned_m=cut(rec.pos_ned_m),
                        vel_ned_m_s=cut(rec.vel_ned_m_s),
                        vel_sp_ned_m_s=cut(rec.vel_sp_ned_m_s),
                        leader_pos_ned_m=rec.leader_pos_ned_m[a:b],
                        leader_vel_ned_m_s=rec.leader_vel_ned_m_s[a:b],
                        formation_error_m=cut(rec.formation_error_m),
                        diagnostics={k: cut(v) for k, v in rec.diagnostics.items()},
                    ),
                )
            )
        return out


def _scatter(out: LawOutput, rows: np.ndarray, n: int) -> LawOutput:
    """A law's output on rows ``rows`` (m of them) as mission rows (n): the rows outside
    filled with NaN (False / -1 for boolean / integer diagnostics)."""

    def full(a: np.ndarray | None) -> np.ndarray | None:
        if a is None:
            return None
        a = np.asarray(a)
        if a.ndim == 0 or a.shape[0] != rows.size:
            return a  # not per row
        fill = False if a.dtype == bool else (-1 if np.issubdtype(a.dtype, np.integer) else np.nan)
        b = np.full((n, *a.shape[1:]), fill, dtype=a.dtype)
        b[rows] = a
        return b

    vel = full(out.vel_sp_ned_m_s)
    assert vel is not None
    diagnostics = {k: cast("np.ndarray", full(v)) for k, v in out.diagnostics.items()}  # arrays stay arrays
    return LawOutput(vel, full(out.accel_ff_ned_m_s2), full(out.yaw_rad), diagnostics)
