"""The fleet as the flight sees it: one :class:`FleetObservation` per look, with dead reckoning.

:meth:`FleetEstimate.update` is the one place the estimate moves on: the runner calls it at
most once per loop cycle (on first use, by the watchdog or the stream tick) and before a
phase's arrival check between cycles; everything else reads :attr:`FleetEstimate.observation`.
What dead reckoning integrates is told explicitly: :meth:`record_command` with the velocity
setpoints sent, :meth:`take_out` when a failsafe stops a vehicle.

Frames and units: rows in mission vehicle order; positions NED [m] in the mission frame
(lifted by ``flight.frame_height_m``), velocities NED [m/s], ages and times [s] on the
runner's clock.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from gcs_formation.estimation.velocity_scale import VelocityScale
from gcs_formation.frames import wrap_angle
from gcs_formation.mavlink.fleet_io import mission_headings, mission_states
from gcs_formation.mavlink.vehicle import VehicleSession
from gcs_formation.orchestrator.core import FleetObservation
from gcs_formation.orchestrator.prediction import PredictionCheck


def heard_s(s: VehicleSession) -> float:
    """When the vehicle's newest position was taken [s]: the failsafe ladder's clock. (A
    fresh position proves the vehicle alive; 1 Hz HEARTBEATs are too sparse to drive the
    ladder: at 30 % loss five in a row go missing 0.24 % of seconds.)"""
    return max(s.local_sampled_s, s.global_sampled_s)


def _arc(
    vel_ned_m_s: np.ndarray, turn_rate_rad_s: np.ndarray, dt_s: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Constant speed and turn rate: the displacement (m, 3) [m] over ``dt_s`` (m,) of rows
    starting at ``vel_ned_m_s`` (m, 3) and turning at ``turn_rate_rad_s`` (m,) (North toward
    East positive), and their velocity at the end (m, 3) [m/s]; vertical speed held."""
    v0 = vel_ned_m_s[:, 0] + 1j * vel_ned_m_s[:, 1]
    wt = turn_rate_rad_s * dt_s
    turn = np.exp(1j * wt)
    small = np.abs(wt) < 1e-9
    # integral of v0 exp(i w s) ds over [0, dt]
    arc_ne = np.where(small, v0 * dt_s, v0 * (turn - 1.0) / np.where(small, 1.0, 1j * turn_rate_rad_s))
    v1 = v0 * turn
    arc = np.column_stack([arc_ne.real, arc_ne.imag, vel_ned_m_s[:, 2] * dt_s])
    return arc, np.column_stack([v1.real, v1.imag, vel_ned_m_s[:, 2]])


#: time constant of the filter on a heading's rate learned from successive reports [s]
HEADING_RATE_FILTER_S = 0.5
#: ... and on an observed row's turn rate (its course's) [s]
TURN_RATE_FILTER_S = 1.0


def _filtered_rate(
    rate_rad_s: np.ndarray, step_rad: np.ndarray, dt_s: np.ndarray, usable: np.ndarray, filter_s: float
) -> np.ndarray:
    """An angle's rate [rad/s] moved toward ``step_rad / dt_s`` by a first-order filter of
    ``filter_s`` [s] over ``dt_s``; 0 where the pair of reports is not ``usable``."""
    dt = np.where(usable, dt_s, 1.0)
    return np.where(usable, rate_rad_s + dt / (filter_s + dt) * (step_rad / dt - rate_rad_s), 0.0)


