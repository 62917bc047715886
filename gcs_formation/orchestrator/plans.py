"""The flight's choreography as data: the phases, each vehicle's steps, the fleet's transits.

Per-vehicle phases (set-up, launch, landing) are lists of :mod:`~gcs_formation.orchestrator.steps`
that the runner advances for every vehicle at once; fleet-wide ones (to the entry points,
the run-up, apart before landing) are :class:`Transit` s flown on the setpoint stream.
Every number comes from the mission: ``flight.setup_timeout_s``, ``flight.timeouts``,
``flight.takeoff``, ``flight.entry`` (see docs/mission-schema.md for why each default).

Frames and units: positions NED [m] in the mission frame, velocities NED [m/s], altitudes
above the vehicle's home [m], times [s] on the runner's clock.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from typing import TypeAlias, cast

import numpy as np

from gcs_formation.autopilots import AutopilotAdapter
from gcs_formation.autopilots.base import request_message
from gcs_formation.autopilots.mavlink_ids import MSG_HOME_POSITION
from gcs_formation.mavlink.messages import Setpoint
from gcs_formation.mavlink.vehicle import VehicleSession
from gcs_formation.mission.schema import FlightConfig, Mission, VelocityLimitsConfig
from gcs_formation.orchestrator.core import FleetObservation
from gcs_formation.orchestrator.steps import (
    ActionStep,
    CommandStep,
    DelayStep,
    ParamStep,
    Step,
    StreamsStep,
    WaitStep,
)
from gcs_formation.safety import SetpointShaper

# A step's check of one vehicle (what the lambdas below bind their loop variables into)
_Check: TypeAlias = Callable[[VehicleSession], bool]
#: setpoints of a transit for one stream tick, by vehicle id: (now [s], the fleet) -> setpoints
TransitCommand: TypeAlias = Callable[[float, FleetObservation], dict[int, Setpoint]]
#: the transit's own setpoints shaped by the safety layer: (the fleet, velocities (n, 3)) -> setpoints
_Shaped: TypeAlias = Callable[[FleetObservation, np.ndarray], dict[int, Setpoint]]


class Phase(StrEnum):
    """Where the flight (or one vehicle) is; the values are what events and reports say."""

    UNDISCOVERED = "undiscovered"
    DISCOVERED = "discovered"
    DISCOVERY = "discovery"
    PREPARE = "prepare"
    LAUNCH = "launch"
    ENTRY = "entry"
    FORMATION = "formation"
    SPREAD = "end:spread"
    END_LAND = "end:land"
    END_RTL = "end:rtl"
    END_HOLD = "end:hold"

    @classmethod
    def end(cls, action: str) -> Phase:
        """The end phase of ``action`` ('land', 'rtl' or 'hold')."""
        return cls(f"end:{action}")


@dataclass(frozen=True)
class Transit:
    """A fleet-wide stage flown on the setpoint stream: ``command`` each stream tick until
    ``done(now_s, fleet)``; past ``timeout_s`` the runner raises, quoting ``what``."""

    what: str
    command: TransitCommand
    done: Callable[[float, FleetObservation], bool]
    timeout_s: float


# --------------------------------------------------------------------------- vehicle steps


def setup_steps(adapter: AutopilotAdapter, row: int, mission: Mission, *, observed_only: bool) -> list[Step]:
    """Parameters (none for a vehicle we only observe), streams and the home of the vehicle
    in mission row ``row``."""
    flight, fs = mission.flight, mission.failsafe
    timeout = flight.setup_timeout_s
    # staggered RTL altitudes, so vehicles returning together do not meet
    rtl_alt_m = fs.rtl_altitude_base_m + row * fs.rtl_altitude_step_m
    params = {} if observed_only else {**adapter.setup_params(), **adapter.rtl_altitude_params(rtl_alt_m)}
    # parameters first: they are taken at once, while streams of positions wait for the
    # autopilot's EKF (a real ArduCopter: ~40 s after boot)
    steps: list[Step] = [
        ParamStep(name, value, *adapter.param_on_wire(name, value), adapter.param_from_wire, timeout)
        for name, value in params.items()
    ]
    # status first (it comes at once), then the home (when the EKF has an origin: a vehicle
    # that never gets one fails there, saying so), then the positions
    streams = adapter.stream_requests(flight.telemetry_rate_hz)
    steps.append(StreamsStep([r for r in streams if not r.needs_position], timeout))
    steps.append(
        CommandStep(
            request_message(MSG_HOME_POSITION),
            lambda v: v.home is not None,
            timeout,
            hint=lambda v: (
                "the vehicle has no home yet (no GPS fix / EKF origin"
                + ("; its pre-arm checks are failing)" if v.prearm_ok is False else ")")
            ),
        )
    )
    steps.append(StreamsStep([r for r in streams if r.needs_position], timeout))
    return steps


def external_leader_steps(flight: FlightConfig) -> list[Step]:
    """A leader flown by its pilot: we only wait for it to be airborne."""
    alt_m = flight.takeoff.external_airborne_alt_m
    return [
        WaitStep(
            "external leader airborne (flown by its pilot)",
            lambda v: v.armed and (v.altitude_above_home_m() or 0.0) > alt_m,
            flight.setup_timeout_s,
        )
    ]


def launch_steps(
    adapter: AutopilotAdapter,
    alt_m: float,
    home_amsl_m: float,
    flight: FlightConfig,
    hover: Callable[[VehicleSession], None],
) -> list[Step]:
    """Mode, arm, take off to ``alt_m`` above home, ``hover`` under our setpoints, then the
    formation mode. Mode and arming are retried for the whole set-up time: a real
    ArduCopter needs ~40 s of EKF/GPS warm-up and refuses both until then, saying why in a
    STATUSTEXT that the error quotes if it never comes good."""
    ad, timeout, tk = adapter, flight.setup_timeout_s, flight.takeoff
    reached_m = alt_m - max(tk.alt_tolerance_m, tk.alt_tolerance_fraction * alt_m)
    climb_s = max(flight.timeouts.climb_min_s, flight.timeouts.climb_s_per_m * alt_m)
    steps: list[Step] = [
        CommandStep(
            ad.takeoff_mode(), cast(_Check, lambda v, a=ad: a.in_takeoff_mode(v.custom_mode or 0)), timeout
        ),
        CommandStep(ad.arm(), lambda v: v.armed, timeout),
        CommandStep(
            ad.takeoff(alt_m, home_amsl_m),
            lambda v: (v.altitude_above_home_m() or 0) > tk.airborne_alt_m,
            timeout,
            accept_ack=True,
        ),
        WaitStep(
            f"takeoff altitude {alt_m:.1f} m",
            lambda v: (v.altitude_above_home_m() or 0.0) >= reached_m,
            climb_s,
        ),
        ActionStep("hover under our setpoints", hover),
    ]
    if ad.setpoints_before_formation_mode_s > 0:
        formation_mode_name = ad.mode_name(ad.commanded_mode(ad.formation_mode()))
        steps.append(
            DelayStep(f"stream setpoints before {formation_mode_name}", ad.setpoints_before_formation_mode_s)
        )
    steps.append(
        CommandStep(
            ad.formation_mode(),
            cast(_Check, lambda v, a=ad: a.in_formation_mode(v.custom_mode or 0)),
            timeout,
        )
    )
    return steps


def landing_steps(adapter: AutopilotAdapter, action: str, flight: FlightConfig) -> list[Step]:
    """The end ``action`` ('land', 'rtl', 'hold') commanded; for land and RTL, then down."""
    ad = adapter
    spec = {"land": ad.land, "rtl": ad.rtl, "hold": ad.hold}[action]()
    steps: list[Step] = [
        CommandStep(
            spec,
            cast(_Check, lambda v, a=ad, c=spec: a.in_commanded_mode(v.custom_mode, c)),
            flight.setup_timeout_s,
        )
    ]
    if action != "hold":
        # disarmed, not only on the ground: ArduCopter and PX4 report ON_GROUND
        # (EXTENDED_SYS_STATE) at touchdown and disarm a few seconds later
        steps.append(WaitStep("landed and disarmed", lambda v: not v.armed, flight.timeouts.landing_s))
    return steps


# --------------------------------------------------------------------------- fleet transits


def initial_state(mission: Mission) -> tuple[np.ndarray, np.ndarray]:
    """Mission initial positions (n, 3) and velocities (n, 3), mission frame."""
    pos = np.array([v.initial.position_ned_m for v in mission.vehicles], dtype=float)
    vel = np.array([v.initial.velocity() for v in mission.vehicles], dtype=float)
    return pos, vel


def entry_points(mission: Mission) -> np.ndarray:
    """Where each vehicle waits before the run-up: p0 - v0 * run_up (n, 3), mission frame."""
    pos, vel = initial_state(mission)
    return pos - vel * mission.flight.entry_run_up_s


def run_up_s(mission: Mission, flown: np.ndarray) -> float:
    """How long the run-up lasts [s]: none when every ``flown`` row starts at rest."""
    _, v0 = initial_state(mission)
    return mission.flight.entry_run_up_s if np.abs(v0[flown]).max() > 0 else 0.0


def to_entry_points(mission: Mission, flown: np.ndarray, shaped: _Shaped) -> Transit:
    """The ``flown`` rows (n,) fly to their entry points and stop there."""
    entry = entry_points(mission)
    flight = mission.flight
    vmax, tol = flight.entry_speed_max_m_s, flight.entry

    def arrived(now_s: float, obs: FleetObservation) -> bool:
        gap = np.linalg.norm(obs.pos_ned_m - entry, axis=1)
        still = np.linalg.norm(obs.vel_ned_m_s, axis=1) < tol.arrival_speed_m_s
        return bool(((gap < tol.arrival_radius_m) & still)[flown].all())

    timeout_s = max(
        flight.timeouts.entry_min_s,
        float(np.linalg.norm(entry, axis=1).max() / vmax * flight.timeouts.transit_factor),
    )
    return Transit(
        "flying to the entry points", goto(entry, shaped, tol.goto_gain_1_s, vmax), arrived, timeout_s
    )


def run_up(mission: Mission, shaped: _Shaped, start_s: float, stream_period_s: float) -> Transit:
    """From the entry points onto the mission's initial state, so that mission time 0
    (``start_s`` + ``entry_run_up_s``) finds every vehicle at (p0, v0). It ends half a
    stream period early: the formation's first tick then falls on mission time 0."""
    p0, v0 = initial_state(mission)
    flight = mission.flight
    duration_s, vmax, gain = flight.entry_run_up_s, flight.entry_speed_max_m_s, flight.entry.run_up_gain_1_s
    end_s = start_s + duration_s

    def command(now_s: float, obs: FleetObservation) -> dict[int, Setpoint]:
        t = now_s - start_s - duration_s  # -run_up .. 0
        ref = p0 + v0 * t
        return shaped(obs, v0 + saturate_rows(gain * (ref - obs.pos_ned_m), vmax))

    return Transit(
        "run-up",
        command,
        lambda now_s, obs: now_s >= end_s - 0.5 * stream_period_s,
        duration_s + flight.timeouts.run_up_margin_s,
    )


