"""Safety layer over every law's output: pairwise separation, geofence, speed and
acceleration limits (pure math, no clock, no I/O).

Frames and units: positions NED [m] in the mission frame, velocities NED [m/s], setpoint
accelerations [m/s^2], times [s]. One call of :meth:`SetpointShaper.shape` is one law
sample; its setpoints are held for the law period T (zero-order hold).

Order, per sample: law -> geofence -> speed limits (Pi of laws.md D3) -> acceleration
limit (``|s_k - s_k-1| <= a_max T``) -> separation shield -> Pi again. The shield only ever
returns a point between two setpoints that already satisfy the speed and acceleration
limits, so nothing it does leaves them; the final Pi is a round-off guard.
"""

from __future__ import annotations

import numpy as np

from gcs_formation.mission.schema import FirstOrderModelConfig, Mission, PointMass3DOFModelConfig
from gcs_formation.models import VelocityLimits, limits_from_config
from gcs_formation.models.limits import RowLimits, limit_rate
from gcs_formation.safety.backup import shield_lag_s
from gcs_formation.safety.fence import fence_from_config
from gcs_formation.safety.shield import SeparationShield


class SetpointShaper:
    """Law output -> what may be sent (see the module docstring for the order).

    ``simulate`` and the orchestrator both shape through this, once per law sample. State
    between samples: the setpoints applied last (the acceleration limit's reference), the
    braking velocity of the last certificate and each row's shield level (a warm start).
    Counters: ``separation_corrections`` (vehicle-samples the shield changed),
    ``separation_uncertified`` (samples where some pair could not be certified even by
    braking), ``fence_clamps``.

    Acceleration feed-forward: when an acceleration limit is active, or the shield is and
    the caller does not send feed-forward itself (``folds_feedforward``), a law's
    feed-forward is folded into the velocity setpoint with the vehicle's lag,
    ``v_sp + tau a_ff`` (rule S1 of laws.md: what a first-order velocity loop does with
    it), so that the limits and the certificate apply to what is flown; the caller then
    sends no feed-forward. With ``sends_feedforward`` (``fly``) the shield certifies
    ``v_sp + tau a_ff`` as flown while the setpoint and its feed-forward go out as the law
    made them; a row the shield changes (``changed_rows``) gets its certified velocity
    only, no feed-forward and no position target.
    """

    def __init__(
        self,
        mission: Mission,
        *,
        hold_s: float | None = None,
        sends_feedforward: bool = False,
        position_loop_m_s: np.ndarray | float | None = None,
    ) -> None:
        """``hold_s``: how long a shaped setpoint is really held before the next one reaches
        the vehicle [s] (``fly`` streams at 1/stream_rate, so it can be longer than the law
        period called here); the shield certifies that hold. Default: the law period.
        ``sends_feedforward``: the caller sends the law's feed-forward beside the setpoint
        (see the class docstring). ``position_loop_m_s`` (n,) or one for all: the largest
        velocity an autopilot's position loop adds on top of a setpoint [m/s] (its gain
        times the target's leash, :class:`gcs_formation.models.PositionReference`); the
        shield charges it over the hold to rows it leaves unchanged."""
        n = len(mission.vehicles)
        self.limits = VelocityLimits.stack([limits_from_config(v.limits) for v in mission.vehicles])
        self.period_s = mission.timing.law_period_s
        shield_hold_s = max(self.period_s, hold_s or 0.0)
        self.max_accel_m_s2 = np.array(
            [
                np.inf if v.limits.max_accel_m_s2 is None else v.limits.max_accel_m_s2
                for v in mission.vehicles
            ],
            dtype=float,
        )
        self._rate_limited = bool(np.isfinite(self.max_accel_m_s2).any())
        cfg = mission.safety
        self.separation = (
            SeparationShield(
                cfg.separation_m,
                shield_hold_s,
                np.array([shield_lag_s(v) for v in mission.vehicles]).reshape(n, 3),
                self.max_accel_m_s2,
                self.limits,
                np.array([isinstance(v.model, PointMass3DOFModelConfig) for v in mission.vehicles]),
            )
            if cfg.separation_m is not None
            else None
        )
        self.fence = fence_from_config(cfg.geofence)
        #: True when feed-forward is folded into the setpoints (then send none).
        self.folds_feedforward = self._rate_limited or (self.separation is not None and not sends_feedforward)
        #: velocity [m/s] a position loop may add on top of a setpoint (None: no position loop)
        self._loop_m_s = (
            None
            if position_loop_m_s is None
            else np.broadcast_to(np.asarray(position_loop_m_s, dtype=float), (n,)).copy()
        )
        #: path [m] that loop may add over a held setpoint
        self._loop_m = None if self._loop_m_s is None else self._loop_m_s * shield_hold_s
        # Lag that turns a feed-forward into a setpoint offset: the first-order model's
        # tau (the models that ignore feed-forward get 0, so folding changes nothing).
        self._ff_lag = np.array(
            [
                v.model.tau_s if isinstance(v.model, FirstOrderModelConfig) else (0.0, 0.0, 0.0)
                for v in mission.vehicles
            ],
            dtype=float,
        ).reshape(n, 3)
        self.separation_corrections = 0
        self.separation_uncertified = 0
        self.fence_clamps = 0
        self._previous: np.ndarray | None = None
        #: setpoints as flown over the last sample, feed-forward in (the shield's reference)
        self._previous_flown: np.ndarray | None = None
        #: (n,) rows the shield changed in the last sample (sent velocity only)
        self.changed_rows = np.zeros(n, dtype=bool)
        self._c: np.ndarray | None = None
        self._level = np.zeros(n, dtype=int)
        self._row_limits = RowLimits(self.limits)

    def shape(
        self,
        pos_ned_m: np.ndarray,
        command: np.ndarray,
        rows: np.ndarray,
        vel_ned_m_s: np.ndarray | None = None,
        accel_ff_ned_m_s2: np.ndarray | None = None,
        *,
        certify: bool = True,
        age_s: np.ndarray | None = None,
    ) -> np.ndarray:
        """Shape the setpoints of ``rows`` (the vehicles we command) in place and return them.

        ``command`` is (n, 3) NED [m/s]; rows outside ``rows`` (an external leader) are
        obstacles only. ``vel_ned_m_s`` (n, 3) is the measured fleet velocity [m/s];
        without it the vehicles are assumed to fly their previous setpoints.
        ``accel_ff_ned_m_s2`` (n, 3) is the law's feed-forward [m/s^2], folded in when
        ``folds_feedforward``. ``certify`` False: these setpoints are superseded before they
        are sent (``fly`` runs several law samples per stream tick and sends the last), so the
        limits apply but the shield neither certifies them nor takes them as flown.
        ``age_s`` (n,) [s]: how old each row's state is, a report extrapolated at constant
        velocity (``fly``; None or 0: exact, as ``simulate``'s models); the shield charges what the
        vehicle may have done meanwhile (:meth:`SeparationShield.report_age_m`).
        """
        rows = np.asarray(rows, dtype=int)
        if vel_ned_m_s is not None:
            vel = np.asarray(vel_ned_m_s, dtype=float)
        elif self._previous is not None:
            vel = self._previous
        else:
            vel = np.where(np.isfinite(command), command, 0.0)
        lim = self._row_limits.of(rows)
        if self._previous is None:  # reference of the first step: the velocity flown now
            previous = self.limits.project(np.where(np.isfinite(vel), vel, 0.0))
            previous_flown = previous
        else:
            previous = self._previous
            previous_flown = self._previous if self._previous_flown is None else self._previous_flown
        ff_flown = None  # what the sent feed-forward adds to the flown setpoint [m/s]
        if accel_ff_ned_m_s2 is not None:
            ff = np.asarray(accel_ff_ned_m_s2, dtype=float)[rows]
            ff_m_s = self._ff_lag[rows] * np.where(np.isfinite(ff), ff, 0.0)
            if self.folds_feedforward:
                command[rows] += ff_m_s
            elif self.separation is not None:  # sent beside the setpoint: certified as flown
                ff_flown = ff_m_s
        if self.fence is not None:
            fenced = self.fence.apply(pos_ned_m[rows], command[rows])
            self.fence_clamps += int(np.any(np.abs(fenced - command[rows]) > 1e-12, axis=1).sum())
            command[rows] = fenced
        wanted = lim.project(command[rows])
        if self._rate_limited:  # on the segment from the previous setpoint: stays in Pi
            wanted = limit_rate(previous[rows], wanted, self.max_accel_m_s2[rows] * self.period_s)
        command[rows] = wanted
        if self.separation is not None and certify:
            flown = self._shield(pos_ned_m, command, rows, vel, previous_flown, ff_flown, lim, age_s)
            self._previous_flown = previous_flown.copy()  # the shield's reference: what is flown
            self._previous_flown[rows] = flown[rows]
        stored = previous.copy()
        stored[rows] = command[rows]
        self._previous = stored  # the limits' reference: every sample
        return command

    def _shield(
        self,
        pos_ned_m: np.ndarray,
        command: np.ndarray,
        rows: np.ndarray,
        vel: np.ndarray,
        previous_flown: np.ndarray,
        ff_flown: np.ndarray | None,
        lim: VelocityLimits,
        age_s: np.ndarray | None = None,
    ) -> np.ndarray:
        """Certify ``command`` (changed in place where the shield acts) as flown, with the
        sent feed-forward ``ff_flown`` (m, 3) [m/s] on top, on states ``age_s`` old (n,)
        [s]; returns what is flown (n, 3), not to be changed by the caller."""
        assert self.separation is not None
        n = command.shape[0]
        active = np.zeros(n, dtype=bool)
        active[rows] = True
        if self._c is None:  # the state flown now is certified (or not) braking to this
            self._c = self.separation.braking_velocity(previous_flown, active, vel)
        nominal = np.where(active[:, None], command, 0.0)
        if ff_flown is not None:
            nominal[rows] += ff_flown
        state_m = None
        if age_s is not None:  # what each vehicle flew while its report aged, loop included
            state_m = self.separation.report_age_m(vel, previous_flown, age_s)
            if self._loop_m_s is not None:
                state_m += self._loop_m_s * age_s
        result = self.separation.apply(
            pos_ned_m, vel, nominal, previous_flown, self._c, active, self._level - 1, self._loop_m, state_m
        )
        self._c = result.c_m_s
        self._level = result.level
        self.separation_uncertified += int(not result.certified)
        changed = active & (result.level > 0)
        self.changed_rows = changed
        if changed.any():
            self.separation_corrections += int(changed.sum())
            # last: nothing leaves Pi (a round-off guard; the shield stays inside)
            shielded = np.where(changed[:, None], result.setpoints, command)
            command[rows] = lim.project(shielded[rows])
        if ff_flown is None:
            return command  # read only (the caller copies what it keeps)
        nominal[changed] = command[changed]  # sent without the feed-forward
        return nominal
