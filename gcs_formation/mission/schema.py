"""Mission schema v1 (pydantic). Frozen models, unknown keys rejected.

Frames and units: every position is NED in metres relative to the mission origin, every
velocity NED in m/s, accelerations NED in m/s^2; names carry the unit. Angles are radians
unless the name ends in ``_deg``. Body vectors are FRD (forward, right, down).

Cross-field rules that need the whole mission (ids exist, graphs have spanning trees, ...)
live in :mod:`gcs_formation.mission.checks`, which reports each with its key path.
"""

from __future__ import annotations

import itertools
import math
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

Vec3 = tuple[float, float, float]
Vec2 = tuple[float, float]
PositiveFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegativeFloat = Annotated[float, Field(ge=0, allow_inf_nan=False)]
FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
#: A vehicle's id in the mission (references between sections use it). Ids up to 254 are
#: also the MAVLink system id; larger fleets spread over several links give each vehicle a
#: ``system_id`` (unique per link), so state is keyed by (link, system id), never id alone.
SystemId = Annotated[int, Field(ge=1, le=65535, description="Vehicle id in the mission, 1..65535")]
MavSystemId = Annotated[int, Field(ge=1, le=254, description="MAVLink system id, 1..254")]


class StrictModel(BaseModel):
    """Base: frozen, unknown keys rejected, no NaN/inf."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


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


# --------------------------------------------------------------------------- formation


class NamedShape(StrictModel):
    """A named formation; followers sit behind the leader, offsets FRD in the leader frame.

    ``diamond`` (3 followers): (-2s, 0), (-s, +s), (-s, -s); ``triangle``: (-s, 0),
    (-s, +s), (-s, -s) (these are the BAST setpoints with s = 10 m); ``v``: pairs along two
    rays behind the leader at rank * s;
    ``line_abreast``: alternating right/left at rank * s; ``column``: behind at rank * s.
    """

    name: Literal["diamond", "triangle", "v", "line_abreast", "column"]
    spacing_m: PositiveFloat = Field(description="Spacing s [m].")
    v_half_angle_deg: Annotated[float, Field(gt=0, lt=90)] = Field(
        30.0, description="Half-angle of a 'v' [deg]."
    )


class PigeonGains(StrictModel):
    """Gains of laws.md 1.4/1.5 (paper values by default)."""

    k_p: PositiveFloat = Field(30.0, description="K_p, potential gain.")
    k_v: NonNegativeFloat = Field(0.1, description="K_v, velocity consensus gain [1/s].")
    k_h: NonNegativeFloat = Field(0.5, description="K_h, altitude consensus gain [1/s^2].")
    k_1: NonNegativeFloat = Field(1.0, description="K_1, horizontal scale.")
    k_2: NonNegativeFloat = Field(1.0, description="K_2, vertical scale.")
    w_leader: NonNegativeFloat = Field(1.0, description="w_L, leader-velocity weight [1/s].")
    zeta_xy_1_m2: PositiveFloat | None = Field(
        None, description="zeta_xy of P_att [1/m^2]; null = 4/d^2 (laws.md D4)."
    )
    zeta_z: PositiveFloat = Field(1.0, description="zeta_z of P_att (vertical).")
    mass_kg: PositiveFloat = Field(1.0, description="m in l = V + (tau/m) F (D5) [kg].")
    min_distance_m: PositiveFloat = Field(0.1, description="Clamp of r in the ln potential [m].")


class PigeonSlots(StrictModel):
    """V slots of laws.md (D6): rank-k followers at k*d along two rays at theta."""

    spacing_m: PositiveFloat = Field(7.5, description="d [m].")
    angle_deg: Annotated[float, Field(gt=90, lt=180)] = Field(
        150.0, description="theta between V^1 and P1->Ps [deg], in (90, 180)."
    )
    literal_sides: bool = Field(False, description="Paper's literal sigma_2=+1 (crossing).")


class PigeonFormation(StrictModel):
    """Hierarchical pigeon-inspired APF leader-follower (seed 000, laws.md section 1)."""

    law: Literal["pigeon_apf"]
    variant: Literal["enhanced", "original"] = Field(
        "enhanced", description="'enhanced' (D8/D9) or the Qiu 'original' baseline (D-T2)."
    )
    slots: PigeonSlots = Field(default_factory=PigeonSlots)
    gains: PigeonGains = Field(default_factory=PigeonGains)
    superiors: dict[SystemId, list[SystemId]] | None = Field(
        None, description="N_i per vehicle id; null = eq. (2) generalised to n (D1)."
    )
    order: list[SystemId] | None = Field(
        None, description="Vehicle ids in hierarchy order (1st = leader); null = fleet order."
    )


class DesFormation(StrictModel):
    """DES leader-follower with first-order leader model (seed 001, laws.md section 2)."""

    law: Literal["des_follower"]
    setpoints_body_m: dict[SystemId, Vec2] | None = Field(
        None, description="p_SP,i: desired leader position relative to follower i, FRD [m]."
    )
    shape: NamedShape | None = Field(None, description="Alternative to setpoints_body_m.")
    alpha_range: Annotated[float, Field(gt=0, le=1)] = Field(0.5, description="DES alpha on d.")
    lambda_range: Annotated[float, Field(gt=0, le=1)] = Field(0.5, description="DES lambda on d.")
    alpha_bearing: Annotated[float, Field(gt=0, le=1)] = Field(0.5, description="alpha on theta.")
    lambda_bearing: Annotated[float, Field(gt=0, le=1)] = Field(0.5, description="lambda on theta.")
    forecast_steps: Annotated[int, Field(ge=1)] = Field(10, description="m of the forecast (B3).")
    camera_offset_m: Vec2 = Field((0.15, 0.0), description="Camera lever arm l, FRD [m].")
    a_y: Annotated[float, Field(ge=0, lt=1)] = Field(0.3, description="A_y of (B9).")
    v_max_m_s: Vec2 = Field((3.0, 3.0), description="(V_xm, V_ym) of (B9) [m/s].")
    d_max_m: tuple[PositiveFloat, PositiveFloat] = Field(
        (15.0, 15.0), description="(D_xm, D_ym) of (B8) [m]."
    )
    use_prediction: bool = Field(False, description="epsilon = forecast error (use_pred).")
    estimator: Literal["leader_model", "off", "hold_last", "kalman"] = Field(
        "leader_model",
        description="Leader-velocity estimate while the link is lost: first-order model "
        "(B12-B17), zero ('off'), last received ('hold_last') or a filterpy Kalman filter.",
    )
    leader_model_tau_s: tuple[PositiveFloat, PositiveFloat] = Field(
        (0.2, 0.2), description="T_m = (tau_x, tau_y) of (B14) [s]."
    )
    estimator_gain_1_s: tuple[PositiveFloat, PositiveFloat] | None = Field(
        None, description="K = (K_x, K_y) of (B13) [1/s]; null = 1/tau."
    )
    kalman_accel_noise_m_s2: PositiveFloat = Field(
        0.05, description="Kalman: white-acceleration noise density of the leader [m/s^2]."
    )
    kalman_position_noise_m: PositiveFloat = Field(
        0.05, description="Kalman: std of the camera-derived leader position [m]."
    )
    altitude_ref_m: FiniteFloat = Field(10.0, description="h_ref of 2.8 [m above origin].")
    altitude_gain_1_s: PositiveFloat = Field(1.0, description="k_h of 2.8 [1/s].")
    altitude_rate_max_m_s: PositiveFloat = Field(1.0, description="Climb-rate saturation [m/s].")
    yaw_deg: dict[SystemId, float] | None = Field(
        None, description="Fixed yaw delta_i per vehicle [deg]; null = initial yaw."
    )

    @model_validator(mode="after")
    def _one_geometry(self) -> DesFormation:
        if (self.setpoints_body_m is None) == (self.shape is None):
            raise ValueError("give either setpoints_body_m or shape, exactly one")
        return self


class GraphConfig(StrictModel):
    """Communication graph: a_ij = 1 means vehicle i receives from vehicle j."""

    kind: Literal["complete", "ring", "edges"] = Field(
        "complete", description="complete (bidirectional), directed ring, or explicit edges."
    )
    edges: list[tuple[SystemId, SystemId]] | None = Field(
        None, description="For kind 'edges': [i, j] pairs, i receives from j."
    )
    pinned: list[SystemId] = Field(min_length=1, description="Vehicles that receive the leader (b_i = 1).")

    @model_validator(mode="after")
    def _edges_for_edges(self) -> GraphConfig:
        if (self.kind == "edges") != (self.edges is not None):
            raise ValueError("edges are given exactly when kind is 'edges'")
        return self


class BacksteppingFormation(StrictModel):
    """Back-stepping consensus tracking of a virtual leader (seed 002, laws.md section 3)."""

    law: Literal["backstepping"]
    offsets_ned_m: dict[SystemId, Vec3] | None = Field(
        None, description="Delta_i: formation offsets from the leader, NED [m]."
    )
    shape: NamedShape | None = Field(None, description="Alternative to offsets_ned_m.")
    graph: GraphConfig
    alpha_1_s: PositiveFloat = Field(2.0, description="alpha_i of (Z5) [1/s].")
    lambda_speed_1_s: PositiveFloat = Field(2.0, description="lambda_v of (Z9) [1/s].")
    lambda_flight_path_1_s: PositiveFloat = Field(2.0, description="lambda_gamma [1/s].")
    lambda_course_1_s: PositiveFloat = Field(2.0, description="lambda_chi [1/s].")
    feedforward: bool = Field(True, description="Include dp_r/dt in (Z5) (Z-T2 drops it).")
    inner_loop: Literal["backstepping", "lead", "accel_ff"] = Field(
        "backstepping",
        description="'backstepping': (Z8/Z9) for the Z1 model; 'lead': v = u + tau_ap du/dt "
        "(S2); 'accel_ff': v = u with acceleration feed-forward du/dt.",
    )
    model_tau_s: Vec3 = Field(
        (0.1, 0.1, 0.1), description="(tau_v, tau_gamma, tau_chi) the inner loop inverts [s]."
    )
    tau_ap_s: PositiveFloat = Field(0.1, description="Autopilot velocity lag for 'lead' [s].")

    @model_validator(mode="after")
    def _one_geometry(self) -> BacksteppingFormation:
        if (self.offsets_ned_m is None) == (self.shape is None):
            raise ValueError("give either offsets_ned_m or shape, exactly one")
        return self


FormationConfig = Annotated[
    PigeonFormation | DesFormation | BacksteppingFormation, Field(discriminator="law")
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

    min_separation_m: PositiveFloat | None = Field(
        None,
        description="Minimum 3-D distance kept between any two vehicles [m], in continuous "
        "time, by the braking-backup shield (accounts for the vehicles' velocity lag and "
        "their speed and acceleration limits); null = off. Off by default: it leaves every "
        "paper mission's run unchanged when on, but its cost grows with the pairs that could "
        "meet while braking (bench/shield_cost.py: 0.05-0.45 ms per law sample cruising, 4-250 "
        "vehicles; up to 0.1-1 s for fast fleets of 250; see safety/shield.py).",
    )
    geofence: GeofenceConfig | None = Field(None, description="Geofence; null = none.")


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
        "leader's last state and its scripted profile, or the next vehicle of the succession "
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


class GeoOrigin(StrictModel):
    """Geodetic origin of the mission's NED frame."""

    lat_deg: Annotated[float, Field(ge=-90, le=90)] = Field(description="Latitude [deg].")
    lon_deg: Annotated[float, Field(ge=-180, le=180)] = Field(description="Longitude [deg].")
    alt_amsl_m: FiniteFloat = Field(description="Ground altitude AMSL at the origin [m].")


