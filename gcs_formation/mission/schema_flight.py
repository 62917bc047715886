"""Mission schema: how ``fly`` flies (simulator, links, signing, link faults, choreography timeouts).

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
)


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


class TrackingConfig(StrictModel):
    """How the formation's velocities are sent (``flight.tracking``).

    ``position_velocity``: each velocity setpoint carries a position target that integrates
    the velocities commanded (where a vehicle that flew them exactly would be), so the
    autopilot's own position loop removes its velocity loop's deficit; the target is kept
    within ``leash_m`` of the vehicle and the correction within the vehicles' velocity
    limits. ``velocity``: velocities only (what the laws' models fly). Under the separation
    shield the target rides too: the shield charges the position loop's largest correction
    (gain x leash) over each held setpoint, and a vehicle whose setpoint it changes gets
    that velocity alone until it lets go."""

    setpoint: Literal["auto", "position_velocity", "velocity"] = Field(
        "auto",
        description="What each formation setpoint carries; 'auto': position_velocity behind a "
        "DES follower law (whose weak position gain, ~0.2 1/s, leaves a real velocity loop's "
        "deficit standing), and behind backstepping on PX4, whose velocity loop is slow (Z-T1 "
        "at copter scale 6.2-7.2 -> 3.6-4.1 m); velocity for pigeon_apf and for backstepping "
        "elsewhere (back-stepping closes a firm position loop itself: a second one in the "
        "autopilot doubled Z-T1's error at 10 s on the stub, 0.29 -> 0.59 m; pigeon_apf is not "
        "yet measured with targets).",
    )
    leash_m: Annotated[float, Field(gt=0, le=10, allow_inf_nan=False)] = Field(
        1.0,
        description="Largest distance of a position target from the vehicle [m]: about a "
        "second of ArduCopter's velocity lag at 1 m/s; the autopilot flies at most its "
        "position gain (about 1 1/s) times this on top of the velocity.",
    )
    velocity_offset: Literal["auto", "compensate", "ignore"] = Field(
        "auto",
        description="'compensate': each formation velocity is sent in the terms of the vehicle's "
        "own reports: the velocity its autopilot flies is its own estimate, which is what it "
        "reports, and PX4 SIH's wanders 0.1-0.4 m/s off the way its positions move; the "
        "offset and scale learnt between the two (as for the laws' measurements) are undone, "
        "then the velocity is kept within the velocity limits (PX4 SIH diamond 0.75-0.91 -> "
        "0.26-0.51 m). 'ignore': sent as the law commands. 'auto': compensate on PX4, ignore "
        "on ArduPilot (whose reports agree with its positions to 2.5 %; compensated, the "
        "pigeon D-T1 on ArduCopter SITL did not form, 2.06 m where it flies 0.02-0.03 m).",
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
    tracking: TrackingConfig = Field(
        default_factory=TrackingConfig, description="What the formation's setpoints carry."
    )
