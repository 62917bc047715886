"""ZHANG back-stepping law, laws.md 3.3-3.4: (Z3)-(Z9), frames, link loss, dense == sparse."""

from __future__ import annotations

import copy
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from numpy.testing import assert_allclose

from gcs_formation.frames import speed_course_fpa_to_vel_ned, vel_ned_to_speed_course_fpa
from gcs_formation.laws import build_law
from gcs_formation.laws.backstepping import (
    BacksteppingLaw,
    BacksteppingParams,
    backstepping_commands,
    desired_states,
    zoh_gain_s,
)
from gcs_formation.laws.base import LawInput, LeaderSample
from gcs_formation.laws.graph import Coupling
from gcs_formation.mission.loader import load_mission, parse_mission
from gcs_formation.models.limits import VelocityLimits
from gcs_formation.models.point_mass_3dof import PointMass3DOFModel
from gcs_formation.simulate import simulate

MISSIONS = Path(__file__).resolve().parents[2] / "missions"
NEU = np.array([1.0, 1.0, -1.0])
COMPLETE3 = np.ones((3, 3)) - np.eye(3)
TAU = (0.1, 0.1, 0.1)
LAM = (2.0, 2.0, 2.0)


def u_of_t(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A smooth u(t) (k, 3) in (N, E, Up) and its exact derivative."""
    u = np.stack([12 + 3 * np.sin(t), 5 * np.cos(2 * t) - 2, 2 * np.sin(3 * t) + 1], axis=1)
    du = np.stack([3 * np.cos(t), -10 * np.sin(2 * t), 6 * np.cos(3 * t)], axis=1)
    return u, du


def law_input(
    pos_ned: np.ndarray,
    vel_ned: np.ndarray,
    leader: LeaderSample,
    t_s: float = 0.0,
    leader_up: np.ndarray | None = None,
    neighbor_up: np.ndarray | None = None,
) -> LawInput:
    n = pos_ned.shape[0]
    return LawInput(
        t_s=t_s,
        pos_ned_m=pos_ned,
        vel_ned_m_s=vel_ned,
        leader=leader,
        leader_link_up=np.ones(n, bool) if leader_up is None else leader_up,
        neighbor_link_up=np.ones((n, n), bool) if neighbor_up is None else neighbor_up,
    )


LEADER = LeaderSample(np.array([5.0, -3.0, -20.0]), np.array([11.0, 4.0, -1.5]), np.array([-0.1, 0.25, -0.2]))
OFFSETS = np.array([[0.0, 0.0, 0.0], [-20.0, -20.0, 0.0], [-20.0, 20.0, 3.0]])


def make_law(
    inner: str = "accel_ff",
    feedforward: bool = True,
    adjacency: np.ndarray = COMPLETE3,
    pinned: tuple[int, ...] = (0,),
    offsets: np.ndarray = OFFSETS,
    sparse: bool = False,
    sample_time_s: float | None = None,
) -> BacksteppingLaw:
    params = BacksteppingParams(
        inner_loop=inner,
        feedforward=feedforward,
        sample_time_s=sample_time_s,  # type: ignore[arg-type]
    )
    return BacksteppingLaw(params, offsets, Coupling.build(adjacency, list(pinned), sparse=sparse))


# ---------------------------------------------------------------- (Z8)


def test_z8_rates_match_finite_differences() -> None:
    t = np.linspace(0.0, 6.0, 25)
    u, du = u_of_t(t)
    d = desired_states(u, du)
    h = 1e-5
    plus = desired_states(*u_of_t(t + h))
    minus = desired_states(*u_of_t(t - h))
    fd_speed = (plus.speed_m_s - minus.speed_m_s) / (2 * h)
    fd_fpa = (plus.flight_path_rad - minus.flight_path_rad) / (2 * h)
    fd_course = np.angle(np.exp(1j * (plus.course_rad - minus.course_rad))) / (2 * h)
    assert_allclose(d.speed_rate_m_s2, fd_speed, rtol=1e-6, atol=1e-7)
    assert_allclose(d.flight_path_rate_rad_s, fd_fpa, rtol=1e-6, atol=1e-7)
    assert_allclose(d.course_rate_rad_s, fd_course, rtol=1e-6, atol=1e-7)
    assert_allclose(d.speed_m_s, np.linalg.norm(u, axis=1))
    assert_allclose(d.course_rad, np.arctan2(u[:, 1], u[:, 0]))
    assert_allclose(d.flight_path_rad, np.arctan2(u[:, 2], np.hypot(u[:, 0], u[:, 1])))


def test_z8_singularities_hold_angles() -> None:
    u = np.array([[0.0, 0.0, 5.0], [0.0, 0.0, 0.0], [3.0, 4.0, 0.0]])
    du = np.array([[1.0, 2.0, 3.0], [1.0, 1.0, 1.0], [0.0, 1.0, 0.0]])
    d = desired_states(
        u, du, hold_course_rad=np.array([0.7, -0.2, 9.0]), hold_flight_path_rad=np.array([0.1, 0.3, 9.0])
    )
    assert d.course_rad[0] == 0.7 and d.course_rate_rad_s[0] == 0.0  # vertical u: chi held
    assert d.flight_path_rad[0] == pytest.approx(math.pi / 2)
    assert d.flight_path_rate_rad_s[0] == 0.0
    assert d.course_rad[1] == -0.2 and d.flight_path_rad[1] == 0.3  # u = 0: both held
    assert d.speed_rate_m_s2[1] == 0.0
    assert d.course_rad[2] == pytest.approx(math.atan2(4, 3))
    assert np.isfinite([d.speed_rate_m_s2, d.course_rate_rad_s, d.flight_path_rate_rad_s]).all()


# ---------------------------------------------------------------- (Z9) against the Z1 model


def z1_case() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    speed = np.array([10.0, 14.0, 11.0, 20.0])
    course = np.array([0.3, -0.4, 3.0, -2.9])
    fpa = np.array([0.0, 0.05, -0.05, 0.3])
    u, du = u_of_t(np.array([0.3, 1.1, 2.0, 4.5]))
    return speed, course, fpa, np.stack([u, du])


@pytest.mark.parametrize("zoh", [False, True])
def test_z9_inverts_the_z1_model(zoh: bool) -> None:
    """One step of the ideal (Z1) model, fed through the NED setpoint vector, yields
    dx/dt = dx_d/dt - lambda e_x for x = v, gamma, chi: the imposed error dynamics.

    Continuous gain tau: the instantaneous rate (tiny step). ZOH gain: exactly over T.
    """
    speed, course, fpa, (u, du) = z1_case()
    k = speed.size
    d = desired_states(u, du)
    dt = 0.01 if zoh else 1e-7
    gain = zoh_gain_s(np.array(TAU), dt) if zoh else np.array(TAU)
    v_c, g_c, c_c, errors = backstepping_commands(speed, fpa, course, d, gain, LAM)
    assert (v_c > 0).all() and (np.abs(g_c) < math.pi / 2).all()  # representable as a vector
    model = PointMass3DOFModel(
        np.zeros((k, 3)),
        speed_course_fpa_to_vel_ned(speed, course, fpa),
        np.tile(TAU, (k, 1)),
        VelocityLimits.unbounded(k),
    )
    model.step(speed_course_fpa_to_vel_ned(v_c, c_c, g_c), dt)
    rate_v = (model.speed_m_s - speed) / dt
    rate_g = (model.flight_path_rad - fpa) / dt
    rate_c = np.angle(np.exp(1j * (model.course_rad - course))) / dt
    e_v, e_g, e_c = errors.T
    rtol = 1e-6
    assert_allclose(rate_v, d.speed_rate_m_s2 - 2.0 * e_v, rtol=rtol, atol=1e-6)
    assert_allclose(rate_g, d.flight_path_rate_rad_s - 2.0 * e_g, rtol=rtol, atol=1e-6)
    assert_allclose(rate_c, d.course_rate_rad_s - 2.0 * e_c, rtol=rtol, atol=1e-6)


def test_zoh_gain() -> None:
    assert_allclose(zoh_gain_s(0.1, 1e-9), 0.1, rtol=1e-7)  # -> tau as T -> 0
    assert_allclose(zoh_gain_s(0.1, 0.01), 0.01 / (1 - math.exp(-0.1)))
    p = BacksteppingParams(sample_time_s=None)
    assert_allclose(p.inner_gain_s(), TAU)


# ---------------------------------------------------------------- (Z3)-(Z7)


def random_state(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    pos = rng.normal(0.0, 30.0, (n, 3))
    vel = rng.normal(0.0, 2.0, (n, 3)) + np.array([12.0, 0.0, 0.0])
    return pos, vel


def expected_u(
    law: BacksteppingLaw, pos_ned: np.ndarray, vel_ned: np.ndarray, leader: LeaderSample
) -> tuple[np.ndarray, np.ndarray]:
    """(Z5), (Z7) written out in NED (the law is linear, so the frame does not matter)."""
    m = np.asarray(law.coupling.matrix.toarray() if law.coupling.is_sparse else law.coupling.matrix)
    delta = pos_ned - leader.pos_ned_m - law.offsets_ned_m
    eps, eps_dot = m @ delta, m @ (vel_ned - leader.vel_ned_m_s)
    if law.params.feedforward:
        return leader.vel_ned_m_s - 2.0 * eps, leader.accel_ned_m_s2 - 2.0 * eps_dot
    return -2.0 * eps, -2.0 * eps_dot


@pytest.mark.parametrize("feedforward", [True, False])
def test_accel_ff_outputs_u_and_analytic_u_dot(feedforward: bool) -> None:
    law = make_law("accel_ff", feedforward)
    pos, vel = random_state(3, 1)
    out = law.step(law_input(pos, vel, LEADER))
    u, du = expected_u(law, pos, vel, LEADER)
    assert_allclose(out.vel_sp_ned_m_s, u, rtol=1e-12, atol=1e-12)
    assert out.accel_ff_ned_m_s2 is not None
    assert_allclose(out.accel_ff_ned_m_s2, du, rtol=1e-12, atol=1e-12)
    assert_allclose(out.diagnostics["virtual_velocity_ned_m_s"], u, atol=1e-12)


def test_u_dot_is_not_a_numerical_derivative() -> None:
    """du/dt depends only on the current measured velocities, not on the previous sample."""
    law_a, law_b = make_law("accel_ff"), make_law("accel_ff")
    pos, vel = random_state(3, 2)
    law_a.step(law_input(pos + 100.0, vel - 3.0, LEADER, t_s=0.0))
    out_a = law_a.step(law_input(pos, vel, LEADER, t_s=0.01))
    out_b = law_b.step(law_input(pos, vel, LEADER, t_s=0.01))
    assert out_a.accel_ff_ned_m_s2 is not None and out_b.accel_ff_ned_m_s2 is not None
    assert_allclose(out_a.accel_ff_ned_m_s2, out_b.accel_ff_ned_m_s2, atol=1e-12)


def test_lead_inner_loop() -> None:
    law = make_law("lead")
    pos, vel = random_state(3, 3)
    out = law.step(law_input(pos, vel, LEADER))
    u, du = expected_u(law, pos, vel, LEADER)
    assert out.accel_ff_ned_m_s2 is None
    assert_allclose(out.vel_sp_ned_m_s, u + 0.1 * du, atol=1e-12)


def test_ned_up_boundary_conversion() -> None:
    """A single pinned vehicle 10 m below its slot climbs: u_up = +alpha * 10 -> NED vz < 0."""
    leader = LeaderSample(np.zeros(3), np.array([12.0, 0.0, 0.0]), np.zeros(3))
    law = make_law("accel_ff", adjacency=np.zeros((1, 1)), offsets=np.zeros((1, 3)))
    out = law.step(law_input(np.array([[0.0, 0.0, 10.0]]), np.array([[12.0, 0.0, 0.0]]), leader))
    assert_allclose(out.vel_sp_ned_m_s, [[12.0, 0.0, -20.0]], atol=1e-12)
    # The back-stepping output for the same case points up too: gamma_c > 0.
    bs = make_law("backstepping", adjacency=np.zeros((1, 1)), offsets=np.zeros((1, 3)))
    sp = bs.step(law_input(np.array([[0.0, 0.0, 10.0]]), np.array([[12.0, 0.0, 0.0]]), leader))
    assert sp.vel_sp_ned_m_s[0, 2] < 0.0
    _, _, fpa_c = vel_ned_to_speed_course_fpa(sp.vel_sp_ned_m_s)
    assert fpa_c[0] > 0.0


def test_in_formation_follows_the_leader() -> None:
    """delta = 0 and v = dp_r/dt: eps = 0, so u = dp_r/dt and du/dt = d2p_r/dt2."""
    pos = LEADER.pos_ned_m + OFFSETS
    vel = np.tile(LEADER.vel_ned_m_s, (3, 1))
    out = make_law("accel_ff").step(law_input(pos, vel, LEADER))
    assert_allclose(out.vel_sp_ned_m_s, vel, atol=1e-12)
    assert out.accel_ff_ned_m_s2 is not None
    assert_allclose(out.accel_ff_ned_m_s2, np.tile(LEADER.accel_ned_m_s2, (3, 1)), atol=1e-12)
    bs = make_law("backstepping").step(law_input(pos, vel, LEADER))
    assert_allclose(bs.diagnostics["inner_errors"], 0.0, atol=1e-12)


def test_backstepping_step_matches_z8_z9() -> None:
    law = make_law("backstepping")
    pos, vel = random_state(3, 4)
    out = law.step(law_input(pos, vel, LEADER))
    u, du = expected_u(law, pos, vel, LEADER)
    d = desired_states(u * NEU, du * NEU)
    speed, course, fpa = vel_ned_to_speed_course_fpa(vel)
    v_c, g_c, c_c, _ = backstepping_commands(speed, fpa, course, d, TAU, LAM)
    assert (v_c > 0).all()
    assert_allclose(out.vel_sp_ned_m_s, speed_course_fpa_to_vel_ned(v_c, c_c, g_c), atol=1e-10)


def test_negative_speed_command_keeps_direction() -> None:
    """v_c < 0 cannot be sent as a vector: the floor keeps (gamma_c, chi_c) instead of
    reversing them."""
    # On the slot, u = 1 m/s North, but dv_d/dt = -238 m/s^2: v_c = 16 + 0.2 - 23.8 < 0.
    leader = LeaderSample(np.zeros(3), np.array([1.0, 0.0, 0.0]), np.array([-200.0, 0.0, 0.0]))
    law = make_law("backstepping", adjacency=np.zeros((1, 1)), offsets=np.zeros((1, 3)))
    out = law.step(law_input(np.zeros((1, 3)), np.array([[20.0, 0.0, 0.0]]), leader))
    assert out.diagnostics["speed_cmd_m_s"][0] < 0.0
    assert np.linalg.norm(out.vel_sp_ned_m_s[0]) == pytest.approx(law.params.min_speed_cmd_m_s)
    assert out.vel_sp_ned_m_s[0, 0] > 0.0  # still along +North, not reversed


# ---------------------------------------------------------------- lost links


def test_lost_neighbor_link_uses_last_received_error() -> None:
    law = make_law("accel_ff")
    pos1, vel1 = random_state(3, 5)
    pos2, vel2 = random_state(3, 6)
    pos3, vel3 = random_state(3, 7)
    law.step(law_input(pos1, vel1, LEADER, t_s=0.0))
    down = np.ones((3, 3), bool)
    down[1, 0] = False  # row 1 stops hearing row 0
    out2 = law.step(law_input(pos2, vel2, LEADER, t_s=0.01, neighbor_up=down))
    out3 = law.step(law_input(pos3, vel3, LEADER, t_s=0.02, neighbor_up=down))

    def manual(
        pos: np.ndarray, vel: np.ndarray, held_pos: np.ndarray, held_vel: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        delta = pos - LEADER.pos_ned_m - OFFSETS
        ddot = vel - LEADER.vel_ned_m_s
        h_delta = held_pos[0] - LEADER.pos_ned_m - OFFSETS[0]
        h_ddot = held_vel[0] - LEADER.vel_ned_m_s
        eps1 = 2 * delta[1] - h_delta - delta[2]
        eps1_dot = 2 * ddot[1] - h_ddot - ddot[2]
        return LEADER.vel_ned_m_s - 2 * eps1, LEADER.accel_ned_m_s2 - 2 * eps1_dot

    for out, pos, vel in ((out2, pos2, vel2), (out3, pos3, vel3)):
        u1, du1 = manual(pos, vel, pos1, vel1)  # held since sample 1, across two samples
        assert_allclose(out.vel_sp_ned_m_s[1], u1, atol=1e-10)
        assert out.accel_ff_ned_m_s2 is not None
        assert_allclose(out.accel_ff_ned_m_s2[1], du1, atol=1e-10)
        # Rows 0 and 2 hear everyone: plain (L+B).
        u, _ = expected_u(law, pos, vel, LEADER)
        assert_allclose(out.vel_sp_ned_m_s[[0, 2]], u[[0, 2]], atol=1e-10)
    pos4, vel4 = random_state(3, 8)
    out4 = law.step(law_input(pos4, vel4, LEADER, t_s=0.03))  # link back
    assert_allclose(out4.vel_sp_ned_m_s, expected_u(law, pos4, vel4, LEADER)[0], atol=1e-10)


def test_lost_leader_link_propagates_last_sample() -> None:
    law = make_law("accel_ff", adjacency=np.zeros((1, 1)), offsets=np.zeros((1, 3)))
    pos, vel = np.array([[3.0, 1.0, -2.0]]), np.array([[10.0, 1.0, 0.5]])
    law.step(law_input(pos, vel, LEADER, t_s=1.0))
    garbage = LeaderSample(np.full(3, 1e6), np.full(3, 1e6), np.full(3, 1e6))
    dt = 0.5
    out = law.step(law_input(pos, vel, garbage, t_s=1.0 + dt, leader_up=np.array([False])))
    p_r = LEADER.pos_ned_m + LEADER.vel_ned_m_s * dt + 0.5 * LEADER.accel_ned_m_s2 * dt**2
    v_r = LEADER.vel_ned_m_s + LEADER.accel_ned_m_s2 * dt
    assert_allclose(out.vel_sp_ned_m_s[0], v_r - 2.0 * (pos[0] - p_r), atol=1e-9)
    assert out.accel_ff_ned_m_s2 is not None
    expected_du = LEADER.accel_ned_m_s2 - 2.0 * (vel[0] - v_r)
    assert_allclose(out.accel_ff_ned_m_s2[0], expected_du, atol=1e-9)


# ---------------------------------------------------------------- sparse, metrics, missions


@pytest.mark.parametrize("inner", ["backstepping", "lead", "accel_ff"])
def test_sparse_equals_dense(inner: str) -> None:
    n = 60
    a = np.zeros((n, n))
    i = np.arange(n)
    a[i, (i - 1) % n] = a[i, (i + 3) % n] = 1.0
    rng = np.random.default_rng(9)
    offsets = rng.normal(0.0, 20.0, (n, 3))
    dense = make_law(inner, adjacency=a, pinned=(0, 7), offsets=offsets, sample_time_s=0.01)
    sparse = make_law(inner, adjacency=a, pinned=(0, 7), offsets=offsets, sparse=True, sample_time_s=0.01)
    down = np.ones((n, n), bool)
    down[1, 0] = down[5, 2] = False
    leader_up = np.ones(n, bool)
    leader_up[7] = False
    for k, (nb, ld) in enumerate([(None, None), (down, leader_up), (None, None)]):
        pos, vel = random_state(n, 10 + k)
        inp = law_input(pos, vel, LEADER, t_s=0.01 * k, leader_up=ld, neighbor_up=nb)
        out_d, out_s = dense.step(inp), sparse.step(inp)
        assert_allclose(out_s.vel_sp_ned_m_s, out_d.vel_sp_ned_m_s, rtol=1e-12, atol=1e-10)


def test_formation_error_vectorised() -> None:
    law = make_law()
    rng = np.random.default_rng(11)
    pos = rng.normal(size=(7, 3, 3))
    lead = rng.normal(size=(7, 3))
    err = law.formation_error_m(np.arange(7.0), pos, pos * 0, lead, lead * 0)
    assert err.shape == (7, 3)
    k, i = 4, 2
    assert err[k, i] == pytest.approx(np.linalg.norm(pos[k, i] - lead[k] - OFFSETS[i]))
    assert law.relative_measurement(pos[0], lead[0]) is None


def test_steady_lag_of_the_default_graph() -> None:
    assert_allclose(make_law().steady_lag_m(12.0), [18.0, 24.0, 24.0], rtol=1e-12)


def test_from_mission() -> None:
    m = load_mission(MISSIONS / "backstepping_3.yaml")
    law = build_law(m)
    assert isinstance(law, BacksteppingLaw) and law.name == "backstepping"
    assert_allclose(law.offsets_ned_m, OFFSETS * [1, 1, 0])
    assert law.params.sample_time_s == m.timing.law_period_s
    assert law.params.alpha_1_s == 2.0 and law.params.feedforward
    assert law.coupling.lambda_min() == pytest.approx(2 - math.sqrt(3))


def test_from_mission_shape_rotated_by_leader_course() -> None:
    data = yaml.safe_load((MISSIONS / "backstepping_3.yaml").read_text())
    data["formation"].pop("offsets_ned_m")
    data["formation"]["shape"] = {"name": "diamond", "spacing_m": 10.0}
    data["leader"]["virtual"]["course_rad"] = math.pi / 2  # leader heads East
    law = BacksteppingLaw.from_mission(parse_mission(data, "shape.yaml"))
    # FRD (-2s, 0), (-s, +s), (-s, -s) with forward = East, right = South.
    assert_allclose(law.offsets_ned_m, [[0, -20, 0], [-10, -10, 0], [10, -10, 0]], atol=1e-12)


@pytest.mark.parametrize("inner", ["lead", "accel_ff"])
def test_velocity_loop_inner_loops_converge(inner: str) -> None:
    """laws.md 3.7: with a first-order velocity autopilot (tau_ap = 0.1 s), 'lead' and
    'accel_ff' give the same (Z6) closed loop as the back-stepping inner loop."""
    data = yaml.safe_load((MISSIONS / "backstepping_3.yaml").read_text())
    data = copy.deepcopy(data)
    for v in data["vehicles"]:
        v["model"] = {"kind": "first_order", "tau_s": [0.1, 0.1, 0.1]}
    data["formation"]["inner_loop"] = inner
    data["formation"]["tau_ap_s"] = 0.1
    res = simulate(parse_mission(data, f"{inner}.yaml"))
    lm = res.metrics["law_metrics"]
    assert lm["max_error_20s_m"] <= 0.01
    assert lm["log_slope_5_15_1_s"] == pytest.approx(lm["expected_rate_1_s"], rel=0.10)


# ---------------------------------------------------------------- formation.frame: course


def _turning_z_t1(frame: str) -> dict:
    """Z-T1 with its virtual leader in a level 0.1 rad/s turn (a_chi 1.2 m/s^2 at 12 m/s)
    for 40 s: four radians, the offsets (NED at the leader's initial course 0) turning."""
    data = yaml.safe_load((MISSIONS / "backstepping_3.yaml").read_text())
    data["formation"]["frame"] = frame
    data["leader"]["virtual"].update(course_accel_m_s2=1.2, flight_path_accel_m_s2=0.0)
    data["timing"]["duration_s"] = 40.0
    return data


def _leader_frame_error_m(data: dict) -> tuple[float, float]:
    """After 20 s: the recorded positions' largest distance from the offsets turned by the
    leader's course, computed from the recording alone, and the law's own metric [m]."""
    rec = simulate(parse_mission(data, "turning.yaml")).recording
    late = rec.t_s >= 20.0
    lead_v = rec.leader_vel_ned_m_s[late]
    rel = rec.pos_ned_m[late] - rec.leader_pos_ned_m[late][:, None, :]
    rel_ne = (rel[..., 0] + 1j * rel[..., 1]) * np.exp(-1j * np.arctan2(lead_v[:, 1], lead_v[:, 0]))[:, None]
    body = np.array([0.0, -20.0 - 20.0j, -20.0 + 20.0j])
    return float(np.abs(rel_ne - body).max()), float(np.nanmax(rec.formation_error_m[late]))


def test_course_frame_turns_the_offsets_with_the_virtual_leader() -> None:
    """On a 0.1 rad/s turn the slots move at omega r = 2.8 m/s about the leader; with their
    rotation and its acceleration fed forward the vehicles hold them to 1 mm (the paper's
    fixed NED offsets leave them tens of metres off the leader-relative slots), and the
    law's metric says what the recording says."""
    turned, metric = _leader_frame_error_m(_turning_z_t1("course"))
    assert turned < 1e-3 and metric == pytest.approx(turned, abs=1e-4)
    fixed, fixed_metric = _leader_frame_error_m(_turning_z_t1("fixed"))
    assert fixed > 40.0 and fixed_metric < 1e-3  # held, but to offsets that do not turn


def test_turning_offsets_rates_are_the_derivatives() -> None:
    """Offsets, rates and accelerations of a Z2 leader that speeds up in a turn (constant
    a_chi and tangential acceleration: omega falls as it speeds up) against central
    differences of the offsets over time; a slow leader holds the frame still."""
    from gcs_formation.laws.leader_frame import turning_offsets

    a_t, a_chi, v0 = 0.5, 1.2, 12.0

    def leader(t: float) -> tuple[complex, complex]:
        speed = v0 + a_t * t
        course = a_chi / a_t * math.log(speed / v0)  # d course/dt = a_chi / speed
        heading = np.exp(1j * course)
        return speed * heading, (a_t + 1j * a_chi) * heading

    body = np.array([-20.0 - 20.0j, 5.0 + 3.0j])
    held = np.zeros(2)

    def at(t: float) -> tuple[np.ndarray, ...]:
        v, a = leader(t)
        return turning_offsets(body, np.full(2, v), np.full(2, a), held, 0.5)

    t, h = 7.0, 1e-4
    _, off, rate, acc = at(t)
    assert_allclose(rate, (at(t + h)[1] - at(t - h)[1]) / (2 * h), rtol=1e-6)
    assert_allclose(acc, (at(t + h)[2] - at(t - h)[2]) / (2 * h), rtol=1e-5)
    yaw, off, rate, acc = turning_offsets(body, np.full(2, 0.3 + 0j), np.full(2, 1j), np.full(2, 0.7), 0.5)
    assert_allclose(yaw, 0.7) and assert_allclose(off, body * np.exp(0.7j))
    assert not rate.any() and not acc.any()


def test_course_frame_with_phases_is_a_mission_error() -> None:
    from gcs_formation.errors import MissionConfigError

    data = yaml.safe_load((MISSIONS / "backstepping_3.yaml").read_text())
    data["formation"]["frame"] = "course"
    data["schema_version"] = 2
    data["phases"] = [
        {"name": "v", "end": {"after_s": 5.0}},
        {"name": "line", "offsets_ned_m": {1: [0.0, 0.0, 0.0], 2: [-30.0, 0.0, 0.0], 3: [-60.0, 0.0, 0.0]}},
    ]
    with pytest.raises(MissionConfigError) as err:
        parse_mission(data, "phased.yaml")
    assert str(err.value) == (
        "phased.yaml: formation.frame: fixed with phases (their transitions are planned in NED)"
    )