class SigningConfig(StrictModel):
    """MAVLink 2 message signing of ``fly`` (``flight.signing``; null = unsigned).

    The mission names where the 32-byte secret key is, never the key: a file or an
    environment variable holding 32 raw bytes, 64 hex digits or a passphrase line (key =
    SHA-256 of it, as ArduPilot/MAVProxy ``signing setup``). Everything we send is signed;
    telemetry with a bad or replayed signature is refused, unsigned telemetry too unless
    ``accept_unsigned_telemetry``. The embedded stub gets the same key source and requires
    signatures.
    """

    key_file: str | None = Field(
        None,
        min_length=1,
        description="Key file path (no unit); relative paths are relative to the mission file.",
    )
    key_env: str | None = Field(
        None,
        pattern=r"^[A-Za-z_][A-Za-z0-9_]*$",
        description="Name of the environment variable holding the key (no unit).",
    )
    link_id: int = Field(
        0, ge=0, le=255, description="Link id written into our signatures, 0..255 (no unit)."
    )
    accept_unsigned_telemetry: bool = Field(
        False,
        description="Accept unsigned frames from vehicles that do not sign (badly signed or "
        "replayed frames are refused regardless).",
    )

    @model_validator(mode="after")
    def _one_source(self) -> SigningConfig:
        if (self.key_file is None) == (self.key_env is None):
            raise ValueError("give the key as key_file or key_env, exactly one")
        return self


