"""An observed (external) leader's prediction: how much it manoeuvres beyond a constant turn,
the uncertainty that gives a prediction, and the ladder's use of it. In memory."""

from __future__ import annotations

import math

import numpy as np
import pytest

import gcs_formation.orchestrator.fleet as fleet_module
from gcs_formation.mission.schema import FailsafeConfig, FailsafeLadder
from gcs_formation.orchestrator.fleet import FleetEstimate
from gcs_formation.orchestrator.ladder import Ladder, Rung
from gcs_formation.orchestrator.prediction import PredictionCheck, prediction_uncertainty_m


def _learn(accel_m_s2: float, seconds: float = 30.0) -> PredictionCheck:
    """Reports at 20 Hz of a leader on a 30 m circle at 1 m/s whose speed grows at
    ``accel_m_s2`` along its track; the turn rate the prediction uses is the circle's."""
    check = PredictionCheck(np.array([True, False]))
    omega = 1.0 / 30.0
    for k in range(int(seconds * 20)):
        t = k * 0.05
        v = (1.0 + accel_m_s2 * t) * np.exp(1j * omega * t)
        vel = np.array([[v.real, v.imag, 0.0], [1.0, 0.0, 0.0]])
        check.learn(np.array([t, t]), vel, np.array([omega, 0.0]))
    return check


def test_a_steady_turn_is_no_manoeuvre_and_an_unexplained_acceleration_is() -> None:
    assert _learn(0.0).manoeuvre_m_s2[0] == pytest.approx(0.0, abs=1e-9)
    assert _learn(0.2).manoeuvre_m_s2[0] == pytest.approx(0.2, rel=0.01)
    assert math.isnan(_learn(0.2).manoeuvre_m_s2[1])  # a row we command: not this model


def test_the_uncertainty_grows_with_the_square_of_the_silence() -> None:
    unc = prediction_uncertainty_m(np.array([0.2, 0.2, np.nan]), np.array([1.0, 10.0, 10.0]))
    np.testing.assert_allclose(unc[:2], [0.1, 10.0])
    assert math.isnan(unc[2])


@pytest.mark.parametrize(
    ("uncertainty_m", "rung"), [(1.5, Rung.HOLD), (0.5, Rung.PREDICT), (math.nan, Rung.PREDICT)]
)
def test_the_ladder_stops_trusting_a_prediction_grown_too_uncertain(uncertainty_m: float, rung: Rung) -> None:
    """failsafe.ladder.max_prediction_uncertainty_m 1 m: 4 s silent, well before hold_after_s
    (15 s), the leader leaves the formation once its prediction is more uncertain than that."""
    ladder = FailsafeLadder(hold_after_s=15.0, final_after_s=30.0, max_prediction_uncertainty_m=1.0)
    lad = Ladder(FailsafeConfig(ladder=ladder), [1, 2], link_timeout_s=1.0)
    (update,) = lad.assess(np.array([4.0, 0.0]), np.array([uncertainty_m, math.nan]))
    assert (update.vehicle_id, update.rung, update.lost) == (1, rung, rung == Rung.HOLD)
    assert update.uncertainty_m == pytest.approx(uncertainty_m, nan_ok=True)
    # by time alone, without the key
    lad = Ladder(FailsafeConfig(ladder=FailsafeLadder(hold_after_s=15.0, final_after_s=30.0)), [1, 2], 1.0)
    assert lad.assess(np.array([4.0, 0.0]), np.array([uncertainty_m, math.nan]))[0].rung == Rung.PREDICT


def test_a_return_is_checked_against_the_prediction_for_the_same_instant(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A leader on a 20 m circle at 2 m/s, reports at 20 Hz for 30 s, then none for 10 s, then
    again: the fresh report against what we predicted for that instant (a constant turn at
    the learnt rate), and the uncertainty then: small for a leader that turned steadily (the
    turn rate's own settling in the first seconds, 1.2 m of uncertainty after 5 s of
    history, has decayed)."""
    omega, radius = 0.1, 20.0
    report: dict[str, object] = {}
    monkeypatch.setattr(fleet_module, "mission_states", lambda sessions: report["now"])
    est = FleetEstimate(np.full((1, 3), 0.2), 1.0, 0.0, np.array([True]))
    for k in range(4101):  # looks at 100 Hz for 41 s
        t = k * 0.01
        t_report = k // 5 * 5 * 0.01
        if 30.0 < t_report < 40.0:
            t_report = 30.0
        a = omega * t_report
        pos = radius * np.array([math.sin(a), 1.0 - math.cos(a), 0.0])
        vel = omega * radius * np.array([math.cos(a), math.sin(a), 0.0])
        report["now"] = (pos[None, :].copy(), vel[None, :].copy(), np.array([t_report]))
        est.update(t, [None])
    (ret,) = est.prediction.returns
    assert ret.row == 0 and ret.at_s == pytest.approx(40.0) and ret.silent_s == pytest.approx(10.0)
    assert ret.miss_m <= 0.01  # 4e-5 m: a constant turn, predicted as one
    assert 0.0 <= ret.uncertainty_m <= 0.1  # 0.073 m