def apart(
    mission: Mission, targets_ned_m: np.ndarray, rows: list[int], gap_m: float, shaped: _Shaped
) -> Transit:
    """``rows`` fly horizontally to ``targets_ned_m`` (n, 3) (their takeoff spots), the
    farthest ``gap_m`` [m] away; the other rows hold their targets (where they are)."""
    flight = mission.flight
    vmax, radius_m = flight.entry_speed_max_m_s, flight.entry.spread_radius_m

    def spread(now_s: float, obs: FleetObservation) -> bool:
        gap = np.linalg.norm(obs.pos_ned_m[rows, :2] - targets_ned_m[rows, :2], axis=1)
        return bool((gap < radius_m).all())

    timeout_s = flight.timeouts.spread_base_s + flight.timeouts.transit_factor * gap_m / vmax
    command = goto(targets_ned_m, shaped, flight.entry.goto_gain_1_s, vmax)
    return Transit("flying apart before landing", command, spread, timeout_s)


def goto(targets_ned_m: np.ndarray, shaped: _Shaped, gain_1_s: float, vmax_m_s: float) -> TransitCommand:
    """Stream command flying every row toward ``targets_ned_m`` (n, 3) at ``gain_1_s`` [1/s]
    per metre to go, within ``vmax_m_s``."""

    def command(now_s: float, obs: FleetObservation) -> dict[int, Setpoint]:
        return shaped(obs, saturate_rows(gain_1_s * (targets_ned_m - obs.pos_ned_m), vmax_m_s))

    return command


