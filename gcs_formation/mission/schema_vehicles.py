"""Mission schema: the vehicles (limits, plant models, initial states).

Frames and units as in :mod:`gcs_formation.mission.schema`.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import Field, model_validator

from gcs_formation.mission.schema_base import (
    FiniteFloat,
    MavSystemId,
    NonNegativeFloat,
    PositiveFloat,
    StrictModel,
    SystemId,
    Vec3,
)

# --------------------------------------------------------------------------- vehicles


class VelocityLimitsConfig(StrictModel):
    """Velocity constraint set Pi of laws.md (D3), applied to every setpoint and state, and
    the setpoint acceleration limit (setpoints only; applied last with Pi, after the
    separation shield, which respects both)."""

    vel_min_ned_m_s: tuple[float | None, float | None, float | None] = Field(
        (None, None, None), description="Lower bound per NED axis [m/s]; null = unbounded."
    )
    vel_max_ned_m_s: tuple[float | None, float | None, float | None] = Field(
        (None, None, None), description="Upper bound per NED axis [m/s]; null = unbounded."
    )
    max_speed_m_s: PositiveFloat | None = Field(None, description="Bound on 3-D speed [m/s].")
    max_sideslip_rad: Annotated[float, Field(gt=0, lt=math.pi / 2)] | None = Field(
        None, description="psi_max of |v_lateral| <= tan(psi_max) v_forward [rad]."
    )
    forward_axis: Literal["north", "east"] = Field(
        "north", description="Fixed forward axis of the side-slip cone."
    )
    max_accel_m_s2: PositiveFloat | None = Field(
        None,
        description="Bound on how fast the velocity setpoint may change, 3-D norm [m/s^2]: "
        "|v_sp(k) - v_sp(k-1)| <= max_accel_m_s2 * law_period_s; null = unbounded.",
    )

    @model_validator(mode="after")
    def _bounds_ordered(self) -> VelocityLimitsConfig:
        for axis, (lo, hi) in enumerate(zip(self.vel_min_ned_m_s, self.vel_max_ned_m_s, strict=True)):
            if lo is not None and hi is not None and lo > hi:
                raise ValueError(f"vel_min_ned_m_s[{axis}]={lo} is above vel_max_ned_m_s[{axis}]={hi}")
        return self


class FirstOrderModelConfig(StrictModel):
    """First-order per-axis velocity lag (laws.md D2): tau dv/dt = v_sp - v."""

    kind: Literal["first_order"]
    tau_s: tuple[PositiveFloat, PositiveFloat, PositiveFloat] = Field(
        description="Velocity time constants per NED axis (N, E, D) [s], > 0."
    )
    project_state: bool = Field(True, description="Apply Pi to the velocity after every step (D3).")


class PointMass3DOFModelConfig(StrictModel):
    """3-DOF point mass with first-order speed, flight-path and course (laws.md Z1)."""

    kind: Literal["point_mass_3dof"]
    tau_speed_s: PositiveFloat = Field(0.1, description="Speed time constant [s].")
    tau_flight_path_s: PositiveFloat = Field(0.1, description="Flight-path time constant [s].")
    tau_course_s: PositiveFloat = Field(0.1, description="Course time constant [s].")


class PerfectModelConfig(StrictModel):
    """Perfect tracking: velocity equals the setpoint."""

    kind: Literal["perfect"]


VehicleModelConfig = Annotated[
    FirstOrderModelConfig | PointMass3DOFModelConfig | PerfectModelConfig,
    Field(discriminator="kind"),
]


class InitialState(StrictModel):
    """Initial state in the mission's NED frame.

    Give the velocity either as ``velocity_ned_m_s`` or as speed/course/flight-path.
    """

    position_ned_m: Vec3 = Field(description="Initial position, NED [m].")
    velocity_ned_m_s: Vec3 | None = Field(None, description="Initial NED velocity [m/s].")
    speed_m_s: NonNegativeFloat | None = Field(None, description="Initial speed [m/s].")
    course_rad: FiniteFloat = Field(0.0, description="Initial course, from North to East [rad].")
    flight_path_rad: FiniteFloat = Field(0.0, description="Initial flight-path angle, + up [rad].")
    yaw_deg: FiniteFloat = Field(0.0, description="Heading, from North toward East [deg].")

    @model_validator(mode="after")
    def _one_velocity(self) -> InitialState:
        if self.velocity_ned_m_s is not None and self.speed_m_s is not None:
            raise ValueError("give velocity_ned_m_s or speed_m_s, not both")
        return self

    def velocity(self) -> Vec3:
        """Initial NED velocity [m/s]."""
        if self.velocity_ned_m_s is not None:
            return self.velocity_ned_m_s
        if self.speed_m_s is None:
            return (0.0, 0.0, 0.0)
        v, g, c = self.speed_m_s, self.flight_path_rad, self.course_rad
        return (v * math.cos(g) * math.cos(c), v * math.cos(g) * math.sin(c), -v * math.sin(g))


class VehicleConfig(StrictModel):
    """One vehicle of the fleet."""

    id: SystemId
    system_id: MavSystemId | None = Field(
        None,
        description="MAVLink system id on its link; null = the id (then at most 254). Vehicles "
        "on different links (radios, networks, SITL ports) may share a system id.",
    )
    initial: InitialState
    model: VehicleModelConfig
    limits: VelocityLimitsConfig = Field(
        default_factory=VelocityLimitsConfig, description="Velocity limits (D3) [m/s]."
    )

    @property
    def mavlink_system_id(self) -> int:
        """The MAVLink system id this vehicle answers to (``system_id``, else ``id``)."""
        return self.system_id if self.system_id is not None else self.id
