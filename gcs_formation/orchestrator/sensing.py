"""What the formation controller is told about the fleet, and how its law measures it.

The controller is given the fleet's state each law sample (:class:`FleetObservation`, mission
NED frame). ``fly`` hears the fleet through telemetry: that already is a measurement, and the
law sees it as it is (:class:`Observed`). ``simulate`` gives the vehicle models' true states:
the law sees them through the mission's white measurement noise (:class:`MeasurementNoise`),
while the recording, the scripted leader and the comm-loss masks keep the truth.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Protocol

import numpy as np

from gcs_formation.mission.schema import NoiseConfig


@dataclass(frozen=True)
class FleetObservation:
    """The fleet as last heard, rows in mission vehicle order.

    ``pos_ned_m``/``vel_ned_m_s`` (n, 3) are in the mission frame; ``age_s`` (n,) is how old
    each vehicle's latest position report is [s] (inf if never heard). ``yaw_rad`` (n,) is
    each vehicle's heading at the same instant [rad from North toward East; NaN: not
    reported] and ``yaw_rate_rad_s`` (n,) its rate [rad/s]; None when nobody asked for them
    (only a formation in the leader's heading frame does).
    """

    pos_ned_m: np.ndarray
    vel_ned_m_s: np.ndarray
    age_s: np.ndarray
    yaw_rad: np.ndarray | None = None
    yaw_rate_rad_s: np.ndarray | None = None

    def at(self, dt_s: float) -> FleetObservation:
        """The same fleet predicted ``dt_s`` later (constant velocity; ``dt_s`` <= 0 when a
        law sample that fell due before now is caught up): the law sees positions of the
        sample's own time, not of the tick's, which at 12 m/s and a 10 ms law period is
        up to 0.12 m."""
        if dt_s == 0.0:
            return self
        yaw = self.yaw_rad
        if yaw is not None and self.yaw_rate_rad_s is not None:
            yaw = yaw + self.yaw_rate_rad_s * dt_s  # (not wrapped: rotations do not care)
        return FleetObservation(
            self.pos_ned_m + self.vel_ned_m_s * dt_s,
            self.vel_ned_m_s,
            self.age_s - dt_s,
            yaw,
            self.yaw_rate_rad_s,
        )


class Sensing(Protocol):
    """How the law measures the fleet it is given, one law sample at a time."""

    def states(self, fleet: FleetObservation) -> FleetObservation:
        """The fleet's positions [m] and velocities [m/s] (n, 3), NED, as the law measures
        them (``fleet`` itself when they are exact)."""
        ...

    def relative(self, relative: np.ndarray | None) -> np.ndarray | None:
        """The law's relative measurement (its own layout, e.g. range [m] and bearing [rad]
        per follower) as measured, given the exact one; called after :meth:`states`."""
        ...


class Observed:
    """``fly``: what the fleet reports is the measurement; the law sees it unchanged."""

    def states(self, fleet: FleetObservation) -> FleetObservation:
        return fleet

    def relative(self, relative: np.ndarray | None) -> np.ndarray | None:
        return relative


class MeasurementNoise:
    """``simulate``: white Gaussian noise per law sample on positions [m], velocities [m/s]
    and a (range [m], bearing [rad]) camera measurement, drawn in that order from one
    generator seeded by the mission (``faults.noise``; none given: exact measurements)."""

    def __init__(self, noise: NoiseConfig | None) -> None:
        self.noise = noise
        self.rng = np.random.default_rng(noise.seed if noise else 0)

    def states(self, fleet: FleetObservation) -> FleetObservation:
        noise = self.noise
        if noise is None:
            return fleet
        pos, vel = fleet.pos_ned_m, fleet.vel_ned_m_s
        if noise.position_sigma_m > 0:
            pos = pos + self.rng.normal(0.0, noise.position_sigma_m, pos.shape)
        if noise.velocity_sigma_m_s > 0:
            vel = vel + self.rng.normal(0.0, noise.velocity_sigma_m_s, vel.shape)
        if pos is fleet.pos_ned_m and vel is fleet.vel_ned_m_s:
            return fleet
        return replace(fleet, pos_ned_m=pos, vel_ned_m_s=vel)

    def relative(self, relative: np.ndarray | None) -> np.ndarray | None:
        noise = self.noise
        if noise is None or relative is None or relative.shape[-1] != 2:
            return relative
        sigma = np.array([noise.range_sigma_m, np.deg2rad(noise.bearing_sigma_deg)])
        return relative + self.rng.normal(0.0, 1.0, relative.shape) * sigma