class HeadingTrack:
    """Each vehicle's reported heading (GLOBAL_POSITION_INT, up to 5 Hz) and its rate,
    learned from successive reports and filtered over :data:`HEADING_RATE_FILTER_S`; the
    heading is turned on at that rate to the time of the look, over the report's age
    (bounded by the link timeout, except for a row we only observe: it turns on, as its
    position flies on, at its last rate). Angles [rad from North toward East], rates [rad/s]."""

    def __init__(self, n: int, link_timeout_s: float, observed_rows: np.ndarray) -> None:
        self.rate_rad_s = np.zeros(n)
        self._last_rad = np.full(n, np.nan)
        self._last_at_s = np.full(n, np.nan)
        self._link_timeout_s = link_timeout_s
        self._observed = observed_rows

    def update(self, now_s: float, sessions: list[VehicleSession | None]) -> tuple[np.ndarray, np.ndarray]:
        """Headings (n,) [rad] at ``now_s`` (NaN: never reported) and their rates (n,)."""
        yaw, at = mission_headings(sessions)
        new = np.isfinite(at) & (at != self._last_at_s)
        if new.any():
            dt = at[new] - self._last_at_s[new]
            usable = np.isfinite(dt) & (dt > 0.0)
            step = wrap_angle(yaw[new] - self._last_rad[new])
            self.rate_rad_s[new] = _filtered_rate(
                self.rate_rad_s[new], step, dt, usable, HEADING_RATE_FILTER_S
            )
            self._last_rad[new], self._last_at_s[new] = yaw[new], at[new]
        age = np.where(np.isfinite(at), np.maximum(now_s - at, 0.0), 0.0)
        lead_s = np.where(self._observed, age, np.minimum(age, self._link_timeout_s))
        return yaw + self.rate_rad_s * lead_s, self.rate_rad_s.copy()


