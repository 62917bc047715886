"""Vehicle models, limits and leader references (pure math)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from gcs_formation.leader import ScriptedLeader, VirtualLeader
from gcs_formation.mission.schema import CircleProfile, StagesProfile, VirtualLeaderConfig
from gcs_formation.models import (
    FirstOrderVelocityModel,
    PerfectTrackingModel,
    PointMass3DOFModel,
    VelocityLimits,
)


def _pigeon_limits(k: int) -> VelocityLimits:
    """laws.md (D3) bounds in NED: |vN| <= 0.35, vE in [1, 5], |vD| <= 0.4, psi_max 0.5 rad."""
    return VelocityLimits(
        np.tile([-0.35, 1.0, -0.4], (k, 1)),
        np.tile([0.35, 5.0, 0.4], (k, 1)),
        np.full(k, np.inf),
        np.full(k, math.tan(0.5)),
        np.ones(k, dtype=int),
    )


def test_first_order_exact_step_matches_fine_euler() -> None:
    tau = np.array([[1.0, 0.5, 0.2]])
    command = np.array([[2.0, -1.0, 0.5]])
    exact = FirstOrderVelocityModel(
        np.zeros((1, 3)), np.array([[0.5, 0.0, 0.0]]), tau, VelocityLimits.unbounded(1)
    )
    exact.step(command, 0.5)
    v, p = np.array([0.5, 0.0, 0.0]), np.zeros(3)
    dt = 1e-5
    for _ in range(50_000):
        v = v + dt * (command[0] - v) / tau[0]
        p = p + dt * v
    assert_allclose(exact.vel_ned_m_s[0], v, atol=2e-5)
    assert_allclose(exact.pos_ned_m[0], p, atol=2e-5)


def test_first_order_step_size_invariant_under_zoh() -> None:
    args = (np.zeros((2, 3)), np.ones((2, 3)), np.full((2, 3), 0.3), VelocityLimits.unbounded(2))
    one, many = FirstOrderVelocityModel(*args), FirstOrderVelocityModel(*args)
    command = np.array([[3.0, -2.0, 0.1], [0.0, 0.0, -1.0]])
    one.step(command, 0.5)
    for _ in range(50):
        many.step(command, 0.01)
    assert_allclose(one.pos_ned_m, many.pos_ned_m, atol=1e-12)
    assert_allclose(one.vel_ned_m_s, many.vel_ned_m_s, atol=1e-12)


def test_first_order_respects_d3_limits() -> None:
    lim = _pigeon_limits(3)
    model = FirstOrderVelocityModel(np.zeros((3, 3)), np.tile([0.0, 3.0, 0.0], (3, 1)), np.ones((3, 3)), lim)
    rng = np.random.default_rng(1)
    for _ in range(200):
        model.step(rng.normal(0, 5, (3, 3)), 0.5)
        assert not lim.violation(model.vel_ned_m_s).any()
    assert model.vel_ned_m_s[:, 1].min() >= 1.0 - 1e-12


def test_projection_clips_box_cone_and_speed() -> None:
    lim = _pigeon_limits(1)
    assert_allclose(lim.project(np.array([[2.0, 9.0, -3.0]])), [[0.35, 5.0, -0.4]])
    cone = VelocityLimits(
        np.full((1, 3), -np.inf), np.full((1, 3), np.inf), np.array([np.inf]), np.array([0.5]), np.array([0])
    )
    assert_allclose(cone.project(np.array([[2.0, 3.0, 0.0]])), [[2.0, 1.0, 0.0]])
    speed = VelocityLimits(
        np.full((1, 3), -np.inf), np.full((1, 3), np.inf), np.array([5.0]), np.array([np.inf]), np.array([0])
    )
    assert_allclose(np.linalg.norm(speed.project(np.array([[30.0, 40.0, 0.0]]))), 5.0)


def test_accel_feedforward_is_flown_as_lead() -> None:
    a = FirstOrderVelocityModel(
        np.zeros((1, 3)), np.zeros((1, 3)), np.full((1, 3), 0.5), VelocityLimits.unbounded(1)
    )
    b = FirstOrderVelocityModel(
        np.zeros((1, 3)), np.zeros((1, 3)), np.full((1, 3), 0.5), VelocityLimits.unbounded(1)
    )
    a.step(np.array([[1.0, 0, 0]]), 0.1, np.array([[2.0, 0, 0]]))
    b.step(np.array([[2.0, 0, 0]]), 0.1)
    assert_allclose(a.vel_ned_m_s, b.vel_ned_m_s)


def test_perfect_model_flies_setpoint() -> None:
    m = PerfectTrackingModel(np.zeros((1, 3)), np.zeros((1, 3)), VelocityLimits.unbounded(1))
    m.step(np.array([[1.0, 2.0, -0.5]]), 0.25)
    assert_allclose(m.vel_ned_m_s, [[1.0, 2.0, -0.5]])
    assert_allclose(m.pos_ned_m, [[0.25, 0.5, -0.125]])


def test_point_mass_speed_lag_and_straight_flight() -> None:
    m = PointMass3DOFModel(
        np.zeros((1, 3)), np.array([[10.0, 0.0, 0.0]]), np.full((1, 3), 0.1), VelocityLimits.unbounded(1)
    )
    for _ in range(100):
        m.step(np.array([[12.0, 0.0, 0.0]]), 0.001)
    # v(t) = 12 - 2 exp(-t / 0.1) at t = 0.1 s
    assert m.speed_m_s[0] == pytest.approx(12.0 - 2.0 * math.exp(-1.0), abs=1e-6)
    assert m.pos_ned_m[0, 1] == pytest.approx(0.0, abs=1e-12)
    assert m.course_rad[0] == pytest.approx(0.0, abs=1e-12)


def test_point_mass_course_wraps_the_short_way() -> None:
    m = PointMass3DOFModel(
        np.zeros((1, 3)), np.array([[-10.0, -0.1, 0.0]]), np.full((1, 3), 0.1), VelocityLimits.unbounded(1)
    )
    start = float(m.course_rad[0])  # just past -pi... i.e. about -3.13 rad
    m.step(np.array([[-10.0, 0.1, 0.0]]), 0.01)  # target course about +3.13 rad: 0.02 rad away
    moved = abs(float(np.angle(np.exp(1j * (m.course_rad[0] - start)))))
    assert moved < 0.02


def test_virtual_leader_turn_radius_and_accel() -> None:
    leader = VirtualLeader(VirtualLeaderConfig(speed_m_s=12.0, course_accel_m_s2=0.2))
    dt = 0.01
    samples = []
    for _ in range(1000):
        samples.append(leader.sample())
        leader.advance(dt)
    # constant horizontal turn: curvature a / v^2 -> radius 720 m
    chi_rate = 0.2 / 12.0
    assert leader.state[5] == pytest.approx(chi_rate * 10.0, rel=1e-9)
    fd = (samples[501].vel_ned_m_s - samples[499].vel_ned_m_s) / (2 * dt)
    assert_allclose(samples[500].accel_ned_m_s2, fd, atol=1e-6)
    assert np.linalg.norm(samples[500].accel_ned_m_s2) == pytest.approx(0.2, rel=1e-9)


def test_virtual_leader_climbs_with_positive_flight_path_accel() -> None:
    leader = VirtualLeader(VirtualLeaderConfig(speed_m_s=12.0, flight_path_accel_m_s2=0.2))
    dt = 0.01
    before = leader.sample()
    leader.advance(dt)
    after = leader.sample()
    assert after.vel_ned_m_s[2] < 0.0  # climbing: down velocity negative
    fd = (after.vel_ned_m_s - before.vel_ned_m_s) / dt
    assert_allclose(before.accel_ned_m_s2, fd, atol=1e-3)


def test_circle_leader_stays_on_circle_ccw() -> None:
    profile = CircleProfile(kind="circle", center_ne_m=(-5.0, 0.0), radius_m=90.0, speed_m_s=1.0)
    leader = ScriptedLeader(profile, np.zeros(3))
    m = PerfectTrackingModel(np.array([[-95.0, 0.0, -10.0]]), np.zeros((1, 3)), VelocityLimits.unbounded(1))
    first = leader.command(0.0, m.pos_ned_m[0], m.vel_ned_m_s[0])
    assert_allclose(first, [0.0, 1.0, 0.0], atol=1e-12)  # from the south point, east = ccw on a map
    radii = []
    for k in range(60_000):
        m.step(leader.command(k * 0.01, m.pos_ned_m[0], m.vel_ned_m_s[0])[None, :], 0.01)
        radii.append(math.hypot(m.pos_ned_m[0, 0] + 5.0, m.pos_ned_m[0, 1]))
    assert max(abs(r - 90.0) for r in radii) < 1e-3
    assert m.pos_ned_m[0, 2] == pytest.approx(-10.0)


def test_stage_profile_accel_rule_s1_and_sine() -> None:
    profile = StagesProfile.model_validate(
        {
            "kind": "stages",
            "stages": [
                {"until_s": 50, "accel_ned_m_s2": [0, 0, 0]},
                {"until_s": 150, "accel_sine": {"amplitude_ned_m_s2": [0, 0, -1], "period_s": 100}},
                {"velocity_ned_m_s": [0, 3, 0]},
            ],
        }
    )
    leader = ScriptedLeader(profile, np.ones(3))
    vel = np.array([0.0, 3.0, 0.0])
    assert_allclose(leader.command(10.0, np.zeros(3), vel), vel)
    # t = 75 s: sin(2 pi 75 / 100) = -1 -> a_D = +1, v_sp = v + tau a
    assert_allclose(leader.command(75.0, np.zeros(3), vel), [0.0, 3.0, 1.0], atol=1e-12)
    assert_allclose(leader.command(200.0, np.zeros(3), np.zeros(3)), [0.0, 3.0, 0.0])


def test_speed_bound_never_pushes_below_a_positive_lower_bound() -> None:
    lim = VelocityLimits(
        np.array([[-0.35, 1.0, -0.4]]),
        np.array([[0.35, 5.0, 0.4]]),
        np.array([1.05]),
        np.array([np.inf]),
        np.array([1]),
    )
    v = lim.project(np.array([[0.35, 1.0, 0.0]]))
    assert v[0, 1] >= 1.0
    assert np.linalg.norm(v) <= 1.05 + 1e-9


def test_accel_feedforward_target_is_projected() -> None:
    lim = VelocityLimits(
        np.full((1, 3), -1.0), np.full((1, 3), 1.0), np.array([np.inf]), np.array([np.inf]), np.array([0])
    )
    m = FirstOrderVelocityModel(
        np.zeros((1, 3)), np.zeros((1, 3)), np.full((1, 3), 0.5), lim, project_state=False
    )
    m.step(np.array([[1.0, 0.0, 0.0]]), 10.0, np.array([[4.0, 0.0, 0.0]]))  # 1 + 0.5 * 4 = 3 > 1
    assert m.vel_ned_m_s[0, 0] == pytest.approx(1.0, abs=1e-6)
