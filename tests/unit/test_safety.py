"""Safety layer pieces: the braking-backup separation shield, the acceleration limit, the
geofence and the shaper's order (NED, SI units)."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import yaml
from helpers import MISSIONS, small_backstepping

from gcs_formation.mission.loader import load_mission, parse_mission
from gcs_formation.models import FirstOrderVelocityModel, VelocityLimits
from gcs_formation.models.limits import limit_rate
from gcs_formation.safety import CylinderFence, SeparationShield, SetpointShaper
from gcs_formation.safety.backup import BrakingPlan, plan_states, tracks_of
from gcs_formation.simulate import simulate

D_MIN = 3.0


def _shield(
    n: int, tau: float, accel: float = np.inf, period: float = 0.1, speed: float = np.inf
) -> SeparationShield:
    limits = VelocityLimits.unbounded(n)
    limits = VelocityLimits(
        limits.vel_min_ned_m_s,
        limits.vel_max_ned_m_s,
        np.full(n, speed),
        limits.tan_max_sideslip,
        limits.forward_axis,
    )
    return SeparationShield(D_MIN, period, np.full((n, 3), tau), np.full(n, accel), limits)


def _fly(
    shield: SeparationShield,
    pos: np.ndarray,
    vel: np.ndarray,
    want: np.ndarray,
    steps: int,
    active: np.ndarray | None = None,
) -> tuple[float, np.ndarray]:
    """First-order vehicles (the shield's tau) under the shield, held setpoints integrated
    exactly; returns the smallest separation on a fine grid inside every sample, and the
    setpoints sent."""
    n = pos.shape[0]
    active = np.ones(n, dtype=bool) if active is None else active
    tau = np.maximum(shield.tau_s, 1e-9)
    model = FirstOrderVelocityModel(pos, vel, tau, VelocityLimits.unbounded(n))
    prev = vel.copy()
    c = shield.braking_velocity(prev, active, vel)
    level = np.zeros(n, dtype=int)
    worst = np.inf
    sent = []
    i, j = np.triu_indices(n, 1)
    for _ in range(steps):
        nominal = np.where(active[:, None], want, model.vel_ned_m_s)
        nominal = limit_rate(prev, shield.limits.project(nominal), shield.max_accel_m_s2 * shield.period_s)
        res = shield.apply(model.pos_ned_m, model.vel_ned_m_s, nominal, prev, c, active, level - 1)
        sp = np.where(active[:, None], res.setpoints, model.vel_ned_m_s)  # obstacles hold
        c, level, prev = res.c_m_s, res.level, sp
        sent.append(sp)
        for _ in range(10):
            model.step(sp, shield.period_s / 10)
            p = model.pos_ned_m
            worst = min(worst, float(np.linalg.norm(p[i] - p[j], axis=1).min()))
    return worst, np.array(sent)


# ---------------------------------------------------------------- the braking model


@pytest.mark.parametrize("seed", range(40))
def test_braking_model_matches_the_staircase_within_its_margin(seed: int) -> None:
    """The closed-form manoeuvre (hold, then a continuous ramp to c) against the real one
    (setpoint steps of a_max T at each sample), first-order lag integrated exactly."""
    rng = np.random.default_rng(seed)
    period = float(rng.choice([0.02, 0.1, 0.5]))
    tau = rng.uniform(0.05, 1.0, 3) if seed % 3 else np.full(3, 1e-9)
    accel = float(rng.uniform(0.5, 20.0)) if seed % 4 else np.inf
    p, v, s = rng.normal(0, 5, 3), rng.normal(0, 5, 3), rng.normal(0, 5, 3)
    speed = float(np.linalg.norm(s))
    one_step = not np.isfinite(accel) or accel * period >= speed
    ramp = 0.0 if one_step else speed / accel
    t0 = period if one_step else 0.5 * period
    margin = 0.0 if one_step else 0.25 * accel * period**2
    plan = BrakingPlan(
        p[None],
        v[None],
        s[None],
        tau[None],
        np.array([t0]),
        np.array([ramp]),
        np.array([margin]),
        np.zeros((1, 3)),
        np.array([t0 + ramp + 6 * tau.max()]),
        np.array([False]),
    )
    model = FirstOrderVelocityModel(p, v, tau, VelocityLimits.unbounded(1))
    sp = s[None].copy()
    times, track = [], []
    sub = 40
    for k in range(int((t0 + ramp + 6 * tau.max()) / period) + 3):
        if k:
            sp = limit_rate(sp, np.zeros((1, 3)), np.array([accel * period]))
        for m in range(sub):
            times.append((k * sub + m) * period / sub)
            track.append(model.pos_ned_m[0].copy())
            model.step(sp, period / sub)
    pos, _, _ = plan_states(plan, np.array(times))
    err = np.linalg.norm(pos[0] - np.array(track), axis=1).max()
    assert err <= margin + 1e-9, (err, margin)


def test_limit_rate_moves_along_the_segment() -> None:
    prev = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [0.0, 0.0, 0.0]])
    target = np.array([[3.0, 4.0, 0.0], [1.0, 1.0, 1.2], [1.0, 0.0, 0.0]])
    out = limit_rate(prev, target, np.array([1.0, 1.0, np.inf]))
    np.testing.assert_allclose(out[0], [0.6, 0.8, 0.0])
    np.testing.assert_allclose(out[1], target[1])  # within the step: untouched
    np.testing.assert_allclose(out[2], target[2])  # unbounded


# ---------------------------------------------------------------- the shield


def test_distant_vehicles_are_untouched_bit_for_bit() -> None:
    shield = _shield(2, tau=1.0)
    pos = np.array([[0.0, 0.0, 0.0], [80.0, 0.0, 0.0]])
    want = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    res = shield.apply(pos, want, want, want, None, np.ones(2, dtype=bool))
    assert res.certified and not res.level.any()
    np.testing.assert_array_equal(res.setpoints, want)


@pytest.mark.parametrize("tau", [1e-9, 0.2, 1.0])
@pytest.mark.parametrize("accel", [np.inf, 2.0])
def test_head_on_pair_stops_apart(tau: float, accel: float) -> None:
    """Two vehicles flying at each other at 4 m/s each: they stop outside d_min, with the
    lag and the acceleration limit, and the setpoints respect the limits."""
    shield = _shield(2, tau, accel, speed=4.0)
    pos = np.array([[-20.0, 0.0, 0.0], [20.0, 0.0, 0.0]])
    vel = np.array([[4.0, 0.0, 0.0], [-4.0, 0.0, 0.0]])
    worst, sent = _fly(shield, pos, vel, vel.copy(), steps=150)
    assert D_MIN - 1e-6 <= worst < D_MIN + 2.0  # close, never inside
    assert np.linalg.norm(sent, axis=-1).max() <= 4.0 + 1e-9
    if np.isfinite(accel):
        steps = np.linalg.norm(np.diff(np.concatenate([vel[None], sent]), axis=0), axis=-1)
        assert steps.max() <= accel * shield.period_s + 1e-9


def test_pile_up_at_the_centre_keeps_everyone_apart() -> None:
    """Eight lagged vehicles on a 30 m circle all flying through its centre at 3 m/s."""
    rng = np.random.default_rng(3)
    n = 8
    ang = np.arange(n) * 2 * np.pi / n + rng.uniform(-0.2, 0.2, n)
    pos = np.stack([30 * np.cos(ang), 30 * np.sin(ang), rng.uniform(-1, 1, n)], axis=1)
    want = -pos / np.linalg.norm(pos, axis=1, keepdims=True) * 3.0
    worst, _ = _fly(_shield(n, tau=0.5, accel=3.0, speed=5.0), pos, np.zeros((n, 3)), want, steps=200)
    assert worst >= D_MIN - 1e-6


def test_uncommanded_vehicle_is_an_obstacle() -> None:
    """Row 0 (an external leader, hovering) is not commanded: row 1 flying at it stops."""
    shield = _shield(2, tau=0.5, accel=4.0)
    pos = np.array([[0.0, 0.0, 0.0], [15.0, 0.0, 0.0]])
    vel = np.array([[0.0, 0.0, 0.0], [-3.0, 0.0, 0.0]])
    active = np.array([False, True])
    worst, sent = _fly(shield, pos, vel, vel.copy(), steps=100, active=active)
    assert worst >= D_MIN - 1e-6
    np.testing.assert_array_equal(sent[:, 0], 0.0)


def test_backup_step_of_a_certified_state_is_certified() -> None:
    """Recursive feasibility: whatever the law asks next, the backup remains available."""
    shield = _shield(3, tau=0.4, accel=3.0, period=0.1)
    rng = np.random.default_rng(5)
    pos = np.array([[0.0, 0.0, 0.0], [6.0, 0.0, 0.0], [3.0, 5.0, 0.0]])
    vel = rng.normal(0, 0.3, (3, 3))
    prev = vel.copy()
    active = np.ones(3, dtype=bool)
    c = shield.braking_velocity(prev, active)
    model = FirstOrderVelocityModel(pos, vel, np.full((3, 3), 0.4), VelocityLimits.unbounded(3))
    for _ in range(40):
        hostile = -(model.pos_ned_m - model.pos_ned_m.mean(axis=0)) * 2.0  # everyone inward
        nominal = limit_rate(prev, hostile, shield.max_accel_m_s2 * shield.period_s)
        res = shield.apply(model.pos_ned_m, model.vel_ned_m_s, nominal, prev, c, active)
        assert res.certified
        c, prev = res.c_m_s, res.setpoints
        model.step(res.setpoints, shield.period_s)


def test_many_vehicles_use_the_neighbour_search() -> None:
    rng = np.random.default_rng(3)
    n = 300
    pos = rng.uniform(-400, 400, (n, 3))
    want = rng.normal(0, 2, (n, 3))
    shield = _shield(n, tau=0.2)
    res = shield.apply(pos, want, want, want, None, np.ones(n, dtype=bool))
    far = np.linalg.norm(pos[:, None] - pos[None], axis=-1) + np.eye(n) * 1e9
    untouched = far.min(axis=1) > 40
    assert untouched.sum() > 250
    np.testing.assert_array_equal(res.setpoints[untouched], want[untouched])


# ---------------------------------------------------------------- the shaper


def test_separation_is_on_by_default_and_off_switches_it_off() -> None:
    m = parse_mission(small_backstepping(), "bs.yaml")
    assert m.safety.separation == "on" and m.safety.separation_m == 2.0  # the default
    shaper = SetpointShaper(m)
    assert shaper.separation is not None and shaper.separation.min_separation_m == 2.0
    data = small_backstepping()
    data["safety"] = {"min_separation_m": None}
    assert SetpointShaper(parse_mission(data, "bs.yaml")).separation is None
    for off in ({"separation": "off"}, {"separation": False}):
        data = small_backstepping()
        data["safety"] = {"min_separation_m": 2.0, **off}
        m = parse_mission(data, "bs.yaml")
        assert m.safety.separation_m is None and SetpointShaper(m).separation is None, off
    # YAML's bare off (PyYAML reads a boolean) switches it off too
    data = small_backstepping()
    data["safety"] = yaml.safe_load("{min_separation_m: 2.0, separation: off}")
    assert parse_mission(data, "bs.yaml").safety.separation == "off"


def test_the_speed_bound_holds_when_the_ramp_runs_toward_a_drift_of_the_other_sign() -> None:
    # Braking toward c outside this vehicle's Pi: the setpoint ramps from sh + drift to
    # drift, here -0.2 -> +0.5 m/s on North. The bound must cover the 0.5 m/s reached on
    # an interval, not only the speeds at its start.
    tau = np.full((1, 3), 0.3)
    plan = BrakingPlan(
        np.zeros((1, 3)),
        np.array([[-0.7, 0.0, 0.0]]),  # velocity relative to the braking target
        np.array([[-0.7, 0.0, 0.0]]),  # held setpoint relative to it
        tau,
        np.array([0.1]),
        np.array([2.0]),
        np.zeros(1),
        np.array([[0.5, 0.0, 0.0]]),
        np.array([0.1 + 2.0 + 6 * 0.3]),
        np.array([True]),
    )
    tracks = tracks_of(plan, 0.1)
    fine = np.linspace(0.0, tracks.t[-1], 20001)
    _, vel, _ = plan_states(plan, fine)
    true_speed = np.linalg.norm(vel[0], axis=1)
    interval = np.clip(np.searchsorted(tracks.t, fine, side="right") - 1, 0, tracks.t.size - 2)
    assert (true_speed <= tracks.speed[0, interval] + 1e-12).all()
    assert true_speed.max() > 0.45  # the drift's speed is really reached


def test_shaper_applies_speed_and_acceleration_limits_last() -> None:
    data = small_backstepping()
    for v in data["vehicles"]:
        v["limits"] = {"max_speed_m_s": 20.0, "max_accel_m_s2": 5.0}
    m = parse_mission(data, "bs.yaml")
    shaper = SetpointShaper(m)
    pos = np.array([v.initial.position_ned_m for v in m.vehicles])
    vel = np.array([v.initial.velocity() for v in m.vehicles])
    command = np.full((3, 3), 100.0)
    out = shaper.shape(pos, command.copy(), np.arange(3), vel)
    assert np.linalg.norm(out, axis=1).max() <= 20.0 + 1e-9
    np.testing.assert_array_less(np.linalg.norm(out - vel, axis=1), 5.0 * 0.01 + 1e-9)
    again = shaper.shape(pos, command.copy(), np.arange(3), vel)
    np.testing.assert_array_less(np.linalg.norm(again - out, axis=1), 5.0 * 0.01 + 1e-9)


def test_feedforward_is_folded_when_the_shield_is_on() -> None:
    data = small_backstepping()
    for v in data["vehicles"]:
        v["model"] = {"kind": "first_order", "tau_s": [0.3, 0.3, 0.3]}
        v["initial"] = {"position_ned_m": v["initial"]["position_ned_m"], "velocity_ned_m_s": [1.0, 0, 0]}
    data["safety"] = {"min_separation_m": 2.0}
    shaper = SetpointShaper(parse_mission(data, "bs.yaml"))
    assert shaper.folds_feedforward
    pos = np.array([[0.0, 0.0, 0.0], [0.0, 50.0, 0.0], [0.0, 100.0, 0.0]])
    out = shaper.shape(pos, np.ones((3, 3)), np.arange(3), np.ones((3, 3)), np.full((3, 3), 2.0))
    np.testing.assert_allclose(out, 1.0 + 0.3 * 2.0)


def _pair_shaper(**kwargs: object) -> SetpointShaper:
    """Two first-order vehicles (tau 1 s) under the default 2 m shield."""
    data = small_backstepping()
    data["vehicles"] = data["vehicles"][:2]
    for v in data["vehicles"]:
        v["model"] = {"kind": "first_order", "tau_s": [1.0, 1.0, 1.0]}
        v["initial"] = {"position_ned_m": v["initial"]["position_ned_m"], "velocity_ned_m_s": [0.0, 0, 0]}
    data["formation"]["offsets_ned_m"] = {1: [0, 0, 0], 2: [-20, -20, 0]}
    data["formation"]["graph"] = {"kind": "complete", "pinned": [1]}
    return SetpointShaper(parse_mission(data, "pair.yaml"), **kwargs)  # type: ignore[arg-type]


def test_a_sent_feedforward_is_certified_as_flown_and_dropped_where_the_shield_acts() -> None:
    """fly sends the law's feed-forward beside the setpoint: the shield certifies
    v + tau a (what a first-order loop flies with it) over the hold, and the setpoint goes
    out as the law made it where that is clear. Two vehicles 12 m apart closing at 3 m/s
    each, setpoints held 0.5 s: braking at once they travel ~3 m each (clear); a 5 m/s^2
    feed-forward toward each other is flown as 5 m/s for the hold, ~5.5 m each (not)."""
    pos = np.array([[0.0, 0.0, -10.0], [12.0, 0.0, -10.0]])
    vel = np.array([[3.0, 0.0, 0.0], [-3.0, 0.0, 0.0]])
    rows = np.arange(2)
    zero = np.zeros((2, 3))
    toward = np.array([[5.0, 0.0, 0.0], [-5.0, 0.0, 0.0]])
    shaper = _pair_shaper(sends_feedforward=True, hold_s=0.5)
    assert not shaper.folds_feedforward
    out = shaper.shape(pos, zero.copy(), rows, vel, None)
    np.testing.assert_array_equal(out, zero)
    assert not shaper.changed_rows.any()  # velocities alone: clear
    out = shaper.shape(pos, zero.copy(), rows, vel, -toward)
    np.testing.assert_array_equal(out, zero)  # sent as made, the feed-forward beside it
    assert not shaper.changed_rows.any()  # opening feed-forward: clear
    shaper = _pair_shaper(sends_feedforward=True, hold_s=0.5)
    out = shaper.shape(pos, zero.copy(), rows, vel, toward)
    assert shaper.changed_rows.all() and shaper.separation_uncertified == 0
    assert out[0, 0] - out[1, 0] < 10.0  # what is sent instead closes slower than 5 + 5 m/s


def test_a_position_loop_on_top_is_charged_only_where_the_setpoint_is_kept() -> None:
    """Hovering 2.06 m apart: clear for velocities alone; a position loop that may add
    1 m/s over the 0.01 s hold (kp 1 1/s, leash 1 m) costs each 1 cm, 2.06 - 0.02 m is
    still clear; 4 m/s of loop (4 cm each) is not, and the shield takes the rows (then
    velocity only, so its own candidate is charged nothing and certifies)."""
    pos = np.array([[0.0, 0.0, -10.0], [2.06, 0.0, -10.0]])
    rows = np.arange(2)
    zero = np.zeros((2, 3))
    for loop_m_s, changed in ((None, False), (1.0, False), (4.0, True)):
        shaper = _pair_shaper(sends_feedforward=True, position_loop_m_s=loop_m_s)
        out = shaper.shape(pos, zero.copy(), rows, zero)
        assert shaper.changed_rows.all() == changed, loop_m_s
        assert shaper.separation_uncertified == 0
        np.testing.assert_array_equal(out, zero)  # nothing to slide: it keeps hovering


def test_a_reports_age_is_charged_at_every_level() -> None:
    """fly's states are reports extrapolated at constant velocity over their age: a
    first-order vehicle flying 3 m/s from a report at rest 0.1 s old may be 3 * 0.1 =
    0.3 m off the predicted path (its q = p + tau v moves at the setpoint); one flying
    its setpoint is not off at all. Hovering 3.5 m apart (d_min 3 m): 0.2 m each still clears, 0.3 m
    each cannot be certified even by braking, and unlike the position loop's charge it
    stays on the rows the shield takes (0.3 m of loop plus 0.2 m of age: taken, then
    certified on the age alone)."""
    shield = _shield(3, tau=1.0, accel=5.0, speed=5.0)
    vel = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [np.nan, 0.0, 0.0]])
    flown = np.array([[3.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    np.testing.assert_allclose(shield.report_age_m(vel, flown, np.array([0.1, 0.5, 0.1])), [0.3, 0.0, 0.0])
    shield = _shield(2, tau=1.0, accel=5.0, speed=5.0)
    pos = np.array([[0.0, 0.0, -10.0], [3.5, 0.0, -10.0]])
    zero = np.zeros((2, 3))
    both = np.ones(2, dtype=bool)
    for loop_m, state_m, level, certified in (
        (None, None, 0, True),
        (None, 0.2, 0, True),
        (None, 0.3, 5, False),
        (0.3, 0.2, 1, True),
    ):
        res = shield.apply(
            pos,
            zero,
            zero,
            zero,
            None,
            both,
            loop_m=None if loop_m is None else np.full(2, loop_m),
            state_m=None if state_m is None else np.full(2, state_m),
        )
        assert res.level.tolist() == [level, level] and res.certified == certified, (loop_m, state_m)


def test_zt1_with_separation_on_flies_exactly_as_off() -> None:
    """The regression of the old filter (Z-T1 diverged to 1e11 m with it on): the shield
    leaves Z-T1 bit-for-bit as without it (its vehicles never come near a braking risk)."""
    data = yaml.safe_load((MISSIONS / "backstepping_3.yaml").read_text())
    data["timing"]["duration_s"] = 5.0
    data["outputs"].pop("snapshot_times_s")
    data["safety"] = {"min_separation_m": 2.0}
    on = simulate(parse_mission(data, "on.yaml"))
    off_data = copy.deepcopy(data)
    off_data["safety"] = {"min_separation_m": None}
    off = simulate(parse_mission(off_data, "off.yaml"))
    assert on.metrics["separation_corrections"] == 0
    np.testing.assert_array_equal(on.recording.pos_ned_m, off.recording.pos_ned_m)


def test_pigeon_mission_flies_as_with_separation_off_when_it_is_on() -> None:
    data = yaml.safe_load((MISSIONS / "pigeon_v5.yaml").read_text())
    data["timing"]["duration_s"] = 60.0
    data.setdefault("outputs", {})["snapshot_times_s"] = [0.0, 60.0]
    data["safety"] = {"min_separation_m": 2.0}
    on = simulate(parse_mission(data, "on.yaml"))
    assert on.metrics["separation_corrections"] == 0
    np.testing.assert_array_equal(
        on.recording.pos_ned_m,
        simulate(load_mission(MISSIONS / "pigeon_v5.yaml")).recording.pos_ned_m[
            : on.recording.pos_ned_m.shape[0]
        ],
    )


# ---------------------------------------------------------------- geofence


def test_fence_clamps_outward_motion_and_returns_breaches() -> None:
    fence = CylinderFence((0.0, 0.0), 100.0, 5.0, 50.0, horizon_s=2.0, return_speed_m_s=1.0)
    pos = np.array([[99.0, 0.0, -20.0], [120.0, 0.0, -20.0], [0.0, 0.0, -49.0], [0.0, 0.0, -3.0]])
    want = np.array([[5.0, 1.0, 0.0], [2.0, 0.0, 0.0], [0.0, 0.0, -3.0], [0.0, 0.0, 1.0]])
    v = fence.apply(pos, want)
    assert v[0, 0] <= 0.5 + 1e-9 and v[0, 1] == 1.0  # may reach the wall within 2 s, no further
    assert v[1, 0] <= -1.0 + 1e-9  # outside: pointed back in
    assert -v[2, 2] <= 0.5 + 1e-9  # climb limited below the ceiling
    assert -v[3, 2] >= 1.0 - 1e-9  # below the floor: climbs back
    np.testing.assert_array_equal(fence.breached(pos), [False, True, False, True])


def test_zt1_under_heavy_shielding_still_converges() -> None:
    """No wind-up: with d_min = 20 m (above Z-T1's natural 18.3 m) the shield acts for
    hundreds of samples during the 130 m/s transient, and the back-stepping loop, which
    writes its setpoints about the measured state, still meets Z-T1 (b) at 20 s."""
    data = yaml.safe_load((MISSIONS / "backstepping_3.yaml").read_text())
    data["safety"] = {"min_separation_m": 20.0}
    res = simulate(parse_mission(data, "zt1_20m.yaml"))
    assert res.metrics["separation_corrections"] > 100
    assert res.metrics["min_separation_m"] >= 20.0
    assert res.metrics["law_metrics"]["max_error_20s_m"] <= 0.01