def transit_shaper(mission: Mission, flown: np.ndarray, *, hold_s: float, run_up: bool = False) -> _Shaped:
    """Setpoints of a transit (to the entry points, to the landing spots) for the ``flown``
    rows (n,) heard so far, shaped by the safety layer (separation, fence, acceleration
    limits) within the entry speed: not within the formation's velocity set Pi, whose
    minimum forward speed (pigeon: 1 m/s East) would never let a vehicle stop at its point.
    Rows not flown are obstacles. The ``run_up`` onto the mission's initial state is shaped
    within Pi itself: it must reach the initial velocities (Z-T1: 10-14 m/s), which the
    entry speed (5 m/s) would cap. ``hold_s``: how long a setpoint is held [s]."""
    safety, ids = mission.safety, mission.vehicle_ids
    shaper = (
        SetpointShaper(mission if run_up else _entry_mission(mission), hold_s=hold_s)
        if safety.separation_m or safety.geofence
        else None
    )

    def setpoints(obs: FleetObservation, vel: np.ndarray) -> dict[int, Setpoint]:
        rows = np.flatnonzero(flown & np.isfinite(obs.age_s))
        if shaper is not None and rows.size:
            vel = shaper.shape(obs.pos_ned_m, vel.copy(), rows, obs.vel_ned_m_s)
        return {
            ids[r]: Setpoint(vel_ned_m_s=cast("tuple[float, float, float]", tuple(float(x) for x in vel[r])))
            for r in rows.tolist()
        }

    return setpoints


