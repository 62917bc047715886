"""Mission schema v2: phases (the formation's shape changing during one flight).

A phase flies the mission's law (``formation``: law and gains) on its own geometry (a
named shape or explicit slots); between two phases the vehicles are re-assigned to the
next shape's slots by least total squared travel and fly there on synchronised straight
lines in the leader's frame (:mod:`gcs_formation.planning.transition`).

Frames and units as in :mod:`gcs_formation.mission.schema`.
"""

from __future__ import annotations

from pydantic import Field, model_validator

from gcs_formation.mission.schema_base import (
    NonNegativeFloat,
    PositiveFloat,
    StrictModel,
    SystemId,
    Vec2,
    Vec3,
)
from gcs_formation.mission.schema_formation import NamedShape


class PhaseEnd(StrictModel):
    """When a phase ends (mission times [s] from the phase's start). Give ``after_s``, or
    ``formed_for_s`` (the phase's formation error below ``timing.formation_tolerance_m``
    for that long) with ``timeout_s`` as the latest end; the last phase may give neither
    and runs to ``timing.duration_s``."""

    after_s: PositiveFloat | None = Field(None, description="The phase lasts this long [s].")
    formed_for_s: PositiveFloat | None = Field(
        None, description="Ends once formed (error <= timing.formation_tolerance_m) for this long [s]."
    )
    timeout_s: PositiveFloat | None = Field(
        None, description="With formed_for_s: ends after this long even if not formed [s] (event)."
    )

    @model_validator(mode="after")
    def _one_condition(self) -> PhaseEnd:
        if self.after_s is not None and self.formed_for_s is not None:
            raise ValueError("give after_s or formed_for_s, not both")
        if (self.formed_for_s is None) != (self.timeout_s is None):
            raise ValueError("formed_for_s needs timeout_s (and timeout_s applies to formed_for_s only)")
        return self


class PhaseConfig(StrictModel):
    """One phase: a geometry for the mission's law and an end condition. Without a
    geometry the phase flies the ``formation`` section's own."""

    name: str = Field(min_length=1, description="Name (events, metrics, plots).")
    shape: NamedShape | None = Field(None, description="The phase's named shape.")
    setpoints_body_m: dict[SystemId, Vec2] | None = Field(
        None, description="des_follower: p_SP,i per follower, FRD [m] (as formation.setpoints_body_m)."
    )
    offsets_ned_m: dict[SystemId, Vec3] | None = Field(
        None, description="backstepping: Delta_i per vehicle, NED [m] (as formation.offsets_ned_m)."
    )
    end: PhaseEnd = Field(default_factory=PhaseEnd, description="When the phase ends.")

    @model_validator(mode="after")
    def _one_geometry(self) -> PhaseConfig:
        given = [k for k in ("shape", "setpoints_body_m", "offsets_ned_m") if getattr(self, k) is not None]
        if len(given) > 1:
            raise ValueError(f"give at most one geometry, not {' and '.join(given)}")
        return self

    @property
    def has_geometry(self) -> bool:
        return self.shape is not None or self.setpoints_body_m is not None or self.offsets_ned_m is not None


class TransitionConfig(StrictModel):
    """How the vehicles fly from one phase's slots to the next, relative to the leader."""

    max_speed_m_s: PositiveFloat = Field(
        2.0, description="Speed of a slot relative to the leader during a transition [m/s]."
    )
    max_accel_m_s2: PositiveFloat = Field(
        0.5, description="Acceleration of a slot relative to the leader [m/s^2]."
    )
    settle_s: NonNegativeFloat = Field(
        0.0,
        description="After the planned paths end, the slots hold this long before the next "
        "phase starts (and its end condition's clock) [s].",
    )
