"""Mission schema v2: phases (the formation's shape, and its law, changing during one flight).

A phase flies the mission's law (``formation``: law and gains) on its own geometry (a
named shape or explicit slots), or its own ``formation`` section (another law, other gains);
between two phases the vehicles are re-assigned to the next shape's slots by least total
squared travel and fly there on synchronised straight lines in the leader's frame
(:mod:`gcs_formation.planning.transition`).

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
from gcs_formation.mission.schema_formation import FormationConfig, NamedShape


class PhaseEnd(StrictModel):
    """When a phase ends (mission times [s] from the phase's start). Give one condition:
    ``after_s``; ``formed_for_s`` (the phase's formation error below
    ``timing.formation_tolerance_m`` for that long); or ``leader_reaches_ne_m`` (the leader,
    a vehicle or virtual, within ``within_m`` of that point, horizontally). The last two
    need ``timeout_s``, the latest end (a ``phase_timeout`` event; ``plan`` reports it). The
    last phase may give none and runs to ``timing.duration_s``."""

    after_s: PositiveFloat | None = Field(None, description="The phase lasts this long [s].")
    formed_for_s: PositiveFloat | None = Field(
        None, description="Ends once formed (error <= timing.formation_tolerance_m) for this long [s]."
    )
    leader_reaches_ne_m: Vec2 | None = Field(
        None,
        description="Ends when the leader is within within_m of this point (north, east) "
        "of the mission frame [m], horizontal distance.",
    )
    within_m: PositiveFloat = Field(
        2.0, description="With leader_reaches_ne_m: how close the leader must come [m]."
    )
    timeout_s: PositiveFloat | None = Field(
        None,
        description="With formed_for_s or leader_reaches_ne_m: ends after this long even if "
        "the condition never held [s] (event phase_timeout).",
    )

    @model_validator(mode="after")
    def _one_condition(self) -> PhaseEnd:
        given = [
            k for k in ("after_s", "formed_for_s", "leader_reaches_ne_m") if getattr(self, k) is not None
        ]
        if len(given) > 1:
            raise ValueError(
                f"give one of after_s, formed_for_s, leader_reaches_ne_m, not {' and '.join(given)}"
            )
        waits = self.formed_for_s is not None or self.leader_reaches_ne_m is not None
        if waits != (self.timeout_s is not None):
            condition = given[0] if given else "after_s"
            if waits:
                raise ValueError(f"{condition} needs timeout_s (the latest end)")
            raise ValueError("timeout_s applies to formed_for_s or leader_reaches_ne_m only")
        if "within_m" in self.model_fields_set and self.leader_reaches_ne_m is None:
            raise ValueError("within_m applies to leader_reaches_ne_m only")
        return self

    @property
    def open_ended(self) -> bool:
        """No condition: the phase runs to the mission's end."""
        return self.after_s is None and self.formed_for_s is None and self.leader_reaches_ne_m is None


class PhaseConfig(StrictModel):
    """One phase: a geometry for the mission's law, or a ``formation`` section of its own
    (law, gains and geometry), and an end condition. Without either the phase flies the
    mission's ``formation`` section as it is."""

    name: str = Field(min_length=1, description="Name (events, metrics, plots).")
    shape: NamedShape | None = Field(None, description="The phase's named shape.")
    setpoints_body_m: dict[SystemId, Vec2] | None = Field(
        None, description="des_follower: p_SP,i per follower, FRD [m] (as formation.setpoints_body_m)."
    )
    offsets_ned_m: dict[SystemId, Vec3] | None = Field(
        None, description="backstepping: Delta_i per vehicle, NED [m] (as formation.offsets_ned_m)."
    )
    formation: FormationConfig | None = Field(
        None,
        description="This phase's own law, gains and geometry, a whole formation section "
        "(pigeon_apf or des_follower behind a fleet leader, backstepping about a virtual "
        "one); then no shape, setpoints_body_m or offsets_ned_m beside it.",
    )
    end: PhaseEnd = Field(default_factory=PhaseEnd, description="When the phase ends.")

    @model_validator(mode="after")
    def _one_geometry(self) -> PhaseConfig:
        given = [k for k in ("shape", "setpoints_body_m", "offsets_ned_m") if getattr(self, k) is not None]
        if len(given) > 1:
            raise ValueError(f"give at most one geometry, not {' and '.join(given)}")
        if given and self.formation is not None:
            raise ValueError(f"give {given[0]} inside formation (the phase's own formation section)")
        return self

    @property
    def has_geometry(self) -> bool:
        """The phase changes the mission formation's geometry (or the whole section)."""
        return (
            self.shape is not None
            or self.setpoints_body_m is not None
            or self.offsets_ned_m is not None
            or self.formation is not None
        )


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
    hand_over_timeout_s: NonNegativeFloat = Field(
        30.0,
        description="The next phase's law takes over once every vehicle is within "
        "timing.formation_tolerance_m of its new slot (after the paths and settle_s), or "
        "after this much longer at the latest (event transition_timeout) [s]; 0: when the "
        "paths end.",
    )
