"""Property tests of the safety layer in closed loop: random small fleets, random initial
states (some at the separation limit), formations that make the vehicles cross, each of
the three laws, random speed and acceleration limits; the offline simulation must never
bring two vehicles closer than ``safety.min_separation_m`` and never send a setpoint
outside its speed or acceleration limit.

Tolerance. The shield certifies the *continuous-time* motion of first-order and
perfect-tracking vehicles (its grid charges each interval half the path length both
vehicles can cover on it), and ``simulate`` integrates those models exactly over each
held sample. So the separation is checked on the exact motion, rebuilt at 9 points of
every law period (ends included) from the recorded state and setpoint, against
``d_min - 1e-6`` m: the 1 um only absorbs floating-point round-off (positions ~1e2 m carry
~1e-14 m of error per step), there is no discretisation error to allow for. Setpoint
limits are checked to 1e-9 m/s for the same reason. The 3-DOF point mass is the exception
(see its test): no closed form, so it is checked at the law samples.

Initial states. A state from which no admissible setpoint sequence avoids a collision
(two vehicles 0.1 m outside the limit closing at 10 m/s behind a 1 s lag) cannot be rescued
by any filter. The generator therefore places some pairs just outside d_min and then
scales the velocities' spread about their mean c0 until every pair passes a plain
stopping-distance test (the vehicles' reach when braking to c0 at their acceleration
limit, written out independently of the shield below); that is the precondition of the
guarantee, not a weakening of it.

Runs are short (about 100 law samples) so that one example takes well under 0.3 s; the
examples are derandomized, so CI sees the same ones every time.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gcs_formation.mission.loader import parse_mission
from gcs_formation.simulate import simulate

D_MIN = 2.0
SAMPLES = 100
SETTINGS = settings(
    max_examples=25,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)


# ---------------------------------------------------------------- generation


@st.composite
def fleets(draw: st.DrawFn, n_min: int, n_max: int) -> dict[str, Any]:
    """Vehicles: positions, velocities, lags, limits; a law period."""
    n = draw(st.integers(n_min, n_max))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    period = draw(st.sampled_from([0.05, 0.1, 0.2]))
    # Positions: a random cloud, pushed apart to >= d_min; then a few pairs pulled to the limit.
    pos = rng.uniform(-4.0 * n, 4.0 * n, (n, 3)) * np.array([1.0, 1.0, 0.2])
    for _ in range(200):
        gap = pos[:, None] - pos[None]
        dist = np.linalg.norm(gap, axis=-1) + np.eye(n) * 1e9
        if dist.min() >= D_MIN * 1.05:
            break
        i, j = np.unravel_index(np.argmin(dist), dist.shape)
        push = gap[i, j] / max(dist[i, j], 1e-9) * (D_MIN * 1.1 - dist[i, j]) / 2
        pos[i] += push
        pos[j] -= push
    for _ in range(draw(st.integers(0, 2))):
        i, j = rng.choice(n, 2, replace=False)
        unit = rng.normal(size=3)
        unit /= np.linalg.norm(unit)
        candidate = pos[j] + unit * D_MIN * rng.uniform(1.001, 1.05)
        others = np.delete(pos, [i, j], axis=0)
        if others.size == 0 or np.linalg.norm(others - candidate, axis=1).min() >= D_MIN * 1.05:
            pos[i] = candidate
    kinds = [draw(st.sampled_from(["first_order", "first_order", "perfect"])) for _ in range(n)]
    tau = np.array(
        [
            rng.uniform(0.05, 1.0, 3) if rng.random() < 0.3 else np.full(3, rng.uniform(0.05, 1.0))
            for _ in range(n)
        ]
    )
    tau[np.array(kinds) == "perfect"] = 0.0
    speed = rng.uniform(2.0, 10.0, n)
    accel = np.where(rng.random(n) < 0.7, rng.uniform(1.0, 15.0, n), np.inf)
    vel = rng.normal(0.0, 1.0, (n, 3)) * speed[:, None] * 0.4
    vel *= np.minimum(1.0, 0.8 * speed / np.maximum(np.linalg.norm(vel, axis=1), 1e-9))[:, None]
    vel = _recoverable(pos, vel, tau, accel, period, speed)
    return {
        "n": n,
        "pos": pos,
        "vel": vel,
        "tau": tau,
        "kinds": kinds,
        "speed": speed,
        "accel": accel,
        "period": period,
        "rng": rng,
    }


def _reach_m(dv: np.ndarray, tau: np.ndarray, accel: np.ndarray, period: float) -> np.ndarray:
    """Generous stopping reach of each vehicle braking its setpoint to c0 (from its
    velocity, the first setpoint reference): lag and one held sample, the slew at a_max,
    the setpoint staircase."""
    speed = np.linalg.norm(dv, axis=1)
    slew = np.where(np.isfinite(accel), speed**2 / (2.0 * np.where(np.isfinite(accel), accel, 1.0)), 0.0)
    stair = np.where(np.isfinite(accel), accel * period**2, 0.0)
    return speed * (tau.max(axis=1) + 2.0 * period) + slew + stair


def _recoverable(
    pos: np.ndarray, vel: np.ndarray, tau: np.ndarray, accel: np.ndarray, period: float, speed: np.ndarray
) -> np.ndarray:
    """Scale the velocity spread about its mean until every pair can stop apart."""
    n = pos.shape[0]
    i, j = np.triu_indices(n, 1)
    gap = np.linalg.norm(pos[i] - pos[j], axis=1)
    c0 = vel.mean(axis=0)  # inside every vehicle's speed ball, as the shield's first c
    c0 *= min(1.0, float(speed.min()) / max(float(np.linalg.norm(c0)), 1e-12))
    for _ in range(60):
        reach = _reach_m(vel - c0, tau, accel, period)
        if np.all(gap >= D_MIN + 1.5 * (reach[i] + reach[j])):
            return vel
        vel = c0 + 0.7 * (vel - c0)
    return np.broadcast_to(c0, vel.shape).copy()


def _vehicles(f: dict[str, Any]) -> list[dict[str, Any]]:
    out = []
    for k in range(f["n"]):
        model: dict[str, Any] = (
            {"kind": "perfect"}
            if f["kinds"][k] == "perfect"
            else {"kind": "first_order", "tau_s": f["tau"][k].tolist()}
        )
        limits: dict[str, Any] = {"max_speed_m_s": float(f["speed"][k])}
        if math.isfinite(f["accel"][k]):
            limits["max_accel_m_s2"] = float(f["accel"][k])
        out.append(
            {
                "id": k + 1,
                "model": model,
                "limits": limits,
                "initial": {"position_ned_m": f["pos"][k].tolist(), "velocity_ned_m_s": f["vel"][k].tolist()},
            }
        )
    return out


def _timing(f: dict[str, Any]) -> dict[str, Any]:
    return {"law_period_s": f["period"], "duration_s": SAMPLES * f["period"], "formation_tolerance_m": 0.5}


def _crossing(f: dict[str, Any]) -> np.ndarray:
    """A permutation of the rows without fixed points: every vehicle's goal is another's start."""
    order = f["rng"].permutation(f["n"])
    perm = np.empty(f["n"], dtype=int)
    perm[order] = np.roll(order, -1)  # one cycle through a random order
    return perm


def backstepping_mission(f: dict[str, Any], inner: str) -> dict[str, Any]:
    """Virtual leader at the origin, slow; offsets = the other vehicles' starts (a swap)."""
    goal = f["pos"][_crossing(f)]
    return {
        "schema_version": 1,
        "name": "prop_backstepping",
        "vehicles": _vehicles(f),
        "leader": {"virtual": {"speed_m_s": 0.5, "course_rad": float(f["rng"].uniform(-3, 3))}},
        "formation": {
            "law": "backstepping",
            "inner_loop": inner,
            "tau_ap_s": 0.3,
            "alpha_1_s": 1.0,
            "offsets_ned_m": {k + 1: goal[k].tolist() for k in range(f["n"])},
            "graph": {"kind": "complete", "pinned": [1]},
        },
        "timing": _timing(f),
        "safety": {"min_separation_m": D_MIN},
    }