Probability = Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)]


class LinkFaultsConfig(StrictModel):
    """Faults of every vehicle's link in a simulated flight (``flight.link_faults``).

    The embedded stub applies them itself; in front of real SITL instances ``fly`` puts a
    lossy UDP relay (``python -m sitl_stub.relay``). Deterministic under ``seed``. Never
    applied to ``--connect`` links (real vehicles have real links).
    """

    loss: Probability = Field(0.0, description="Loss probability each way, 0..1 (no unit).")
    loss_up: Probability | None = Field(None, description="GCS->vehicle loss (default: loss).")
    loss_down: Probability | None = Field(None, description="Vehicle->GCS loss (default: loss).")
    latency_s: Annotated[float, Field(ge=0, le=10, allow_inf_nan=False)] = Field(
        0.0, description="One-way delay, each way [s, simulated time]."
    )
    jitter_s: Annotated[float, Field(ge=0, le=10, allow_inf_nan=False)] = Field(
        0.0, description="Extra uniform delay in [0, jitter_s] [s]."
    )
    seed: int = Field(0, ge=0, description="Seed of the loss and jitter draws (no unit).")

    @property
    def loss_up_p(self) -> float:
        return self.loss if self.loss_up is None else self.loss_up

    @property
    def loss_down_p(self) -> float:
        return self.loss if self.loss_down is None else self.loss_down


