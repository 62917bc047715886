"""Mission schema: the leader (scripted profiles, virtual leader, external leader).

Frames and units as in :mod:`gcs_formation.mission.schema`.
"""

from __future__ import annotations

import itertools
from typing import Annotated, Literal

from pydantic import Field, model_validator

from gcs_formation.mission.schema_base import (
    FiniteFloat,
    NonNegativeFloat,
    PositiveFloat,
    StrictModel,
    SystemId,
    Vec2,
    Vec3,
)

# --------------------------------------------------------------------------- leader


class AccelSine(StrictModel):
    """a(t) = amplitude * sin(2 pi t / period + phase), t absolute mission time [s]."""

    amplitude_ned_m_s2: Vec3 = Field(description="Amplitude per NED axis [m/s^2].")
    period_s: PositiveFloat = Field(description="Period [s].")
    phase_rad: FiniteFloat = Field(0.0, description="Phase at t = 0 [rad].")


class VelocitySine(StrictModel):
    """v(t) = base + amplitude * sin(2 pi t / period + phase), t absolute mission time [s]."""

    base_ned_m_s: Vec3 = Field((0.0, 0.0, 0.0), description="Mean velocity, NED [m/s].")
    amplitude_ned_m_s: Vec3 = Field(description="Amplitude per NED axis [m/s].")
    period_s: PositiveFloat = Field(description="Period [s].")
    phase_rad: FiniteFloat = Field(0.0, description="Phase at t = 0 [rad].")


class LeaderStage(StrictModel):
    """One stage of a scripted leader, active until ``until_s`` (null: to the end).

    Exactly one of: a constant acceleration input, a constant velocity, a sine acceleration,
    a sine velocity. Acceleration stages are flown through rule (S1) of laws.md.
    """

    until_s: PositiveFloat | None = Field(None, description="End of the stage [s], absolute.")
    accel_ned_m_s2: Vec3 | None = Field(None, description="Constant acceleration input, NED.")
    velocity_ned_m_s: Vec3 | None = Field(None, description="Constant velocity, NED [m/s].")
    accel_sine: AccelSine | None = None
    velocity_sine: VelocitySine | None = None

    @model_validator(mode="after")
    def _exactly_one(self) -> LeaderStage:
        given = [
            k
            for k in ("accel_ned_m_s2", "velocity_ned_m_s", "accel_sine", "velocity_sine")
            if getattr(self, k) is not None
        ]
        if len(given) != 1:
            raise ValueError(
                "a stage needs exactly one of accel_ned_m_s2, velocity_ned_m_s, accel_sine, "
                f"velocity_sine (got {given or 'none'})"
            )
        return self


class StagesProfile(StrictModel):
    """Piecewise profile of constant input / velocity / sine stages."""

    kind: Literal["stages"]
    stages: list[LeaderStage] = Field(min_length=1)

    @model_validator(mode="after")
    def _increasing(self) -> StagesProfile:
        ends = [s.until_s for s in self.stages]
        if any(e is None for e in ends[:-1]):
            raise ValueError("only the last stage may have until_s: null")
        finite = [e for e in ends if e is not None]
        if any(b <= a for a, b in itertools.pairwise(finite)):
            raise ValueError("stage until_s values must increase")
        return self


class CircleProfile(StrictModel):
    """Horizontal circle at constant speed; direction as seen on a map (North up)."""

    kind: Literal["circle"]
    center_ne_m: Vec2 = Field(description="Centre (North, East) [m].")
    radius_m: PositiveFloat = Field(description="Radius [m].")
    speed_m_s: PositiveFloat = Field(description="Ground speed [m/s].")
    direction: Literal["ccw", "cw"] = Field("ccw", description="Map-view turn direction.")
    radial_gain_1_s: NonNegativeFloat = Field(
        0.5, description="Pull back onto the circle [1/s]; keeps a held-velocity leader on it."
    )


class Waypoint(StrictModel):
    position_ned_m: Vec3 = Field(description="Waypoint, NED [m].")
    speed_m_s: PositiveFloat = Field(description="Speed on the leg toward this waypoint [m/s].")


class StraightLinesProfile(StrictModel):
    """Fly straight legs between waypoints, then hold the last one."""

    kind: Literal["straight_lines"]
    waypoints: list[Waypoint] = Field(min_length=1)
    acceptance_radius_m: PositiveFloat = Field(0.5, description="Waypoint reached radius [m].")


LeaderProfile = Annotated[StagesProfile | CircleProfile | StraightLinesProfile, Field(discriminator="kind")]


class VirtualLeaderConfig(StrictModel):
    """Virtual leader point mass (laws.md Z2): speed, flight-path and course driven by
    constant accelerations."""

    position_ned_m: Vec3 = Field((0.0, 0.0, 0.0), description="p_r(0), NED [m].")
    speed_m_s: PositiveFloat = Field(description="v_r(0) [m/s].")
    course_rad: FiniteFloat = Field(0.0, description="chi_r(0) [rad].")
    flight_path_rad: FiniteFloat = Field(0.0, description="gamma_r(0) [rad].")
    tangential_accel_m_s2: FiniteFloat = Field(0.0, description="dv_r/dt [m/s^2].")
    flight_path_accel_m_s2: FiniteFloat = Field(0.0, description="a_gamma = v_r dgamma_r/dt [m/s^2].")
    course_accel_m_s2: FiniteFloat = Field(0.0, description="a_chi = v_r cos(gamma_r) dchi_r/dt [m/s^2].")


class LeaderConfig(StrictModel):
    """Either a fleet vehicle flying a scripted profile, or a virtual leader."""

    vehicle_id: SystemId | None = Field(None, description="Fleet vehicle that leads.")
    profile: LeaderProfile | None = Field(None, description="Scripted profile of that vehicle.")
    external: bool = Field(
        False,
        description="The fleet leader is flown by someone else (a pilot, another GCS); "
        "fly only observes it. Offline runs need a profile to stand in for the pilot.",
    )
    virtual: VirtualLeaderConfig | None = Field(None, description="Virtual leader (Z2).")

    @model_validator(mode="after")
    def _one_kind(self) -> LeaderConfig:
        fleet = self.vehicle_id is not None
        if fleet == (self.virtual is not None):
            raise ValueError("give either vehicle_id (with a profile) or virtual, exactly one")
        if self.external and not fleet:
            raise ValueError("external applies to a fleet leader (vehicle_id)")
        if fleet and self.profile is None and not self.external:
            raise ValueError("a fleet leader needs a profile (or external: true)")
        if not fleet and self.profile is not None:
            raise ValueError("profile belongs to a fleet leader (vehicle_id)")
        return self
