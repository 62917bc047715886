"""Mission schema v1 (pydantic). Frozen models, unknown keys rejected.

Frames and units: every position is NED in metres relative to the mission origin, every
velocity NED in m/s, accelerations NED in m/s^2; names carry the unit. Angles are radians
unless the name ends in ``_deg``. Body vectors are FRD (forward, right, down).

Cross-field rules that need the whole mission (ids exist, graphs have spanning trees, ...)
live in :mod:`gcs_formation.mission.checks`, which reports each with its key path.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, field_validator, model_validator

from gcs_formation.mission.schema_base import (
    FiniteFloat,
    MavSystemId,
    NonNegativeFloat,
    PositiveFloat,
    StrictModel,
    SystemId,
    Vec2,
    Vec3,
)
from gcs_formation.mission.schema_flight import (
    EntryConfig,
    FlightConfig,
    FlightTimeouts,
    GeoOrigin,
    LinkFaultsConfig,
    Probability,
    SigningConfig,
    TakeoffConfig,
    TrackingConfig,
)
from gcs_formation.mission.schema_formation import (
    BacksteppingFormation,
    DesFormation,
    FormationConfig,
    GraphConfig,
    NamedShape,
    PigeonFormation,
    PigeonGains,
    PigeonSlots,
)
from gcs_formation.mission.schema_leader import (
    AccelSine,
    CircleProfile,
    LeaderConfig,
    LeaderProfile,
    LeaderStage,
    StagesProfile,
    StraightLinesProfile,
    VelocitySine,
    VirtualLeaderConfig,
    Waypoint,
)
from gcs_formation.mission.schema_phases import PhaseConfig, PhaseEnd, TransitionConfig
from gcs_formation.mission.schema_vehicles import (
    FirstOrderModelConfig,
    InitialState,
    PerfectModelConfig,
    PointMass3DOFModelConfig,
    VehicleConfig,
    VehicleModelConfig,
    VelocityLimitsConfig,
)

__all__ = [
    "AccelSine",
    "BacksteppingFormation",
    "CircleProfile",
    "CommLossWindow",
    "DesFormation",
    "EntryConfig",
    "FailsafeConfig",
    "FailsafeLadder",
    "FaultsConfig",
    "FiniteFloat",
    "FirstOrderModelConfig",
    "FlightConfig",
    "FlightTimeouts",
    "FormationConfig",
    "GeoOrigin",
    "GeofenceConfig",
    "GraphConfig",
    "InitialState",
    "LeaderConfig",
    "LeaderProfile",
    "LeaderStage",
    "LinkFaultsConfig",
    "MavSystemId",
    "Mission",
    "NamedShape",
    "NoiseConfig",
    "NonNegativeFloat",
    "OutputsConfig",
    "PerfectModelConfig",
    "PhaseConfig",
    "PhaseEnd",
    "PigeonFormation",
    "PigeonGains",
    "PigeonSlots",
    "PointMass3DOFModelConfig",
    "PositiveFloat",
    "Probability",
    "SafetyConfig",
    "SigningConfig",
    "StagesProfile",
    "StraightLinesProfile",
    "StrictModel",
    "SystemId",
    "TakeoffConfig",
    "TimingConfig",
    "TrackingConfig",
    "TransitionConfig",
    "Vec2",
    "Vec3",
    "VehicleConfig",
    "VehicleModelConfig",
    "VelocityLimitsConfig",
    "VelocitySine",
    "VirtualLeaderConfig",
    "Waypoint",
]


# --------------------------------------------------------------------------- timing, faults


class TimingConfig(StrictModel):
    """Law sample time, integration step and duration, all in seconds."""

    law_period_s: PositiveFloat = Field(description="Law sample time T_s [s].")
    integration_step_s: PositiveFloat | None = Field(
        None, description="Model integration step [s]; divides law_period_s; null = law_period_s."
    )
    duration_s: PositiveFloat = Field(description="Mission length [s].")
    formation_tolerance_m: PositiveFloat = Field(
        description="Follower error below which the formation counts as formed [m]."
    )
    stream_rate_hz: Annotated[float, Field(ge=10)] = Field(
        20.0, description="Setpoint stream rate on the wire [Hz], >= 10 (used by fly)."
    )

    @model_validator(mode="after")
    def _divides(self) -> TimingConfig:
        step = self.integration_step_s
        if step is not None:
            if step > self.law_period_s:
                raise ValueError("integration_step_s must not exceed law_period_s")
            ratio = self.law_period_s / step
            if abs(ratio - round(ratio)) > 1e-6:
                raise ValueError("integration_step_s must divide law_period_s")
        if self.duration_s < self.law_period_s:
            raise ValueError("duration_s must be at least one law_period_s")
        return self


class CommLossWindow(StrictModel):
    """Link outage: messages from ``source`` do not reach ``to`` during [start_s, end_s)."""

    source: SystemId | Literal["leader"] = Field(description="Sender id, or 'leader'.")
    to: list[SystemId] | Literal["all"] = Field("all", description="Receivers.")
    start_s: NonNegativeFloat
    end_s: PositiveFloat

    @model_validator(mode="after")
    def _ordered(self) -> CommLossWindow:
        if self.end_s <= self.start_s:
            raise ValueError("end_s must be after start_s")
        return self


class NoiseConfig(StrictModel):
    """White measurement noise, per law sample, reproducible from ``seed``."""

    seed: int = Field(description="RNG seed.")
    range_sigma_m: NonNegativeFloat = Field(0.0, description="Camera range noise std [m].")
    bearing_sigma_deg: NonNegativeFloat = Field(0.0, description="Camera bearing noise [deg].")
    position_sigma_m: NonNegativeFloat = Field(0.0, description="Position noise std [m].")
    velocity_sigma_m_s: NonNegativeFloat = Field(0.0, description="Velocity noise std [m/s].")


class FaultsConfig(StrictModel):
    """Offline faults."""

    comm_loss: list[CommLossWindow] = Field(default_factory=list)
    noise: NoiseConfig | None = None


class OutputsConfig(StrictModel):
    """What ``simulate`` writes."""

    timeseries_period_s: PositiveFloat | None = Field(
        None, description="Row spacing of timeseries.csv [s]; null = every law sample."
    )
    plots: bool = Field(True, description="Write PNG plots.")
    snapshot_times_s: list[NonNegativeFloat] | None = Field(
        None, description="Times of the formation snapshots [s]; null = 5 evenly spaced."
    )


class GeofenceConfig(StrictModel):
    """Vertical cylinder (``radius_m``) or convex polygon (``polygon_ne_m``), plus an
    altitude band, in the mission frame. Setpoints that would leave it are clamped; a
    vehicle found outside triggers ``breach_action`` (``fly``)."""

    center_ne_m: Vec2 = Field((0.0, 0.0), description="Cylinder axis (North, East) [m].")
    radius_m: PositiveFloat | None = Field(None, description="Cylinder radius [m].")
    polygon_ne_m: list[Vec2] | None = Field(
        None, min_length=3, description="Convex polygon vertices (North, East) [m], in order."
    )
    min_alt_m: FiniteFloat = Field(description="Floor, height above the mission origin [m].")
    max_alt_m: FiniteFloat = Field(description="Ceiling, height above the mission origin [m].")
    horizon_s: PositiveFloat = Field(2.0, description="Look-ahead of the clamp [s].")
    breach_action: Literal["report", "hold", "land", "rtl"] = Field(
        "hold",
        description="fly: a vehicle outside the fence is reported and, unless 'report', leaves "
        "the formation and is told to hold, land or return (the leader: failsafe.leader_loss).",
    )

    @model_validator(mode="after")
    def _shape(self) -> GeofenceConfig:
        if self.max_alt_m <= self.min_alt_m:
            raise ValueError("max_alt_m must be above min_alt_m")
        if (self.radius_m is None) == (self.polygon_ne_m is None):
            raise ValueError("give exactly one of radius_m (cylinder) and polygon_ne_m (polygon)")
        if self.polygon_ne_m is not None:
            p = self.polygon_ne_m
            cross = [
                (p[(k + 1) % len(p)][0] - p[k][0]) * (p[(k + 2) % len(p)][1] - p[(k + 1) % len(p)][1])
                - (p[(k + 1) % len(p)][1] - p[k][1]) * (p[(k + 2) % len(p)][0] - p[(k + 1) % len(p)][0])
                for k in range(len(p))
            ]
            if not (all(c > 0 for c in cross) or all(c < 0 for c in cross)):
                raise ValueError("polygon_ne_m must be a convex polygon with its vertices in order")
        return self


class SafetyConfig(StrictModel):
    """The safety layer applied to every setpoint after the law (gcs_formation.safety)."""

    # bool in the annotation: YAML's bare on/off arrive as booleans (the loader lets
    # booleans into boolean fields only); the validator turns them into the names
    separation: Literal["on", "off"] | bool = Field(
        "on",
        description="'off' switches the separation shield off whatever min_separation_m says "
        "(fly says so on the console); 'on' (the default) runs it when min_separation_m is "
        "set. YAML's bare on/off are accepted.",
    )
    min_separation_m: PositiveFloat | None = Field(
        2.0,
        description="Minimum 3-D distance kept between any two vehicles [m], centre to "
        "centre, in continuous time, by the braking-backup shield (accounts for the vehicles' "
        "velocity lag and their speed and acceleration limits), on the positions the vehicles "
        "report: not GNSS error, a vehicle that ignores its setpoints, or vertical "
        "takeoff/landing columns (fly checks the spots apart and spreads before landing "
        "instead). Default 2 m: two 0.7 m quadcopters (rotor tip to tip) plus 1.3 m for what "
        "the reported positions do not show (real ArduCopter SITL holds our formations to "
        "0.01-0.04 m, PX4 SIH wanders up to 0.4 m off its own path, relative error between two "
        "GNSS receivers is typically under 1 m). null or separation: off = no shield. "
        "Transitions between phases are planned this far apart.",
    )
    geofence: GeofenceConfig | None = Field(None, description="Geofence; null = none.")

    @field_validator("separation", mode="after")
    @classmethod
    def _yaml_on_off(cls, value: object) -> object:
        if value is True:
            return "on"
        if value is False:
            return "off"
        return value

    @property
    def separation_m(self) -> float | None:
        """The distance the shield keeps [m], None when separation is off."""
        return None if self.separation == "off" else self.min_separation_m


class FailsafeLadder(StrictModel):
    """What happens to one vehicle whose link goes quiet, by time since its last report.

    Up to ``flight.link_timeout_s`` nothing; then *predict*: the law carries on with the
    vehicle's state extrapolated (DES followers run their leader estimator); after
    ``hold_after_s`` the vehicle leaves the formation and is told to hold (ArduPilot BRAKE,
    PX4 Hold) and no longer gets setpoints; after ``final_after_s`` it is told to land or
    return. Commands are repeated each second (the link may be one-way)."""

    hold_after_s: PositiveFloat = Field(3.0, description="Silence before hold [s].")
    final_after_s: PositiveFloat = Field(10.0, description="Silence before land/RTL [s].")
    final_action: Literal["land", "rtl"] = Field("land", description="Last rung of the ladder.")
    max_prediction_uncertainty_m: PositiveFloat | None = Field(
        None,
        description="A vehicle we only observe (an external leader) leaves the formation "
        "(hold) before hold_after_s once its prediction's uncertainty, a t^2 / 2 from the rms "
        "manoeuvre a it flew beyond a constant turn, passes this [m]; null: by time alone.",
    )

    @model_validator(mode="after")
    def _order(self) -> FailsafeLadder:
        if self.final_after_s <= self.hold_after_s:
            raise ValueError("final_after_s must be after hold_after_s")
        return self


class FailsafeConfig(StrictModel):
    """Watchdogs and failsafe policies of ``fly`` (times in simulated seconds)."""

    heartbeat_timeout_s: PositiveFloat = Field(
        3.0,
        description="A HEARTBEAT older than this is reported (event heartbeat_lost) [s]; the "
        "ladder itself runs on the age of the vehicle's positions.",
    )
    ladder: FailsafeLadder = Field(default_factory=FailsafeLadder, description="Default ladder.")
    per_vehicle: dict[SystemId, FailsafeLadder] = Field(
        default_factory=dict, description="Ladder overrides by vehicle id."
    )
    leader_loss: Literal["hold", "land", "virtual", "promote"] = Field(
        "hold",
        description="When the fleet leader reaches 'hold': every vehicle holds, every vehicle "
        "lands, the followers carry on behind a virtual leader computed here from the "
        "leader's last state and its scripted profile (an external leader's: from where it "
        "was predicted, braking to a hover), or the next vehicle of the succession "
        "takes the lead and the formation is re-derived among the survivors (pigeon: the "
        "superiors of eq. (2)). Never silent: each is an event.",
    )
    succession: list[SystemId] | None = Field(
        None,
        description="leader_loss 'promote': who takes the lead, first choice first; null = the "
        "pigeon hierarchy order (formation.order), else the fleet order.",
    )
    graph_split: Literal["hold", "land", "continue"] = Field(
        "hold",
        description="Back-stepping: when lost vehicles leave a survivor without an information "
        "path from a pinned vehicle.",
    )
    stall_margin_s: PositiveFloat = Field(
        0.5,
        description="A setpoint tick this late means our loop stalled: we stop streaming for good "
        "so the autopilots' own timeouts (GUID_TIMEOUT, COM_OF_LOSS_T) act, then land [s].",
    )
    rtl_altitude_base_m: PositiveFloat = Field(15.0, description="RTL altitude of the first vehicle [m].")
    rtl_altitude_step_m: NonNegativeFloat = Field(
        3.0, description="Extra RTL altitude per vehicle in mission order, so returns do not meet [m]."
    )

    def ladder_for(self, vehicle_id: int) -> FailsafeLadder:
        return self.per_vehicle.get(vehicle_id, self.ladder)


class Mission(StrictModel):
    """A whole mission file."""

    schema_version: Literal[1, 2] = Field(
        description="Schema version: 1, or 2 for a mission in phases (every v1 file loads unchanged)."
    )
    name: str = Field(min_length=1, description="Short name.")
    description: str = Field("", description="Free text.")
    vehicles: list[VehicleConfig] = Field(min_length=1)
    leader: LeaderConfig
    formation: FormationConfig
    timing: TimingConfig
    faults: FaultsConfig = Field(default_factory=FaultsConfig)
    outputs: OutputsConfig = Field(default_factory=OutputsConfig)
    safety: SafetyConfig = Field(default_factory=SafetyConfig)
    flight: FlightConfig = Field(default_factory=FlightConfig)
    failsafe: FailsafeConfig = Field(default_factory=FailsafeConfig)
    phases: list[PhaseConfig] | None = Field(
        None,
        min_length=2,
        description="Schema v2: the formation's geometry phase by phase (the law and gains are "
        "the formation section's); null = one phase, the formation section's.",
    )
    transition: TransitionConfig = Field(
        default_factory=TransitionConfig, description="Schema v2: how vehicles fly between phases."
    )

    @model_validator(mode="after")
    def _phases_are_v2(self) -> Mission:
        if self.phases is not None and self.schema_version < 2:
            raise ValueError("phases need schema_version: 2")
        return self

    @property
    def vehicle_ids(self) -> tuple[int, ...]:
        return tuple(v.id for v in self.vehicles)

    def phase_formation(self, k: int) -> FormationConfig:
        """The formation flown in phase ``k``: the phase's own section, or the mission's with
        the phase's geometry."""
        if self.phases is None:
            if k != 0:
                raise IndexError(f"a mission without phases has phase 0 only, not {k}")
            return self.formation
        phase = self.phases[k]
        if phase.formation is not None:
            return phase.formation
        if not phase.has_geometry:
            return self.formation
        geometry: dict[str, object] = {"shape": phase.shape}
        if isinstance(self.formation, DesFormation):
            geometry["setpoints_body_m"] = phase.setpoints_body_m
        elif isinstance(self.formation, BacksteppingFormation):
            geometry["offsets_ned_m"] = phase.offsets_ned_m
        return self.formation.model_copy(update=geometry)

    @property
    def turns_with_leader_heading(self) -> bool:
        """A formation of the mission (or of one of its phases) turns with the heading the
        leader reports (``formation.frame: heading``): a flight must then track headings."""
        count = 1 if self.phases is None else len(self.phases)
        return any(getattr(self.phase_formation(k), "frame", None) == "heading" for k in range(count))

    def phase_mission(self, k: int) -> Mission:
        """This mission with phase ``k``'s formation as its only one (what its law is built from)."""
        return self.model_copy(update={"formation": self.phase_formation(k), "phases": None})
