"""Estimators of laws.md §2.2/§2.4: Holt DES (B1)-(B4) against filterpy's g-h filter, its pure
twin, the first-order leader model (B12)-(B16) and the constant-velocity Kalman filter."""

from __future__ import annotations

import math

import numpy as np
import pytest
from filterpy.gh import GHFilter
from filterpy.kalman import KalmanFilter
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from gcs_formation.estimation import (
    HoltDes,
    KalmanLeaderEstimator,
    LeaderModelEstimator,
    constant_velocity_filter,
    holt_forecast,
    holt_update,
)

# ----------------------------------------------------------------------------- Holt DES


@pytest.mark.parametrize("dt_s", [1.0, 0.01, 0.37])
def test_holt_des_equals_gh_filter_step_for_step(dt_s: float) -> None:
    """Holt (alpha, lambda) is GHFilter(g=alpha, h=alpha*lambda); its dx is b / dt."""
    rng = np.random.default_rng(20200210)
    alpha = np.array([0.5, 0.2, 0.9, 0.5, 1.0])
    lam = np.array([0.5, 0.7, 0.1, 0.05, 1.0])
    y = np.cumsum(rng.normal(0.3, 1.0, (400, alpha.size)), axis=0)
    des = HoltDes(alpha, lam)
    des.update(y[0])
    des.update(y[1])
    # (B4) gives S_2 = y_2 and b_2 = y_2 - y_1: start the oracle there, trend as a rate.
    gh = GHFilter(x=y[1].copy(), dx=(y[1] - y[0]) / dt_s, dt=dt_s, g=alpha, h=alpha * lam)
    for n in range(2, y.shape[0]):
        des.update(y[n])
        x, dx = gh.update(y[n])
        assert_allclose(des.level, x, rtol=1e-12, atol=1e-9)
        assert_allclose(des.trend, dx * dt_s, rtol=1e-12, atol=1e-9)


def test_holt_des_two_sample_initialisation() -> None:
    """(B4): the first sample sets S = y1 (flat forecast), the second S = y2, b = y2 - y1;
    the third is the first (B1)/(B2) step from there."""
    des = HoltDes(0.5, 0.5, k=1)
    des.update(np.array([2.0]))
    assert des.level[0] == 2.0 and des.trend[0] == 0.0
    assert des.forecast(10)[0] == 2.0
    des.update(np.array([3.0]))
    assert des.level[0] == 3.0 and des.trend[0] == 1.0
    assert des.forecast(10)[0] == 13.0  # (B3) S + m b
    des.update(np.array([5.0]))
    s3 = 0.5 * 5.0 + 0.5 * (3.0 + 1.0)
    b3 = 0.5 * (s3 - 3.0) + 0.5 * 1.0
    assert des.level[0] == pytest.approx(s3) and des.trend[0] == pytest.approx(b3)