class FlightTimeouts(StrictModel):
    """How long each stage of ``fly``'s choreography may take [s, simulated] (``flight.timeouts``).

    A stage that overruns fails the flight, quoting what it waited for, and the vehicles
    land; the spread before landing lands anyway. The set-up steps (discovery, parameters,
    streams, mode, arming, the takeoff command) have ``flight.setup_timeout_s``.
    """

    climb_min_s: PositiveFloat = Field(
        60.0,
        description="The climb to the takeoff altitude h may take max(``climb_min_s``, "
        "``climb_s_per_m`` h) [s]: at least a minute, for an autopilot whose takeoff starts "
        "slowly (spool-up, takeoff checks).",
    )
    climb_s_per_m: PositiveFloat = Field(
        3.0,
        description="See ``climb_min_s`` [s/m]: a climb at a third of a metre per second, "
        "several times slower than ArduCopter's (2.5 m/s) and PX4's (1.5 m/s) default "
        "takeoff speeds.",
    )
    entry_min_s: PositiveFloat = Field(
        120.0,
        description="The flight to the entry points may take max(``entry_min_s``, "
        "``transit_factor`` d / ``entry_speed_max_m_s``) [s], d the longest distance of an "
        "entry point from the origin: vehicles shaped around one another are slower than "
        "the straight line.",
    )
    transit_factor: Annotated[float, Field(ge=1, allow_inf_nan=False)] = Field(
        3.0,
        description="Slack on the straight-line time of the transits, to the entry points "
        "(``entry_min_s``) and apart before landing (``spread_base_s``) (no unit).",
    )
    run_up_margin_s: PositiveFloat = Field(
        5.0,
        description="The run-up may take ``entry_run_up_s`` plus this [s] (a loop that falls "
        "behind the clock).",
    )
    formation_margin_s: PositiveFloat = Field(
        30.0,
        description="The formation must have finished ``timing.duration_s`` plus this after "
        "it started [s]: the law catches up late samples, a stalled law never finishes.",
    )
    spread_base_s: PositiveFloat = Field(
        30.0,
        description="Flying apart before landing may take this plus ``transit_factor`` g / "
        "``entry_speed_max_m_s`` [s], g the longest distance to fly; then they land anyway.",
    )
    landing_s: PositiveFloat = Field(
        300.0,
        description="Once in its land or RTL mode, a vehicle must be landed and disarmed "
        "within this [s]: room for an RTL's flight home and a slow final descent "
        "(ArduCopter LAND_SPEED: 0.5 m/s).",
    )


