"""The fleet estimate's prediction of a vehicle whose reports stopped: a vehicle we only
observe (an external leader) flies on at its last speed and turn rate, never frozen."""

from __future__ import annotations

import math

import numpy as np
import pytest

import gcs_formation.orchestrator.fleet as fleet_module
from gcs_formation.orchestrator.fleet import FleetEstimate

SPEED_M_S, OMEGA_RAD_S, RADIUS_M = 2.0, 0.1, 20.0  # a 20 m circle, counter-clockwise in N-E


def _circle(t_s: float) -> tuple[np.ndarray, np.ndarray]:
    a = OMEGA_RAD_S * t_s
    pos = RADIUS_M * np.array([math.sin(a), 1.0 - math.cos(a), 0.0])
    vel = SPEED_M_S * np.array([math.cos(a), math.sin(a), 0.0])
    return pos, vel


def _fly(monkeypatch: pytest.MonkeyPatch, observed: bool) -> tuple[np.ndarray, np.ndarray]:
    """Reports at 20 Hz for 5 s, then none for 10 s; looks at 100 Hz. Returns the estimate
    and the truth after the silence, NED [m]."""
    report: dict[str, object] = {}
    monkeypatch.setattr(fleet_module, "mission_states", lambda sessions: report["now"])
    est = FleetEstimate(np.full((1, 3), 0.2), 1.0, 0.0, np.array([observed]))
    for k in range(1501):
        t = k * 0.01
        t_report = min(k // 5 * 5, 500) * 0.01
        pos, vel = _circle(t_report)
        report["now"] = (pos[None, :].copy(), vel[None, :].copy(), np.array([t_report]))
        obs = est.update(t, [None])
    return obs.pos_ned_m[0], _circle(15.0)[0]


def test_an_observed_vehicle_is_predicted_round_its_turn(monkeypatch: pytest.MonkeyPatch) -> None:
    predicted, truth = _fly(monkeypatch, observed=True)
    # 10 s silent on a 20 m circle at 2 m/s (a full radian): 0.07 m off
    assert np.linalg.norm(predicted - truth) <= 0.3


def test_any_other_silent_vehicle_stays_where_the_link_timeout_left_it(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    predicted, truth = _fly(monkeypatch, observed=False)
    last_pos, last_vel = _circle(5.0)
    # extrapolated with its last velocity for the link timeout; that velocity is put on its
    # positions' terms (VelocityScale), whose trapezoid of a turning velocity is 2e-6 off
    np.testing.assert_allclose(predicted, last_pos + last_vel * 1.0, atol=1e-5)
    assert np.linalg.norm(predicted - truth) >= 10.0


def test_headings_are_turned_on_at_their_learned_rate_to_the_look(monkeypatch: pytest.MonkeyPatch) -> None:
    """formation.frame: heading. GLOBAL_POSITION_INT at 5 Hz with hdg in whole cdeg, turning
    at 0.3 rad/s across North (through 2 pi); looks at 100 Hz see the heading of their own
    time (0.2 s between reports would otherwise lag it by up to 0.06 rad). An observed row's
    heading turns on at its rate through a loss; another's for the link timeout only."""
    omega = 0.3
    report: dict[str, object] = {}
    monkeypatch.setattr(fleet_module, "mission_states", lambda sessions: report["states"])
    monkeypatch.setattr(fleet_module, "mission_headings", lambda sessions: report["headings"])
    est = FleetEstimate(np.full((2, 3), 0.2), 1.0, 0.0, np.array([True, False]), headings=True)
    worst = 0.0
    for k in range(1501):  # 15 s; reports every 0.2 s until 10 s
        t = k * 0.01
        t_report = min(k // 20 * 20, 1000) * 0.01
        cdeg = round(math.degrees((5.5 + omega * t_report) % (2 * math.pi)) * 100)
        report["states"] = (np.zeros((2, 3)), np.zeros((2, 3)), np.full(2, t_report))
        report["headings"] = (np.full(2, math.radians(cdeg / 100)), np.full(2, t_report))
        obs = est.update(t, [None, None])
        assert obs.yaw_rad is not None and obs.yaw_rate_rad_s is not None
        if 3.0 <= t <= 10.0:
            off = math.remainder(float(obs.yaw_rad[0]) - (5.5 + omega * t), 2 * math.pi)
            worst = max(worst, abs(off))
    assert worst <= 2e-3
    assert obs.yaw_rate_rad_s == pytest.approx([omega, omega], rel=0.01)
    truth = 5.5 + omega * 15.0
    assert math.remainder(float(obs.yaw_rad[0]) - truth, 2 * math.pi) == pytest.approx(0.0, abs=0.02)
    # the other row: turned on for the link timeout (1 s) past its last report, then held
    held = 5.5 + omega * 11.0
    assert math.remainder(float(obs.yaw_rad[1]) - held, 2 * math.pi) == pytest.approx(0.0, abs=0.02)


def test_without_headings_asked_for_the_observation_has_none(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(
        fleet_module, "mission_states", lambda s: (np.zeros((1, 3)), np.zeros((1, 3)), np.zeros(1))
    )
    obs = FleetEstimate(np.full((1, 3), 0.2), 1.0, 0.0).update(0.0, [None])
    assert obs.yaw_rad is None and obs.yaw_rate_rad_s is None