def test_pure_twin_equals_class() -> None:
    rng = np.random.default_rng(7)
    alpha, lam = np.array([0.5, 0.3, 0.8]), np.array([0.5, 0.6, 0.2])
    y = rng.normal(size=(200, 3))
    des = HoltDes(alpha, lam)
    for row in y:
        des.update(row)
    level, trend = y[1].copy(), y[1] - y[0]
    for row in y[2:]:
        level, trend = holt_update(level, trend, row, alpha, lam)
    assert_allclose(des.level, level, rtol=0, atol=1e-12)
    assert_allclose(des.trend, trend, rtol=0, atol=1e-12)
    assert_allclose(des.forecast(10), holt_forecast(level, trend, 10), atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(
    alpha=st.floats(0.01, 1.0),
    lam=st.floats(0.01, 1.0),
    dt=st.floats(1e-3, 10.0),
    seed=st.integers(0, 2**31 - 1),
)
def test_holt_twin_matches_gh_filter_property(alpha: float, lam: float, dt: float, seed: int) -> None:
    y = np.random.default_rng(seed).normal(size=50).cumsum()
    level, trend = y[1], y[1] - y[0]
    gh = GHFilter(x=y[1], dx=(y[1] - y[0]) / dt, dt=dt, g=alpha, h=alpha * lam)
    for v in y[2:]:
        level, trend = holt_update(level, trend, v, alpha, lam)
        x, dx = gh.update(v)
        assert level == pytest.approx(x, rel=1e-9, abs=1e-9)
        assert trend == pytest.approx(dx * dt, rel=1e-9, abs=1e-9)


def test_holt_tracks_a_ramp_without_lag() -> None:
    """Holt is a type-2 tracker: on a noiseless ramp the (B4) start is already exact."""
    des = HoltDes(0.5, 0.5, k=2)
    for n in range(50):
        des.update(np.array([3.0 + 0.2 * n, -1.0 - 0.05 * n]))
    assert_allclose(des.level, [3.0 + 0.2 * 49, -1.0 - 0.05 * 49], atol=1e-12)
    assert_allclose(des.forecast(10), [3.0 + 0.2 * 59, -1.0 - 0.05 * 59], atol=1e-12)


def test_holt_missing_sample_coasts_on_the_trend() -> None:
    des = HoltDes(0.5, 0.5, k=2)
    for n in range(5):
        des.update(np.array([float(n), 10.0]))
    level, trend = des.level.copy(), des.trend.copy()
    des.update(np.array([np.nan, 10.0]))
    assert des.level[0] == pytest.approx(level[0] + trend[0])
    assert des.trend[0] == trend[0]
    assert des.level[1] == 10.0
    assert list(des.samples_seen) == [2, 2]  # counted up to the (B4) start only


def test_holt_rejects_factors_outside_unit_interval() -> None:
    with pytest.raises(ValueError):
        HoltDes(0.0, 0.5, k=1)
    with pytest.raises(ValueError):
        HoltDes(0.5, 1.5, k=1)


# ----------------------------------------------------------------------------- leader model

T_E = 0.01


def _run_model(
    model: LeaderModelEstimator, v_leader: np.ndarray, link: bool, seconds: float, p0: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Fly a constant-velocity leader past ``model``; return (V_L_hat, final leader position)."""
    k = model.k
    p = p0.copy()
    v_hat = np.zeros((k, 2))
    for _ in range(round(seconds / T_E)):
        v_hat = model.step(np.tile(p, (k, 1)), v_leader, np.full(k, link))
        p = p + v_leader * T_E
    return v_hat, p


def test_leader_model_with_link_uses_the_message_and_nulls_the_error() -> None:
    model = LeaderModelEstimator((0.2, 0.2), (5.0, 5.0), 0.0, T_E, k=3)
    v_leader = np.array([0.4, 0.4])
    v_hat, _ = _run_model(model, v_leader, True, 20.0, np.array([-82.0, -82.0]))
    assert_allclose(v_hat, np.tile(v_leader, (3, 1)), atol=0)
    assert np.abs(model.model_error_ned_m).max() < 1e-9
    assert_allclose(model.vel_body_m_s, np.tile(v_leader, (3, 1)), atol=1e-9)


@pytest.mark.parametrize("yaw_deg", [0.0, 90.0, -30.0])
def test_leader_model_without_link_recovers_the_velocity(yaw_deg: float) -> None:
    """Eq. (19): with the link lost and V_L constant, e_m -> K^-1 V_L and R V_m -> V_L."""
    gains = np.array([5.0, 2.5])
    model = LeaderModelEstimator((0.2, 0.4), gains, math.radians(yaw_deg), T_E, k=2)
    v_leader = np.array([0.3, -0.2])
    _, p = _run_model(model, v_leader, True, 5.0, np.zeros(2))
    v_hat, _ = _run_model(model, v_leader, False, 30.0, p)
    assert_allclose(v_hat, np.tile(v_leader, (2, 1)), atol=1e-9)
    assert_allclose(model.model_error_ned_m, np.tile(v_leader / gains, (2, 1)), atol=1e-9)


def test_leader_model_float_and_complex_apis_agree() -> None:
    a = LeaderModelEstimator((0.2, 0.3), (5.0, 4.0), 0.7, T_E, k=2)
    b = LeaderModelEstimator((0.2, 0.3), (5.0, 4.0), 0.7, T_E, k=2)
    rng = np.random.default_rng(3)
    for n in range(300):
        p = rng.normal(size=(2, 2))
        v = rng.normal(size=2)
        link = np.array([n < 100, n % 3 == 0])
        va = a.step(p, v, link)
        vb = b.update(p[:, 0] + 1j * p[:, 1], complex(v[0], v[1]), link)
        assert_allclose(va, np.column_stack([vb.real, vb.imag]), atol=1e-12)
    assert_allclose(a.pos_ned_m, b.pos_ned_m, atol=1e-12)


def test_leader_model_survives_a_missing_fix() -> None:
    """A NaN leader fix (camera or own position missing) must not poison the model state."""
    model = LeaderModelEstimator((0.2, 0.2), (5.0, 5.0), 0.0, T_E, k=2)
    v = np.array([0.3, 0.3])
    p = np.array([[np.nan, np.nan], [0.0, 0.0]])
    model.step(p, v, np.array([False, False]))  # row 0 starts without a fix
    v_hat, _ = _run_model(model, v, True, 2.0, np.zeros(2))
    v_hat, _ = _run_model(model, v, False, 30.0, np.array([0.6, 0.6]))
    assert np.isfinite(model.pos_ned_m).all()
    assert_allclose(v_hat, np.tile(v, (2, 1)), atol=1e-6)


def test_leader_model_without_fix_or_message_flies_the_last_input_turning() -> None:
    """Blind (no camera fix, no message): the model is told nothing, so it flies the last
    reported velocity, turned at the turn rate learnt from the messages (changes only: a
    message repeated until the link is declared lost teaches nothing) from when it was
    new, instead of decaying to 0."""
    model = LeaderModelEstimator((0.2, 0.2), (5.0, 5.0), 0.0, T_E, k=1)
    omega, speed = 0.1, 2.0  # rad/s, m/s: a 20 m circle
    p = np.zeros(2)
    t = 0.0
    for k in range(1000):  # 10 s; a new message every 5th sample (20 Hz), then 1 s repeated
        t_msg = min(k // 5 * 5, 900) * T_E
        v_rx = speed * np.array([math.cos(omega * t_msg), math.sin(omega * t_msg)])
        v_true = speed * np.array([math.cos(omega * t), math.sin(omega * t)])
        model.step(p[None, :], v_rx, np.array([True]))
        p, t = p + v_true * T_E, t + T_E
    assert model.turn_rate_rad_s == pytest.approx(omega, rel=0.02)
    for _ in range(1000):  # 10 s blind
        v_hat = model.step(np.full((1, 2), np.nan), np.zeros(2), np.array([False]))
    course = math.atan2(v_hat[0, 1], v_hat[0, 0])
    assert np.hypot(*v_hat[0]) == pytest.approx(speed, rel=1e-3)
    # turned on through the repeated last second, and 10 s blind it is within 0.03 rad of
    # where the circling leader really heads (2.0 rad)
    assert course == pytest.approx(omega * 20.0, abs=0.03)


def test_the_turn_rate_is_learnt_over_seconds_not_from_one_noisy_message_to_the_next() -> None:
    """A 1 m/s leader on a 90 m circle (1/90 rad/s) reporting its velocity at 20 Hz with
    1 cm/s of noise (ArduCopter SITL's): message to message that is 0.2 rad/s of noise; the
    slope of its course over 4 s of messages is within 0.003 rad/s all along (1 mrad/s rms)."""
    model = LeaderModelEstimator((0.2, 0.2), (5.0, 5.0), 0.0, T_E, k=1)
    rng = np.random.default_rng(5)
    omega, rates, v = 1.0 / 90.0, [], 1.0 + 0j
    for k in range(3000):  # 30 s at 100 Hz, a new report every 5th sample
        if k % 5 == 0:
            v = complex(np.exp(1j * omega * k * T_E)) + complex(*rng.normal(0.0, 0.01, 2))
        model.step(np.zeros((1, 2)), np.array([v.real, v.imag]), np.array([True]))
        rates.append(model.turn_rate_rad_s)
    rates_after_4_s = np.array(rates[400:])
    assert np.abs(rates_after_4_s - omega).max() < 0.003
    assert np.sqrt(np.mean((rates_after_4_s - omega) ** 2)) < 0.0012


def test_a_blind_leader_model_holds_the_report_not_the_cameras_pull() -> None:
    """The model's input U_m = V_rx + K e_m carries the camera's pull on the model (K = 5
    1/s): a 0.16 m jump of the fix at the last sample is 0.8 m/s in U_m. Going blind,
    the model flies the leader's report (3 m/s North), not that pull."""
    model = LeaderModelEstimator((0.2, 0.2), (5.0, 5.0), 0.0, T_E, k=1)
    v_rx = np.array([3.0, 0.0])
    p = np.zeros(2)
    for _ in range(500):
        model.step(p[None, :], v_rx, np.array([True]))
        p = p + v_rx * T_E
    model.step((p + np.array([0.0, 0.16]))[None, :], v_rx, np.array([True]))  # a jittered fix, then blind
    assert abs(model.last_input_body[0] - (3.0 + 0.8j)) < 0.01
    for _ in range(300):
        v_hat = model.step(np.full((1, 2), np.nan), np.zeros(2), np.array([False]))
    assert_allclose(v_hat[0], [3.0, 0.0], atol=1e-6)


def test_leader_model_rejects_non_positive_parameters() -> None:
    with pytest.raises(ValueError):
        LeaderModelEstimator((0.0, 0.2), (5.0, 5.0), 0.0, T_E, k=1)


# ----------------------------------------------------------------------------- Kalman


def test_kalman_predicts_a_constant_velocity_target_through_a_gap() -> None:
    est = KalmanLeaderEstimator(T_E, accel_sigma_m_s2=0.05, position_sigma_m=0.05, k=2)
    v = np.array([[0.4, 0.4], [-0.3, 0.1]])
    p0 = np.array([[-82.0, -82.0], [10.0, 5.0]])
    rng = np.random.default_rng(11)
    n_seen, n_gap = 3000, 1000
    for n in range(n_seen):
        est.step(p0 + v * n * T_E + rng.normal(0.0, 0.05, (2, 2)))
    assert_allclose(est.vel_ned_m_s, v, atol=0.02)
    var_before = est.kf.P[0, 0]
    for _ in range(n_gap):
        v_hat = est.step(np.full((2, 2), np.nan))
    truth = p0 + v * (n_seen + n_gap - 1) * T_E
    assert_allclose(v_hat, v, atol=0.02)
    assert_allclose(est.pos_ned_m, truth, atol=0.25)  # 10 s of coasting on the velocity error
    # the position variance grew through the gap (predict only): the next fix will count more
    assert est.kf.P[0, 0] > 10 * var_before


def test_batched_kalman_equals_one_filterpy_filter_per_signal() -> None:
    """The shared-covariance (2, k) state is k textbook filterpy filters run side by side."""
    rng = np.random.default_rng(5)
    est = KalmanLeaderEstimator(T_E, 0.1, 0.05, k=2)
    refs = []
    z = rng.normal(size=(600, 4)).cumsum(axis=0) * 0.01
    for c in range(4):
        kf: KalmanFilter = constant_velocity_filter(T_E, 0.1, 0.05)
        kf.x = np.array([[z[0, c]], [0.0]])
        kf.P = np.diag([0.05**2, 1e2])
        refs.append(kf)
    est.step(z[0].reshape(2, 2))
    for row in z[1:]:
        est.step(row.reshape(2, 2))
        for c, kf in enumerate(refs):
            kf.predict()
            kf.update(np.array([[row[c]]]))
    assert_allclose(est.pos_ned_m.ravel(), [kf.x[0, 0] for kf in refs], atol=1e-12)
    assert_allclose(est.vel_ned_m_s.ravel(), [kf.x[1, 0] for kf in refs], atol=1e-12)


def test_kalman_missing_follower_coasts_on_its_prediction() -> None:
    est = KalmanLeaderEstimator(T_E, 0.05, 0.05, k=2)
    for n in range(500):
        est.step(np.array([[0.3 * n * T_E, 0.0], [1.0, 0.2 * n * T_E]]))
    before = est.kf.x.copy()
    est.step(np.array([[np.nan, np.nan], [1.0, 0.2 * 500 * T_E]]))
    predicted = est.kf.F @ before
    assert_allclose(est.kf.x[:, 0:2], predicted[:, 0:2], atol=1e-12)
