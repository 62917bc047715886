"""The BAST law of laws.md §2 sample by sample: camera geometry, setpoints, the saturated law
(B8)-(B11), the setpoint mapping of §2.8, the leader row, and the estimator modes."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from gcs_formation.estimation import HoltDes
from gcs_formation.frames import rot2
from gcs_formation.laws import build_law
from gcs_formation.laws.base import LawInput, LawOutput, LeaderSample
from gcs_formation.laws.des_follower import (
    DIAGNOSTIC_KEYS,
    DesFollowerLaw,
    formation_action,
    params_from_mission,
    saturation,
)
from gcs_formation.mission.loader import load_mission
from gcs_formation.mission.schema import Mission, NamedShape

MISSIONS = Path(__file__).resolve().parents[2] / "missions"
CAM = np.array([0.15, 0.0])
V_MAX = np.array([3.0, 3.0])
D_MAX = np.array([15.0, 15.0])


def _mission(name: str = "des_commloss", **formation: object) -> Mission:
    m = load_mission(MISSIONS / f"{name}.yaml")
    if not formation:
        return m
    return m.model_copy(update={"formation": m.formation.model_copy(update=formation)})


def _law(name: str = "des_commloss", **formation: object) -> DesFollowerLaw:
    law = build_law(_mission(name, **formation))
    assert isinstance(law, DesFollowerLaw)
    return law


def _initial_pos(m: Mission) -> np.ndarray:
    return np.array([v.initial.position_ned_m for v in m.vehicles], dtype=float)


def _step(
    law: DesFollowerLaw,
    pos: np.ndarray,
    v_rx: tuple[float, float],
    link: bool,
    meas: np.ndarray | None = None,
    use_meas: bool = True,
) -> LawOutput:
    n = pos.shape[0]
    if use_meas and meas is None:
        meas = law.relative_measurement(pos, pos[0])
    return law.step(
        LawInput(
            t_s=0.0,
            pos_ned_m=pos,
            vel_ned_m_s=np.zeros((n, 3)),
            leader=LeaderSample(pos[0].copy(), np.array([v_rx[0], v_rx[1], 0.0]), np.zeros(3)),
            leader_link_up=np.full(n, link),
            neighbor_link_up=np.ones((n, n), dtype=bool),
            relative_measurement=meas,
        )
    )


# ----------------------------------------------------------------------------- geometry


def test_camera_measurement_at_the_circle_take_off() -> None:
    """Diamond take-off (yaw 90 deg): F1 sees the leader 25 m dead ahead of its CoG."""
    m = _mission("diamond")
    law = _law("diamond")
    meas = law.relative_measurement(_initial_pos(m), _initial_pos(m)[0])
    assert np.isnan(meas[0]).all()
    assert_allclose(meas[1], [25.0 - 0.15, 0.0], atol=1e-12)
    # F2 at (-110, -15): the leader is 15 m ahead and 15 m to the left in F2's body
    assert_allclose(meas[2], [math.hypot(14.85, 15.0), math.atan2(-15.0, 14.85)], atol=1e-12)
    assert_allclose(meas[3], [math.hypot(14.85, 15.0), math.atan2(15.0, 14.85)], atol=1e-12)


def test_rho_from_the_camera_is_the_leader_relative_to_the_cog() -> None:
    """rho_i = l + d [cos theta, sin theta] = R(delta_i)^T (P_L - P_i), for any yaw."""
    yaws = {1: 10.0, 2: -70.0, 3: 135.0, 4: 181.0}
    law = _law(yaw_deg=yaws)
    rng = np.random.default_rng(1)
    pos = rng.normal(0.0, 30.0, (4, 3))
    meas = law.relative_measurement(pos, pos[0])
    for row, vid in zip(range(1, 4), (2, 3, 4), strict=True):
        d, th = meas[row]
        rho = CAM + d * np.array([math.cos(th), math.sin(th)])
        truth = rot2(math.radians(yaws[vid])).T @ (pos[0, :2] - pos[row, :2])
        assert_allclose(rho, truth, atol=1e-9)
    assert np.all((meas[1:, 1] > -math.pi) & (meas[1:, 1] <= math.pi))


def test_setpoints_match_the_paper_tables() -> None:
    diamond = params_from_mission(_mission("diamond"))
    assert_allclose(diamond.setpoints_body_m, [[20, 0], [10, -10], [10, 10]], atol=1e-12)
    line = params_from_mission(_mission("des_triangle_line"))
    assert_allclose(line.setpoints_body_m, [[10, 0], [10, -10], [10, 10]], atol=0)
    triangle = NamedShape(name="triangle", spacing_m=10.0)
    tri = params_from_mission(_mission("des_triangle_line", setpoints_body_m=None, shape=triangle))
    assert_allclose(tri.setpoints_body_m, line.setpoints_body_m, atol=1e-12)


def test_shape_setpoint_with_unequal_yaws() -> None:
    """p_SP,i = -R(d_i)^T R(d_L) o_i: a follower turned 90 deg right sees the leader on its left."""
    m = _mission("diamond", yaw_deg={1: 0.0, 2: 90.0, 3: 0.0, 4: 0.0})
    sp = params_from_mission(m).setpoints_body_m
    # F1's offset is 20 m behind a North-facing leader: the leader is 20 m North of F1,
    # which F1 (facing East) sees on its left.
    assert_allclose(sp[0], [0.0, -20.0], atol=1e-12)
    assert_allclose(sp[1], [10.0, -10.0], atol=1e-12)


def test_formation_error_at_the_line_take_off() -> None:
    m = _mission("des_triangle_line")
    law = _law("des_triangle_line")
    pos = _initial_pos(m)[None]
    err = law.formation_error_body_m(pos, pos[:, 0])
    assert_allclose(err[0], [[0, 0], [-2, 0], [-2, 2], [-2, -2]], atol=1e-12)
    norm = law.formation_error_m(np.zeros(1), pos, np.zeros_like(pos), pos[:, 0], np.zeros((1, 3)))
    assert_allclose(norm[0], [0, 2, 2 * math.sqrt(2), 2 * math.sqrt(2)], atol=1e-12)


def test_formation_error_is_vectorised_and_uses_the_camera_definition() -> None:
    law = _law(yaw_deg={1: 0.0, 2: 30.0, 3: -45.0, 4: 100.0})
    rng = np.random.default_rng(2)
    pos = rng.normal(0.0, 20.0, (6, 4, 3))
    zeros = np.zeros_like(pos)
    err = law.formation_error_m(np.arange(6.0), pos, zeros, pos[:, 0], zeros[:, 0])
    sp = law.params.setpoints_body_m
    for k in range(6):
        meas = law.relative_measurement(pos[k], pos[k, 0])
        rho = CAM + meas[1:, :1] * np.column_stack([np.cos(meas[1:, 1]), np.sin(meas[1:, 1])])
        assert_allclose(err[k, 1:], np.linalg.norm(rho - sp, axis=1), atol=1e-9)
        assert err[k, 0] == 0.0


# ----------------------------------------------------------------------------- the law


def test_saturation_and_formation_action_values() -> None:
    assert_allclose(
        saturation(np.array([-30.0, -7.5, 0.0, 7.5, 30.0]), 3.0, 15.0), [-3.0, -1.5, 0.0, 1.5, 3.0]
    )
    eps = np.array([[3.0, 0.0], [0.0, 6.0], [30.0, 7.5], [-7.5, -30.0], [-2.0, 2.0]])
    gamma = formation_action(eps, V_MAX, D_MAX, 0.3)
    expected = [
        [0.6, 0.0],  # linear zone, gain V_m / D_m = 0.2 1/s
        [0.0, 1.2],
        [3.0 * (1 - 0.3 * 0.5), 1.5],  # x saturated, attenuated by A_y |sigma_y|
        [-1.5 * (1 - 0.3), -3.0],  # y saturated: the x action keeps 70 %
        [-0.4 * (1 - 0.3 * 2 / 15), 0.4],
    ]
    assert_allclose(gamma, expected, atol=1e-12)


def test_step_maps_the_law_to_ned_setpoints_with_altitude_hold() -> None:
    """(B17) with the link up at yaw 90 deg, and vD = -sat(k_h (h_ref - h), -1, 1)."""
    m = _mission("diamond")
    law = _law("diamond")
    pos = _initial_pos(m)
    pos[1, 2] = -5.0  # 5 m high: climb at the 1 m/s limit (vD = -1)
    pos[2, 2] = -10.5  # 10.5 m high: descend at 0.5 m/s
    v_rx = (0.2, 1.0)
    for _ in range(2):  # two equal samples: S = y exactly, so e_hat is the true error
        out = _step(law, pos, v_rx, True)
    delta = math.radians(90.0)
    rho = np.array([rot2(delta).T @ (pos[0, :2] - pos[r, :2]) for r in (1, 2, 3)])
    e = rho - law.params.setpoints_body_m
    gamma = formation_action(e, V_MAX, D_MAX, 0.3)
    v_cmd = (rot2(delta).T @ np.array(v_rx))[None] + gamma
    v_ne = v_cmd @ rot2(delta).T
    assert_allclose(out.vel_sp_ned_m_s[1:, :2], v_ne, atol=1e-12)
    assert_allclose(out.vel_sp_ned_m_s[1:, 2], [-1.0, 0.5, 0.0], atol=1e-12)
    assert_allclose(out.diagnostics["e_hat_body_m"][1:], e, atol=1e-12)


def test_leader_row_is_nan_and_diagnostics_are_complete() -> None:
    m = _mission()
    out = _step(_law(), _initial_pos(m), (0.3, 0.3), True)
    assert np.isnan(out.vel_sp_ned_m_s[0]).all()
    assert np.isfinite(out.vel_sp_ned_m_s[1:]).all()
    assert out.accel_ff_ned_m_s2 is None
    assert set(out.diagnostics) == set(DIAGNOSTIC_KEYS)
    for key, value in out.diagnostics.items():
        assert value.shape[0] == 4, key
        assert np.isnan(value[0]).all(), key
        assert np.isfinite(value[1:]).all(), key
    assert_allclose(out.diagnostics["c_n"][1:], 1.0)


def test_des_two_sample_start_inside_the_law() -> None:
    """The first sample's e_hat uses y1; the second uses y2 (S_2 = y_2 by (B4))."""
    m = _mission()
    law = _law()
    pos = _initial_pos(m)
    meas1 = law.relative_measurement(pos, pos[0])
    pos2 = pos.copy()
    pos2[0, :2] += [0.4, -0.3]
    meas2 = law.relative_measurement(pos2, pos2[0])
    sp = law.params.setpoints_body_m
    for meas in (meas1, meas2):
        out = _step(law, pos, (0.0, 0.0), True, meas=meas)
        rho = CAM + meas[1:, :1] * np.column_stack([np.cos(meas[1:, 1]), np.sin(meas[1:, 1])])
        assert_allclose(out.diagnostics["e_hat_body_m"][1:], rho - sp, atol=1e-12)


