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

from gcs_formation.mavlink.fleet_io import mission_states
from gcs_formation.mavlink.vehicle import VehicleSession
from gcs_formation.orchestrator.core import FleetObservation


def heard_s(s: VehicleSession) -> float:
    """When the vehicle's newest position was taken [s]: the failsafe ladder's clock. (A
    fresh position proves the vehicle alive; 1 Hz HEARTBEATs are too sparse to drive the
    ladder: at 30 % loss five in a row go missing 0.24 % of seconds.)"""
    return max(s.local_sampled_s, s.global_sampled_s)


class FleetEstimate:
    """Extrapolated reports of the fleet, dead-reckoned beyond the link timeout.

    Args:
        lag_tau_s: (n, 3) each vehicle's velocity lag per NED axis [s] (its model's), through
            which a stale vehicle is carried toward the setpoint it last got.
        link_timeout_s: reports older than this are stale [s]; fresher ones are
            extrapolated with their velocity over their age.
        frame_height_m: height of the mission frame above the origin's ground [m].
    """

    def __init__(self, lag_tau_s: np.ndarray, link_timeout_s: float, frame_height_m: float) -> None:
        n = lag_tau_s.shape[0]
        self.link_timeout_s = link_timeout_s
        self.frame_height_m = frame_height_m
        #: what we last commanded each row in formation [m/s] (NaN: nothing)
        self._last_command = np.full((n, 3), np.nan)
        #: displacement [m] integrated since a row went stale, and its predicted velocity [m/s]
        self._dr_extra = np.zeros((n, 3))
        self._dr_vel = np.zeros((n, 3))
        self._dr_tau_s = np.asarray(lag_tau_s, dtype=float)
        self._dr_at_s = 0.0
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
        the reported velocity over their age (bounded by the link timeout). The age is from
        the vehicle's own sample time (``time_boot_ms``), not from when we read it. Rows
        never heard are zeros with age inf; rows taken out of the formation keep their
        predicted state with age inf (the law re-forms without them).
        """
        pos, vel, sampled = mission_states(sessions)
        age = now_s - sampled
        known = np.isfinite(age)
        lead_s = np.clip(age, 0.0, self.link_timeout_s)
        pos = pos + vel * lead_s[:, None]
        pos[:, 2] += self.frame_height_m
        if not known.all():
            pos[~known] = 0.0
            vel[~known] = 0.0
        self._dead_reckon(now_s, pos, vel, known & (age > self.link_timeout_s))
        if self._out.any():
            age[self._out] = np.inf
        self.observation = FleetObservation(pos, vel, age)
        self.at_s = now_s
        return self.observation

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