def _entry_mission(mission: Mission) -> Mission:
    """The mission with every vehicle's velocity set replaced by the entry speed (its
    acceleration limit kept): what the safety layer shapes the entry flight within."""
    vmax = mission.flight.entry_speed_max_m_s
    vehicles = [
        v.model_copy(
            update={
                "limits": VelocityLimitsConfig(max_speed_m_s=vmax, max_accel_m_s2=v.limits.max_accel_m_s2)
            }
        )
        for v in mission.vehicles
    ]
    return mission.model_copy(update={"vehicles": vehicles})


def close_columns(
    ids: tuple[int, ...], rows: list[int], pos_ned_m: np.ndarray, d_min_m: float | None
) -> list[tuple[int, int, float]]:
    """Pairs of ``rows`` (vehicle ids, horizontal distance [m]) closer horizontally than
    ``d_min_m`` (``safety.min_separation_m``): vertical takeoffs or landings there could touch."""
    if d_min_m is None or len(rows) < 2:
        return []
    from scipy.spatial import cKDTree  # a fleet of thousands: no n x n matrix

    ne = pos_ned_m[rows, :2]
    pairs = cKDTree(ne).query_pairs(d_min_m, output_type="ndarray")
    out = []
    for a, b in sorted(pairs.tolist()):
        gap = float(np.linalg.norm(ne[a] - ne[b]))
        if gap < d_min_m:
            out.append((ids[rows[a]], ids[rows[b]], gap))
    return out


def saturate_rows(v: np.ndarray, vmax: float) -> np.ndarray:
    """Each row (n, 3) scaled down to at most ``vmax`` in norm."""
    speed = np.linalg.norm(v, axis=1)
    return v * np.minimum(1.0, vmax / np.maximum(speed, 1e-12))[:, None]