def test_bearing_is_unwrapped_before_smoothing() -> None:
    """A leader right behind: raw bearings alternate about +-pi; their mean must stay behind."""
    law = _law()
    pos = np.zeros((4, 3))
    pos[1:, 0] = 20.0  # followers 20 m North of the leader, facing North
    pos[2, 1], pos[3, 1] = -1.0, 1.0
    meas = law.relative_measurement(pos, pos[0])
    for k in range(40):
        noisy = meas.copy()
        noisy[1:, 1] = math.pi - 0.01 if k % 2 else -math.pi + 0.01
        out = _step(law, pos, (0.0, 0.0), True, meas=noisy)
        e_hat = out.diagnostics["e_hat_body_m"][1:]
        assert np.all(e_hat[:, 0] < -29.0), k  # rho_x about -20 m, not +20 m


def test_use_prediction_feeds_the_forecast_error() -> None:
    """use_prediction: eps = e_tilde of (B6), from the m = 10 step DES forecast."""
    m = _mission()
    law = _law(use_prediction=True)
    ref = HoltDes(0.5, 0.5, k=6)
    pos = _initial_pos(m)
    sp = law.params.setpoints_body_m
    for k in range(5):
        pos[0, :2] += [0.05 * k, 0.02]  # leader moving away: a non-zero trend
        meas = law.relative_measurement(pos, pos[0])
        out = _step(law, pos, (0.0, 0.0), True, meas=meas)
        ref.update(np.concatenate([meas[1:, 0], meas[1:, 1]]))
    f = ref.forecast(10)
    rho_tilde = CAM + f[:3, None] * np.column_stack([np.cos(f[3:]), np.sin(f[3:])])
    gamma = formation_action(rho_tilde - sp, V_MAX, D_MAX, 0.3)
    assert_allclose(out.vel_sp_ned_m_s[1:, :2], gamma, atol=1e-12)  # yaw 0, V_L = 0
    s_d, s_th = ref.level[:3, None], ref.level[3:]
    rho_hat = CAM + s_d * np.column_stack([np.cos(s_th), np.sin(s_th)])
    assert_allclose(out.diagnostics["e_hat_body_m"][1:], rho_hat - sp, atol=1e-12)
    assert not np.allclose(rho_tilde, rho_hat)