class TakeoffConfig(StrictModel):
    """Altitudes of ``fly``'s takeoff (``flight.takeoff``), above each vehicle's home [m]."""

    min_alt_m: PositiveFloat = Field(
        2.0,
        description="Lowest takeoff altitude [m]: a vehicle whose entry point is lower still "
        "climbs this high first, out of the ground effect, before it flies sideways.",
    )
    airborne_alt_m: PositiveFloat = Field(
        0.5,
        description="The takeoff command counts as done once the vehicle is this high [m], "
        "even if its acknowledgement was lost: above the ground noise of the altitude estimate.",
    )
    alt_tolerance_m: NonNegativeFloat = Field(
        0.5,
        description="The takeoff altitude h counts as reached from h - max(``alt_tolerance_m``, "
        "``alt_tolerance_fraction`` h) [m]: autopilots level off short of it.",
    )
    alt_tolerance_fraction: Annotated[float, Field(ge=0, lt=1, allow_inf_nan=False)] = Field(
        0.05,
        description="See ``alt_tolerance_m`` (no unit): a high takeoff levels off further short.",
    )
    external_airborne_alt_m: PositiveFloat = Field(
        1.0,
        description="An external leader (``leader.external``) counts as airborne once armed "
        "and this high [m]: its pilot has taken off.",
    )


class EntryConfig(StrictModel):
    """Gains and tolerances of ``fly``'s transits (``flight.entry``): to the entry points,
    the run-up onto the mission's initial state, and apart before landing. The velocity
    toward a point (in the run-up: the correction on top of the initial velocity) is
    saturated at ``entry_speed_max_m_s``."""

    goto_gain_1_s: PositiveFloat = Field(
        0.6,
        description="Velocity per metre still to go, toward an entry point or a landing spot "
        "[1/s]: no overshoot for a first-order velocity lag up to 1/(4 k), 0.42 s at 0.6.",
    )
    run_up_gain_1_s: PositiveFloat = Field(
        1.0,
        description="Velocity per metre of run-up tracking error, on top of the initial "
        "velocity fed forward [1/s]: firmer than ``goto_gain_1_s``, the run-up has "
        "``entry_run_up_s`` to meet a moving reference.",
    )
    arrival_radius_m: PositiveFloat = Field(
        1.0,
        description="A vehicle is at its entry point within this distance [m] and below "
        "``arrival_speed_m_s``.",
    )
    arrival_speed_m_s: PositiveFloat = Field(
        0.5,
        description="See ``arrival_radius_m`` [m/s]: the run-up starts from a hover, so each "
        "vehicle meets its initial state at mission time 0.",
    )
    spread_radius_m: PositiveFloat = Field(
        0.5,
        description="Before landing, a vehicle flying apart is over its takeoff spot within "
        "this horizontal distance [m] (the spots were found ``safety.min_separation_m`` apart "
        "before takeoff).",
    )