def pigeon_mission(f: dict[str, Any]) -> dict[str, Any]:
    """Fleet leader 1 cruising; V slots of random spacing/angle, literal (crossing) sides."""
    rng = f["rng"]
    # The leader cruises (its course defines the slots), behind a first-order lag.
    lead_v = np.array([rng.uniform(0.5, 2.0), rng.uniform(-1.0, 1.0), 0.0])
    f["vel"][0] = lead_v * min(1.0, 0.8 * f["speed"][0] / np.linalg.norm(lead_v))
    f["kinds"][0], f["tau"][0] = "first_order", 0.5
    f["vel"] = _recoverable(f["pos"], f["vel"], f["tau"], f["accel"], f["period"], f["speed"])
    vehicles = _vehicles(f)
    return {
        "schema_version": 1,
        "name": "prop_pigeon",
        "vehicles": vehicles,
        "leader": {"vehicle_id": 1, "profile": {"kind": "stages", "stages": [{"accel_ned_m_s2": [0, 0, 0]}]}},
        "formation": {
            "law": "pigeon_apf",
            "slots": {
                "spacing_m": float(rng.uniform(2.5, 8.0)),
                "angle_deg": float(rng.uniform(120.0, 170.0)),
                "literal_sides": bool(rng.random() < 0.5),
            },
        },
        "timing": _timing(f),
        "safety": {"min_separation_m": D_MIN},
    }