def _fly(
    law: DesFollowerLaw,
    pos: np.ndarray,
    v: np.ndarray,
    samples: int,
    link: bool,
    v_rx: tuple[float, float] | None = None,
) -> tuple[LawOutput, np.ndarray]:
    """Translate the whole fleet at v (so the geometry is constant) for ``samples`` steps."""
    out = None
    for _ in range(samples):
        rx = tuple(v) if v_rx is None else v_rx
        out = _step(law, pos, rx, link)
        pos = pos.copy()
        pos[:, :2] += v * 0.01
    assert out is not None
    return out, pos


@pytest.mark.parametrize("estimator", ["leader_model", "off", "hold_last", "kalman"])
def test_every_estimator_uses_the_message_while_the_link_is_up(estimator: str) -> None:
    m = _mission()
    law = _law(estimator=estimator)
    v = np.array([0.3, 0.3])
    out, _ = _fly(law, _initial_pos(m), v, 50, True)
    assert_allclose(out.diagnostics["leader_vel_est_ned_m_s"][1:], np.tile(v, (3, 1)), atol=0)


@pytest.mark.parametrize(
    ("estimator", "expected"),
    [
        ("off", (0.0, 0.0)),  # ablation 1: no estimate
        ("hold_last", (0.3, 0.3)),  # ablation 2: the last received velocity
        ("leader_model", (0.3, 0.3)),  # R V_m, which equals V_L at the moment of the loss
    ],
)
def test_estimators_once_the_link_is_lost(estimator: str, expected: tuple[float, float]) -> None:
    """While the link is lost the broadcast velocity is ignored (here NaN)."""
    m = _mission()
    law = _law(estimator=estimator)
    v = np.array([0.3, 0.3])
    _, pos = _fly(law, _initial_pos(m), v, 100, True)
    out, _ = _fly(law, pos, v, 1, False, v_rx=(math.nan, math.nan))
    v_hat = out.diagnostics["leader_vel_est_ned_m_s"][1:]
    assert_allclose(v_hat, np.tile(expected, (3, 1)), atol=1e-9)
    assert_allclose(out.diagnostics["c_n"][1:], 0.0)
    assert np.isfinite(out.vel_sp_ned_m_s[1:]).all()
    has_model = estimator == "leader_model"
    assert np.isfinite(out.diagnostics["model_error_ned_m"][1:]).all() == has_model


