"""Mission schema: the formation (the three laws, shapes, gains, communication graph).

Frames and units as in :mod:`gcs_formation.mission.schema`.
"""

from __future__ import annotations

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

# --------------------------------------------------------------------------- formation


class NamedShape(StrictModel):
    """A named formation; followers sit behind the leader, offsets FRD in the leader frame.

    ``diamond`` (3 followers): (-2s, 0), (-s, +s), (-s, -s); ``triangle``: (-s, 0),
    (-s, +s), (-s, -s) (these are the BAST setpoints with s = 10 m); ``v``: pairs along two
    rays behind the leader at rank * s;
    ``line_abreast``: alternating right/left at rank * s; ``column``: behind at rank * s;
    ``grid``: rows of ceil(sqrt(n)) behind the leader, s apart, centred on its track;
    ``circle``: a ring of radius s about the leader, the first follower behind it, the
    others at equal angles from it.
    """

    name: Literal["diamond", "triangle", "v", "line_abreast", "column", "grid", "circle"]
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
    frame: Literal["fixed", "course", "heading"] = Field(
        "fixed",
        description="'fixed': slots and yaws keep the leader yaw of the mission (the paper); "
        "'course': they turn with the leader's course over ground (each follower yaws at "
        "delta_i - delta_L from it), with the rotational feed-forward omega x r; 'heading': "
        "with the heading the leader reports and its rate (the course where it reports none).",
    )
    course_min_speed_m_s: PositiveFloat = Field(
        0.5, description="'course': below this leader speed the frame holds its yaw [m/s]."
    )
    course_rate_filter_s: PositiveFloat = Field(
        0.5, description="'course': time constant of the course-rate (omega) filter [s]."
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
    frame: Literal["fixed", "course"] = Field(
        "fixed",
        description="'fixed': the offsets are NED, as the paper's (a named shape laid out in "
        "the leader's initial course); 'course': they turn with the virtual leader's course "
        "over ground (given as NED at its initial course), with the feed-forward of their "
        "rotation.",
    )
    course_min_speed_m_s: PositiveFloat = Field(
        0.5, description="'course': below this horizontal leader speed the frame holds [m/s]."
    )

    @model_validator(mode="after")
    def _one_geometry(self) -> BacksteppingFormation:
        if (self.offsets_ned_m is None) == (self.shape is None):
            raise ValueError("give either offsets_ned_m or shape, exactly one")
        return self


FormationConfig = Annotated[
    PigeonFormation | DesFormation | BacksteppingFormation, Field(discriminator="law")
]