class FlightConfig(StrictModel):
    """How ``gcs-formation fly`` flies the mission on MAVLink vehicles.

    The mission frame's origin is ``origin`` on the ground; a mission position with
    down = -h is h metres above that ground. ``frame_height_m`` lifts the whole mission
    frame (for paper missions written about z = 0).
    """

    autopilot: Literal["ardupilot", "px4"] = Field(
        "ardupilot", description="Firmware of the vehicles (and of the embedded stub)."
    )
    simulator: Literal["embedded", "ardupilot_sitl", "px4_sitl", "none"] = Field(
        "embedded",
        description="'embedded': start the bundled sitl_stub; 'ardupilot_sitl' / 'px4_sitl': start "
        "one real ArduCopter / PX4 SIH SITL per vehicle (binary from --sitl-binary or the "
        "environment); 'none': fly the vehicles named by connections / --connect.",
    )
    connections: dict[SystemId, str] | None = Field(
        None, description="Connection string per vehicle id (udpin:H:P, udpout:H:P, tcp:H:P, DEV,BAUD)."
    )
    origin: GeoOrigin | None = Field(
        None,
        description="Geodetic origin; null = ArduPilot SITL's default home (embedded) or "
        "the first vehicle's home (real vehicles).",
    )
    frame_height_m: NonNegativeFloat = Field(0.0, description="Height of the mission frame [m].")
    entry_run_up_s: NonNegativeFloat = Field(
        5.0,
        description="Run-up before mission time 0 that brings each vehicle to its initial "
        "position and velocity together [s]; 0 = start from hover at the initial positions.",
    )
    entry_speed_max_m_s: PositiveFloat = Field(
        5.0, description="Speed limit while flying to the entry points [m/s]."
    )
    end_action: Literal["land", "rtl", "hold"] = Field("land", description="What to do at the end.")
    setup_timeout_s: PositiveFloat = Field(
        120.0, description="Discovery, readiness, arming and takeoff must finish within this [s]."
    )
    link_timeout_s: PositiveFloat = Field(
        1.0, description="A vehicle unheard for this long counts as a lost link [s]."
    )
    telemetry_rate_hz: Annotated[float, Field(ge=1, le=100)] = Field(
        20.0, description="Position telemetry rate requested from each vehicle [Hz]."
    )
    speedup: PositiveFloat = Field(1.0, description="Embedded simulator speed-up (time scale).")
    stub_warmup_s: NonNegativeFloat = Field(
        5.0, description="Embedded stub: simulated EKF/GPS warm-up before arming is allowed [s]."
    )
    signing: SigningConfig | None = Field(
        None, description="MAVLink 2 signing (key file or variable, link id); null = unsigned."
    )
    link_faults: LinkFaultsConfig | None = Field(
        None, description="Simulated link loss/latency of every vehicle (simulators only); null = none."
    )
    timeouts: FlightTimeouts = Field(
        default_factory=FlightTimeouts, description="How long each stage of the choreography may take."
    )
    takeoff: TakeoffConfig = Field(default_factory=TakeoffConfig, description="Takeoff altitudes.")
    entry: EntryConfig = Field(
        default_factory=EntryConfig, description="Gains and tolerances of the transits."
    )


class Mission(StrictModel):
    """A whole mission file."""

    schema_version: Literal[1] = Field(description="Schema version; this reader knows 1.")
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

    @property
    def vehicle_ids(self) -> tuple[int, ...]:
        return tuple(v.id for v in self.vehicles)