def test_leader_model_estimate_recovers_a_new_leader_velocity_without_link() -> None:
    m = _mission()
    law = _law(estimator="leader_model")
    _, pos = _fly(law, _initial_pos(m), np.array([0.3, 0.3]), 100, True)
    out, _ = _fly(law, pos, np.array([0.5, -0.1]), 3000, False, v_rx=(math.nan, math.nan))
    v_hat = out.diagnostics["leader_vel_est_ned_m_s"][1:]
    assert_allclose(v_hat, np.tile([0.5, -0.1], (3, 1)), atol=1e-6)
    # eq. (19): e_m -> K^-1 V_L with K = 5 1/s
    e_m = out.diagnostics["model_error_ned_m"][1:]
    assert_allclose(e_m, np.tile([0.1, -0.02], (3, 1)), atol=1e-6)


def test_kalman_estimate_follows_the_camera_without_link() -> None:
    m = _mission()
    law = _law(estimator="kalman")
    _, pos = _fly(law, _initial_pos(m), np.array([0.3, 0.3]), 100, True)
    out, _ = _fly(law, pos, np.array([0.5, -0.1]), 3000, False, v_rx=(math.nan, math.nan))
    v_hat = out.diagnostics["leader_vel_est_ned_m_s"][1:]
    assert_allclose(v_hat, np.tile([0.5, -0.1], (3, 1)), atol=1e-3)