class FleetEstimate:
    """Extrapolated reports of the fleet, dead-reckoned beyond the link timeout.

    Args:
        lag_tau_s: (n, 3) each vehicle's velocity lag per NED axis [s] (its model's), through
            which a stale vehicle is carried toward the setpoint it last got.
        link_timeout_s: reports older than this are stale [s]; fresher ones are
            extrapolated with their velocity over their age.
        frame_height_m: height of the mission frame above the origin's ground [m].
        observed_rows: (n,) True for rows we observe but never command (an external leader):
            when stale they fly on at their last speed and turn rate, never frozen.
        headings: also estimate every vehicle's heading and its rate (:class:`HeadingTrack`;
            a formation in the leader's heading frame reads them).
    """

    def __init__(
        self,
        lag_tau_s: np.ndarray,
        link_timeout_s: float,
        frame_height_m: float,
        observed_rows: np.ndarray | None = None,
        headings: bool = False,
    ) -> None:
        n = lag_tau_s.shape[0]
        self._observed = np.zeros(n, dtype=bool) if observed_rows is None else np.asarray(observed_rows)
        self._observing = bool(self._observed.any())
        self._headings = HeadingTrack(n, link_timeout_s, self._observed) if headings else None
        #: how much an observed row manoeuvres, and each return of one whose data was lost
        self.prediction = PredictionCheck(self._observed)
        #: an observed row's turn rate from its own reports [rad/s], and the report it came from
        self.turn_rate_rad_s = np.zeros(n)
        self._turn_vel = np.full(n, np.nan + 0j)
        self._turn_at_s = np.full(n, np.nan)
        self.link_timeout_s = link_timeout_s
        self.frame_height_m = frame_height_m
        #: what we last commanded each row in formation [m/s] (NaN: nothing)
        self._last_command = np.full((n, 3), np.nan)
        #: displacement [m] integrated since a row went stale, and its predicted velocity [m/s]
        self._dr_extra = np.zeros((n, 3))
        self._dr_vel = np.zeros((n, 3))
        self._dr_tau_s = np.asarray(lag_tau_s, dtype=float)
        self._dr_at_s = 0.0
        #: reported velocities put on their positions' terms (ArduCopter SITL: 2-2.5 % low, turned)
        self.velocity_scale = VelocityScale(n)
        #: rows a failsafe took out of the formation: the law sees them as never heard
        self._out = np.zeros(n, dtype=bool)
        #: the latest observation (before the first update: nobody heard, age inf)
        self.observation = FleetObservation(np.zeros((n, 3)), np.zeros((n, 3)), np.full(n, np.inf))
        #: when :attr:`observation` was made [s]
        self.at_s = -np.inf

    def update(self, now_s: float, sessions: list[VehicleSession | None]) -> FleetObservation:
        """The fleet predicted to ``now_s`` from ``sessions`` (mission row order; None: not
        discovered), which becomes :attr:`observation`.

        Each report is up to one telemetry period old (50 ms at 20 Hz); at 12 m/s that
        staleness alone biases a tracking law by 0.3 m, so positions are extrapolated with
        the reported velocity over their age (bounded by the link timeout); velocities are put
        on the scale of the positions first (:class:`VelocityScale`). The age is from
        the vehicle's own sample time (``time_boot_ms``), not from when we read it. Rows
        never heard are zeros with age inf; rows taken out of the formation keep their
        predicted state with age inf (the law re-forms without them).
        """
        pos, vel, sampled = mission_states(sessions)
        self.velocity_scale.correct(pos, vel, sampled)
        observing = self._observing  # an external leader: its prediction is checked
        if observing:
            # what the last look's prediction flew on, and its uncertainty then
            turn_predicted, manoeuvre = self.turn_rate_rad_s.copy(), self.prediction.manoeuvre_m_s2
            self._learn_turn_rate(vel, sampled)
            self.prediction.learn(sampled, vel, self.turn_rate_rad_s)
        age = now_s - sampled
        known = np.isfinite(age)
        lead_s = np.clip(age, 0.0, self.link_timeout_s)
        turning = self._observed & known & (self.turn_rate_rad_s != 0.0)
        straight = ~turning
        pos[straight] += vel[straight] * lead_s[straight, None]
        if turning.any():  # an observed row turns on from its report, at its turn rate
            arc, vel[turning] = _arc(vel[turning], self.turn_rate_rad_s[turning], lead_s[turning])
            pos[turning] += arc
        pos[:, 2] += self.frame_height_m
        if not known.all():
            pos[~known] = 0.0
            vel[~known] = 0.0
        stale = known & (age > self.link_timeout_s)
        if observing:
            self._check_returns(now_s, pos, stale, turn_predicted, manoeuvre)
        self._dead_reckon(now_s, pos, vel, stale)
        if self._out.any():
            age[self._out] = np.inf
        yaw = rate = None
        if self._headings is not None:
            yaw, rate = self._headings.update(now_s, sessions)
        self.observation = FleetObservation(pos, vel, age, yaw, rate)
        self.at_s = now_s
        return self.observation

    def _check_returns(
        self,
        now_s: float,
        pos: np.ndarray,
        stale: np.ndarray,
        turn_rad_s: np.ndarray,
        manoeuvre_m_s2: np.ndarray,
    ) -> None:
        """Observed rows stale at the last look and heard again now: their prediction for
        ``now_s`` (the last look's, flown on at its speed and turn rate ``turn_rad_s`` (n,)
        [rad/s]; its uncertainty from ``manoeuvre_m_s2`` (n,) [m/s^2], learnt before the
        fresh report) against the fresh report brought to now (``pos`` (n, 3) [m], mission frame) goes to
        :attr:`prediction`."""
        prev = self.observation
        # (a row out of the formation has age inf: never a return)
        back = self._observed & ~stale & (prev.age_s > self.link_timeout_s) & np.isfinite(prev.age_s)
        if not back.any():
            return
        dt_s = np.full(int(back.sum()), max(now_s - self.at_s, 0.0))
        arc, _ = _arc(prev.vel_ned_m_s[back], turn_rad_s[back], dt_s)
        predicted = prev.pos_ned_m[back] + arc
        silent_s = prev.age_s[back] + dt_s
        rows = np.flatnonzero(back)
        self.prediction.came_back(
            now_s, rows, silent_s, predicted[:, :2], pos[back, :2], manoeuvre_m_s2[rows]
        )

    def record_command(self, rows: np.ndarray, vel_ned_m_s: np.ndarray) -> None:
        """The formation's velocity setpoints (m, 3) [m/s] just sent to ``rows`` (m,): what a
        row that goes stale is dead-reckoned with."""
        self._last_command[rows] = vel_ned_m_s

    def take_out(self, row: int, *, brakes: bool) -> None:
        """Row ``row`` leaves the formation (a failsafe): from now on, this observation
        included, the law sees it as never heard. ``brakes``: we told it to stop, so it is
        dead-reckoned to a standstill (an obstacle where it stops, for the shield)."""
        if brakes:
            self._last_command[row] = 0.0
        self._out[row] = True
        age = self.observation.age_s.copy()
        age[row] = np.inf
        self.observation = replace(self.observation, age_s=age)

    def _learn_turn_rate(self, vel: np.ndarray, sampled: np.ndarray) -> None:
        """Each observed row's turn rate [rad/s]: the course change between its successive
        reports, filtered over about a second (0 below 0.5 m/s, where a course means nothing)."""
        rows = self._observed & np.isfinite(sampled) & (sampled != self._turn_at_s)
        if not rows.any():
            return
        v = vel[rows, 0] + 1j * vel[rows, 1]
        dt = sampled[rows] - self._turn_at_s[rows]
        prev = self._turn_vel[rows]
        usable = np.isfinite(dt) & (dt > 0.0) & (np.abs(v) >= 0.5) & (np.abs(prev) >= 0.5)
        step = np.angle(v * np.conj(prev))
        self.turn_rate_rad_s[rows] = _filtered_rate(
            self.turn_rate_rad_s[rows], step, dt, usable, TURN_RATE_FILTER_S
        )
        self._turn_vel[rows] = v
        self._turn_at_s[rows] = sampled[rows]

    def _predict_observed(self, dt_s: float, pos: np.ndarray, vel: np.ndarray, rows: np.ndarray) -> None:
        """Stale observed rows fly on at their last speed and turn rate (a constant-turn
        model: the leader model's last input, turning), in place; vertical speed held."""
        arc, self._dr_vel[rows] = _arc(
            self._dr_vel[rows], self.turn_rate_rad_s[rows], np.full(rows.sum(), dt_s)
        )
        self._dr_extra[rows] += arc
        pos[rows] += self._dr_extra[rows]
        vel[rows] = self._dr_vel[rows]

    def _dead_reckon(self, now_s: float, pos: np.ndarray, vel: np.ndarray, stale: np.ndarray) -> None:
        """Predict vehicles whose reports stopped (older than the link timeout), in place.

        Beyond the link timeout a vehicle we command is carried on with the velocity
        setpoints we keep sending it, through its own velocity lag (a scripted leader on a
        circle goes round, not off on its last tangent; one told to hold coasts to a stop,
        about tau v further, instead of stopping dead where it was predicted: that was 3 m
        for a pigeon leader at 3 m/s, and a follower came within 1.2 m of where the lost
        leader really was). One we only observe (an external leader) flies on at its last
        speed and turn rate (:meth:`_predict_observed`) until it leaves the formation; then
        it stays where it was last predicted (the shield's obstacle: a guess kept turning
        for minutes pushed the formation around). Any other keeps its last velocity for the
        link timeout and then stays where that put it. Assumes our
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
        observed = stale & self._observed
        if observed.any():
            given_up = observed & self._out  # out of the formation: no more guessing
            if given_up.any():
                pos[given_up] += extra[given_up]
                vel[given_up] = 0.0
                dr_vel[given_up] = 0.0
            if (observed & ~self._out).any():
                self._predict_observed(dt_s, pos, vel, observed & ~self._out)
        commanded = stale & ~self._observed & np.isfinite(self._last_command[:, 0])
        cmd, v0, tau = self._last_command[commanded], dr_vel[commanded], self._dr_tau_s[commanded]
        # first-order lag toward the held command, integrated exactly over dt
        decay = np.exp(-dt_s / np.maximum(tau, 1e-9))
        extra[commanded] += cmd * dt_s + (v0 - cmd) * tau * (1.0 - decay)
        dr_vel[commanded] = cmd + (v0 - cmd) * decay
        pos[commanded] += extra[commanded]
        vel[commanded] = dr_vel[commanded]