def des_mission(f: dict[str, Any]) -> dict[str, Any]:
    """Fleet leader 1 on a straight line; each follower's setpoint is another's place."""
    rng = f["rng"]
    rel = f["pos"][0] - f["pos"]  # leader relative to each vehicle, NED = body at yaw 0
    goal = rel[_crossing(f)]
    followers = range(2, f["n"] + 1)
    setpoints = {vid: goal[vid - 1, :2].tolist() for vid in followers}
    if any(np.hypot(*sp) < 1.0 for sp in setpoints.values()):
        setpoints = {vid: (rel[vid - 1, :2] + [3.0, 0.0]).tolist() for vid in followers}
    waypoint = (f["pos"][0] + np.array([rng.uniform(-20, 20), rng.uniform(-20, 20), 0.0])).tolist()
    return {
        "schema_version": 1,
        "name": "prop_des",
        "vehicles": _vehicles(f),
        "leader": {
            "vehicle_id": 1,
            "profile": {
                "kind": "straight_lines",
                "waypoints": [{"position_ned_m": waypoint, "speed_m_s": float(min(1.5, f["speed"][0]))}],
            },
        },
        "formation": {
            "law": "des_follower",
            "setpoints_body_m": setpoints,
            "altitude_ref_m": float(-f["pos"][:, 2].mean()),
            "v_max_m_s": [2.0, 2.0],
        },
        "timing": _timing(f),
        "safety": {"min_separation_m": D_MIN},
    }


# ---------------------------------------------------------------- checks


def _check(data: dict[str, Any], f: dict[str, Any]) -> None:
    mission = parse_mission(data, f"{data['name']}.yaml")
    rec = simulate(mission).recording
    n, period = f["n"], f["period"]
    pos, vel, sp = rec.pos_ned_m, rec.vel_ned_m_s, rec.vel_sp_ned_m_s
    assert np.isfinite(sp).all()
    # Limits: speed, then the setpoint's change per sample (from the initial velocity first).
    speed = np.linalg.norm(sp, axis=-1)
    assert np.all(speed <= f["speed"][None, :] + 1e-9), float((speed - f["speed"]).max())
    steps = np.linalg.norm(np.diff(np.concatenate([vel[:1], sp]), axis=0), axis=-1)
    allowed = f["accel"][None, :] * period
    assert np.all(steps <= allowed + 1e-9), float((steps - allowed).max())
    # Separation on the exact motion inside every held sample (first-order / perfect).
    t = np.linspace(0.0, period, 9)[None, :, None, None]
    tau = np.maximum(f["tau"], 1e-12)[None, None]
    decay = np.exp(-t / tau)
    s = sp[:-1, None]
    inside = pos[:-1, None] + s * t + (vel[:-1, None] - s) * tau * (1.0 - decay)
    i, j = np.triu_indices(n, 1)
    gaps = np.linalg.norm(inside[:, :, i] - inside[:, :, j], axis=-1)
    worst = float(gaps.min())
    assert worst >= D_MIN - 1e-6, f"min separation {worst:.6f} m < {D_MIN} m"


@SETTINGS
@given(f=fleets(2, 6), inner=st.sampled_from(["lead", "backstepping"]))
def test_backstepping_swaps_keep_separation_and_limits(f: dict[str, Any], inner: str) -> None:
    _check(backstepping_mission(f, inner), f)