def test_missing_camera_sample_coasts() -> None:
    m = _mission()
    law = _law()
    pos = _initial_pos(m)
    _step(law, pos, (0.3, 0.3), True)
    _step(law, pos, (0.3, 0.3), True)
    meas = law.relative_measurement(pos, pos[0])
    meas[2] = np.nan
    out = _step(law, pos, (0.3, 0.3), True, meas=meas)
    assert np.isfinite(out.vel_sp_ned_m_s[1:]).all()


def test_without_a_camera_the_law_uses_the_measured_positions() -> None:
    m = _mission()
    pos = _initial_pos(m)
    a, b = _law(), _law()
    for _ in range(3):
        out_a = _step(a, pos, (0.3, 0.3), True)
        out_b = _step(b, pos, (0.3, 0.3), True, use_meas=False)
    assert_allclose(out_a.vel_sp_ned_m_s, out_b.vel_sp_ned_m_s, atol=0, equal_nan=True)


@pytest.mark.parametrize("name", [*sorted(p.stem for p in MISSIONS.glob("des_*.yaml")), "diamond"])
def test_every_des_mission_builds(name: str) -> None:
    law = _law(name)
    p = law.params
    assert p.leader_row == 0 and list(p.follower_rows) == [1, 2, 3]
    assert_allclose(p.model_gain_1_s, [5.0, 5.0])  # K = 1/tau, laws.md B3
    assert p.period_s == 0.01


def test_params_reject_another_law() -> None:
    m = load_mission(MISSIONS / "pigeon_v5.yaml")
    with pytest.raises(ValueError, match="des_follower"):
        params_from_mission(m)


def test_followers_hold_their_fixed_yaw_setpoint() -> None:
    mission = load_mission(Path(__file__).resolve().parents[2] / "missions" / "diamond.yaml")
    law = build_law(mission)
    pos = np.array([v.initial.position_ned_m for v in mission.vehicles])
    out = law.step(
        LawInput(
            0.0,
            pos,
            np.zeros((4, 3)),
            LeaderSample(pos[0], np.zeros(3), np.zeros(3)),
            np.ones(4, bool),
            np.ones((4, 4), bool),
            law.relative_measurement(pos, pos[0]),
        )
    )
    assert out.yaw_rad is not None
    assert np.isnan(out.yaw_rad[0])
    np.testing.assert_allclose(out.yaw_rad[1:], np.pi / 2)
