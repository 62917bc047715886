"""ZHANG (Zhang, Lu, Xu, Feng, JSEE 2018): every acceptance band of laws.md 3.6.

Each mission is flown once (module-scoped fixtures). A number outside a band is a finding
to report, never a band to widen.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from gcs_formation.mission.loader import load_mission, parse_mission
from gcs_formation.simulate import SimulationResult, simulate

MISSIONS = Path(__file__).resolve().parents[2] / "missions"
RATE_EXPECTED_1_S = 0.536  # alpha * lambda_min(L + B) = 2 * 0.268 for the default graph


def run(name: str) -> SimulationResult:
    return simulate(load_mission(MISSIONS / name))


@pytest.fixture(scope="module")
def zt1() -> dict[str, Any]:
    return run("backstepping_3.yaml").metrics["law_metrics"]


@pytest.fixture(scope="module")
def zt1_1ms() -> dict[str, Any]:
    """Z-T1 with the law and the model at 1 ms (the spec prototype's Euler step)."""
    path = MISSIONS / "backstepping_3.yaml"
    data = yaml.safe_load(path.read_text())
    data["timing"]["law_period_s"] = data["timing"]["integration_step_s"] = 0.001
    return simulate(parse_mission(data, str(path))).metrics["law_metrics"]


@pytest.fixture(scope="module")
def zt2() -> dict[str, Any]:
    return run("backstepping_3_noff.yaml").metrics["law_metrics"]


@pytest.fixture(scope="module")
def zt3() -> dict[str, Any]:
    return run("backstepping_3_pin_all.yaml").metrics["law_metrics"]


@pytest.fixture(params=["10ms", "1ms"])
def z_t1(request: pytest.FixtureRequest, zt1: dict[str, Any], zt1_1ms: dict[str, Any]) -> dict[str, Any]:
    return zt1 if request.param == "10ms" else zt1_1ms


def test_zt1_graph_rate(z_t1: dict[str, Any]) -> None:
    assert z_t1["lambda_min"] == pytest.approx(0.268, abs=5e-4)
    assert z_t1["expected_rate_1_s"] == pytest.approx(RATE_EXPECTED_1_S, abs=5e-4)


def test_zt1_a_converged_by_3s(z_t1: dict[str, Any]) -> None:
    """(a) max_i ||delta_i(3 s)|| <= 0.10 max_i ||delta_i(0)|| (ref. 6.6%)."""
    assert z_t1["max_error_ratio_3s"] <= 0.10, z_t1["max_error_ratio_3s"]


def test_zt1_b_residuals(z_t1: dict[str, Any]) -> None:
    """(b) max ||delta|| <= 0.2 m at 10 s (ref. 0.10) and <= 0.01 m at 20 s."""
    assert z_t1["max_error_10s_m"] <= 0.2, z_t1["max_error_10s_m"]
    assert z_t1["max_error_20s_m"] <= 0.01, z_t1["max_error_20s_m"]


def test_zt1_c_log_slope(z_t1: dict[str, Any]) -> None:
    """(c) log-slope of max ||delta|| on [5, 15] s within +-10% of alpha lambda_min."""
    rate = z_t1["expected_rate_1_s"]
    slope = z_t1["log_slope_5_15_1_s"]
    assert abs(slope - rate) <= 0.10 * rate, (slope, rate)


def test_zt1_d_consistency_at_10s(z_t1: dict[str, Any]) -> None:
    """(d) at 10 s, |v_i - v_r| <= 0.05 m/s, |chi_i - chi_r|, |gamma_i - gamma_r| <= 0.01 rad."""
    assert max(z_t1["speed_error_10s"]) <= 0.05, z_t1["speed_error_10s"]
    assert max(z_t1["course_error_10s"]) <= 0.01, z_t1["course_error_10s"]
    assert max(z_t1["flight_path_error_10s"]) <= 0.01, z_t1["flight_path_error_10s"]


def test_zt2_steady_lag(zt2: dict[str, Any]) -> None:
    """Z-T2: without dp_r/dt the lag settles at 12 alpha^-1 (L+B)^-1 1 = (18, 24, 24) m +-5%."""
    lag = np.array(zt2["steady_lag_m"])
    np.testing.assert_allclose(lag, [18.0, 24.0, 24.0], rtol=0.05)
    np.testing.assert_allclose(zt2["expected_steady_lag_m"], [18.0, 24.0, 24.0], rtol=1e-3)
    assert zt2["time_to_10pct_s"] is None  # bounded, not convergent


def test_zt3_all_pinned_informational(zt3: dict[str, Any], record_property: Any) -> None:
    """Z-T3 (informational, not a pass/fail band): with B = I the 2% level is reached in
    about 3 s (ref. 3.0 s). Recorded; only convergence itself is asserted."""
    record_property("zt3_time_to_2pct_s", zt3["time_to_2pct_s"])
    record_property("zt3_min_speed_cmd_m_s", zt3["min_speed_cmd_m_s"])
    assert zt3["lambda_min"] == pytest.approx(1.0)
    assert zt3["time_to_2pct_s"] is not None
    assert zt3["max_error_10s_m"] <= 0.01