@settings(max_examples=15, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(f=fleets(2, 5), tau=st.floats(0.05, 0.5))
def test_backstepping_on_3dof_point_masses_keeps_separation(f: dict[str, Any], tau: float) -> None:
    """The Z1 point mass turns toward a new velocity instead of decelerating along it; the
    shield covers it with a first-order prediction plus a turning margin (a heuristic,
    see gcs_formation.safety). Its motion has no closed form, so the separation is checked
    at the law samples of a run integrated at T/10 (RK4)."""
    f["kinds"], f["tau"] = ["point_mass_3dof"] * f["n"], np.full((f["n"], 3), tau)
    f["vel"] = _recoverable(f["pos"], f["vel"], f["tau"], f["accel"], f["period"], f["speed"])
    data = backstepping_mission(f, "backstepping")
    for v in data["vehicles"]:
        v["model"] = {
            "kind": "point_mass_3dof",
            "tau_speed_s": tau,
            "tau_flight_path_s": tau,
            "tau_course_s": tau,
        }
    data["formation"]["model_tau_s"] = [tau, tau, tau]
    data["timing"]["integration_step_s"] = f["period"] / 10
    rec = simulate(parse_mission(data, "prop_3dof.yaml")).recording
    i, j = np.triu_indices(f["n"], 1)
    worst = float(np.linalg.norm(rec.pos_ned_m[:, i] - rec.pos_ned_m[:, j], axis=-1).min())
    assert worst >= D_MIN - 1e-6, f"min separation {worst:.6f} m < {D_MIN} m"
    assert np.all(np.linalg.norm(rec.vel_sp_ned_m_s, axis=-1) <= f["speed"] + 1e-9)


@SETTINGS
@given(f=fleets(3, 6))
def test_pigeon_keeps_separation_and_limits(f: dict[str, Any]) -> None:
    _check(pigeon_mission(f), f)


@SETTINGS
@given(f=fleets(2, 6))
def test_des_follower_keeps_separation_and_limits(f: dict[str, Any]) -> None:
    _check(des_mission(f), f)


# ---------------------------------------------------------------- large fleets


@settings(
    max_examples=3,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(
    n=st.sampled_from([500, 1000, 2000]),
    seed=st.integers(0, 2**32 - 1),
    period=st.sampled_from([0.05, 0.1]),
)
def test_large_fleets_converging_keep_separation(n: int, seed: int, period: float) -> None:
    """500-2,000 first-order vehicles (random lags, speed and acceleration limits) on a
    jittered grid, all sent toward the centre: the shield alone (its k-d tree search and
    incremental certificate), the held setpoints integrated exactly; the smallest pair
    distance at 9 points of every law period stays >= d_min."""
    from scipy.spatial import cKDTree

    from gcs_formation.models import VelocityLimits
    from gcs_formation.models.limits import limit_rate
    from gcs_formation.safety import SeparationShield

    rng = np.random.default_rng(seed)
    side = int(np.ceil(np.sqrt(n)))
    k = np.arange(n)
    pos = np.stack([3.0 * (k // side), 3.0 * (k % side), np.zeros(n)], axis=1) + rng.uniform(
        -0.4, 0.4, (n, 3)
    )
    vel = np.zeros((n, 3))
    tau = rng.uniform(0.05, 0.5, (n, 1)) * np.ones((1, 3))
    speed = rng.uniform(2.0, 6.0, n)
    accel = np.where(rng.random(n) < 0.7, rng.uniform(2.0, 15.0, n), np.inf)
    free = VelocityLimits.unbounded(n)
    limits = VelocityLimits(
        free.vel_min_ned_m_s, free.vel_max_ned_m_s, speed, free.tan_max_sideslip, free.forward_axis
    )
    shield = SeparationShield(D_MIN, period, tau, accel, limits)
    active = np.ones(n, dtype=bool)
    prev = vel.copy()
    c = shield.braking_velocity(prev, active, vel)
    level = np.zeros(n, dtype=int)
    centre = pos.mean(axis=0)
    t = np.linspace(0.0, period, 9)[1:, None, None]
    worst = float(cKDTree(pos).query(pos, k=2)[0][:, 1].min())
    for _ in range(round(2.0 / period)):
        to_c = centre - pos
        want = 5.0 * to_c / np.maximum(np.linalg.norm(to_c, axis=1, keepdims=True), 1e-9)
        want += rng.normal(0.0, 1.0, (n, 3))
        nominal = limit_rate(prev, limits.project(want), accel * period)
        res = shield.apply(pos, vel, nominal, prev, c, active, level - 1)
        sp, c, level, prev = res.setpoints, res.c_m_s, res.level, res.setpoints
        decay = np.exp(-t / tau[None])
        inside = pos[None] + sp[None] * t + (vel - sp)[None] * tau[None] * (1.0 - decay)
        for p in inside:
            worst = min(worst, float(cKDTree(p).query(p, k=2)[0][:, 1].min()))
        pos, vel = inside[-1], sp + (vel - sp) * decay[-1]
    assert level.any()  # the shield had work to do (all certified or not, no pair may close in)
    assert worst >= D_MIN - 1e-6, f"min separation {worst:.6f} m < {D_MIN} m"
