"""The DENG paper cases of laws.md §1.7 through the offline engine: D-T1 (a)-(f), D-T2 and
D-T3 asserted against their bands; D-T4 (total variation) reported, not asserted.

Each mission runs once per module. The bands are the spec's; a result outside one is a
finding to report, never a threshold to move.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from gcs_formation.laws.base import Recording
from gcs_formation.mission.loader import load_mission
from gcs_formation.models import VelocityLimits, limits_from_config
from gcs_formation.simulate import SimulationResult, simulate

MISSIONS = Path(__file__).resolve().parents[2] / "missions"
D_M = 7.5  # d of the paper missions
THETA = math.radians(150.0)
STAGE1_END_S = 50.0


def _run(name: str) -> SimulationResult:
    return simulate(load_mission(MISSIONS / f"{name}.yaml"))


@pytest.fixture(scope="module")
def enhanced() -> SimulationResult:
    return _run("pigeon_v5")


@pytest.fixture(scope="module")
def original() -> SimulationResult:
    return _run("pigeon_v5_original")


@pytest.fixture(scope="module")
def sway() -> SimulationResult:
    return _run("pigeon_v5_sway")


# ----------------------------------------------------------------------------- helpers
# Independent of the law's code: slots straight from (D6) in NED, rows = hierarchy order.


def _e_slot(rec: Recording) -> np.ndarray:
    """max_i>=2 ||(X^i - X*,i)_xy|| per sample (K,), recomputed in NED."""
    course = np.arctan2(rec.leader_vel_ned_m_s[:, 1], rec.leader_vel_ned_m_s[:, 0])
    h = np.stack([np.cos(course), np.sin(course)], -1)  # heading (N, E)
    q = np.stack([-np.sin(course), np.cos(course)], -1)  # its right-hand side (N, E)
    worst = np.zeros(rec.t_s.size)
    for row in range(1, rec.pos_ned_m.shape[1]):
        kappa, sigma = (row + 1) // 2, (-1.0 if (row + 1) % 2 == 0 else 1.0)
        slot = rec.leader_pos_ned_m[:, :2] + kappa * D_M * (math.cos(THETA) * h + sigma * math.sin(THETA) * q)
        worst = np.maximum(worst, np.linalg.norm(rec.pos_ned_m[:, row, :2] - slot, axis=-1))
    return worst


def _asymmetry(rec: Recording) -> np.ndarray:
    """a(t) = ||y2 - y1| - |y3 - y1|| with y = North."""
    north = rec.pos_ned_m[..., 0]
    return np.abs(np.abs(north[:, 1] - north[:, 0]) - np.abs(north[:, 2] - north[:, 0]))


def _t_form(rec: Recording, e_slot: np.ndarray) -> float | None:
    """First time after which e_slot <= 0.1 d holds up to 50 s (laws.md §1.7 (a))."""
    window = rec.t_s <= STAGE1_END_S + 1e-9
    bad = np.flatnonzero(window & (e_slot > 0.1 * D_M))
    last = int(np.flatnonzero(window)[-1])
    if bad.size == 0:
        return float(rec.t_s[0])
    return None if bad[-1] >= last else float(rec.t_s[bad[-1] + 1])


def _at(rec: Recording, t_s: float) -> int:
    k = int(np.argmin(np.abs(rec.t_s - t_s)))
    assert abs(rec.t_s[k] - t_s) < 1e-9
    return k


def _total_variation(rec: Recording) -> np.ndarray:
    sel = rec.t_s <= STAGE1_END_S + 1e-9
    steps = np.diff(rec.vel_ned_m_s[sel][:, rec.follower_rows], axis=0)
    return np.linalg.norm(steps, axis=-1).sum(axis=0)


# ----------------------------------------------------------------------------- D-T1


def test_dt1_mission_setup(enhanced: SimulationResult) -> None:
    m = enhanced.mission
    assert m.timing.formation_tolerance_m == pytest.approx(0.1 * D_M)
    assert m.formation.variant == "enhanced"
    rec = enhanced.recording
    assert rec.t_s[-1] == pytest.approx(300.0) and rec.t_s[1] - rec.t_s[0] == pytest.approx(0.5)
    # The law's formation error is the (D6) slot error recomputed here.
    np.testing.assert_allclose(rec.formation_error_m[:, 1:].max(axis=1), _e_slot(rec), atol=1e-9)


def test_dt1_a_formation_time(enhanced: SimulationResult) -> None:
    rec = enhanced.recording
    t_form = _t_form(rec, _e_slot(rec))
    print(f"\nD-T1 t_form = {t_form} s (paper ~38 s, ref 41.9 s)")
    assert t_form is not None
    assert 30.0 <= t_form <= 50.0
    assert enhanced.metrics["law_metrics"]["t_form_s"] == pytest.approx(t_form)


def test_dt1_b_c_slot_error_after_forming(enhanced: SimulationResult) -> None:
    rec = enhanced.recording
    e_slot = _e_slot(rec)
    t_form = _t_form(rec, e_slot)
    assert t_form is not None
    after = e_slot[rec.t_s >= t_form]
    stage2 = e_slot[(rec.t_s >= 50.0) & (rec.t_s <= 150.0)]
    print(
        f"\nD-T1 max e_slot after t_form = {after.max():.4f} m, in stage 2 = "
        f"{stage2.max():.4f} m (ref 0.30), e_slot(300) = {e_slot[-1]:.3e} m"
    )
    assert after.max() <= 0.1 * D_M  # (b)
    assert e_slot[_at(rec, 300.0)] <= 0.01 * D_M  # (c)
    lm = enhanced.metrics["law_metrics"]
    assert lm["max_e_slot_after_form_m"] == pytest.approx(after.max())
    assert lm["final_e_slot_m"] == pytest.approx(e_slot[-1], abs=1e-12)


def test_dt1_d_mirror_symmetry(enhanced: SimulationResult) -> None:
    rec = enhanced.recording
    a = _asymmetry(rec)
    t_form = _t_form(rec, _e_slot(rec))
    assert t_form is not None
    print(f"\nD-T1 max a(t >= t_form) = {a[rec.t_s >= t_form].max():.3e} m")
    assert a[rec.t_s >= t_form].max() <= 0.01  # (d)
    assert enhanced.metrics["law_metrics"]["max_asymmetry_after_form_m"] <= 0.01


def test_dt1_e_altitude_error(enhanced: SimulationResult) -> None:
    rec = enhanced.recording
    e_z = np.abs(rec.pos_ned_m[:, 1:, 2] - rec.pos_ned_m[:, :1, 2]).max(axis=1)
    print(f"\nD-T1 max e_z = {e_z.max():.4f} m (ref 0.5), e_z(300) = {e_z[-1]:.4f} m")
    assert e_z.max() <= 1.0  # (e)
    assert enhanced.metrics["law_metrics"]["max_e_z_m"] == pytest.approx(e_z.max())
    # The heave manoeuvre really happened: the leader climbed/descended at |w| = w_max.
    assert np.abs(rec.leader_vel_ned_m_s[:, 2]).max() == pytest.approx(0.4)


def test_dt1_f_limits_never_violated(enhanced: SimulationResult) -> None:
    rec = enhanced.recording
    lim = VelocityLimits.stack([limits_from_config(v.limits) for v in enhanced.mission.vehicles])
    for series in (rec.vel_ned_m_s, rec.vel_sp_ned_m_s):
        for k in range(series.shape[0]):
            assert not lim.violation(series[k]).any(), f"Pi violated at t = {rec.t_s[k]} s"
    assert enhanced.metrics["law_metrics"]["pi_violated"] is False


# ----------------------------------------------------------------------------- D-T2


def test_dt2_original_loses_symmetry(original: SimulationResult, enhanced: SimulationResult) -> None:
    k = _at(original.recording, 50.0)
    a_orig = float(_asymmetry(original.recording)[k])
    a_enh = float(_asymmetry(enhanced.recording)[k])
    print(f"\nD-T2 a(50 s): original = {a_orig:.3f} m (ref 4.7-5.1), enhanced = {a_enh:.3e} m")
    assert original.mission.formation.variant == "original"
    assert a_orig >= 1.0
    assert a_orig >= 10.0 * a_enh
    assert original.metrics["law_metrics"]["asymmetry_at_window_end_m"] == pytest.approx(a_orig)


# ----------------------------------------------------------------------------- D-T3


def test_dt3_sway_manoeuvre(sway: SimulationResult) -> None:
    rec = sway.recording
    e_slot = _e_slot(rec)
    stage2 = (rec.t_s >= 50.0) & (rec.t_s <= 150.0)
    print(
        f"\nD-T3 max e_slot 50-150 s = {e_slot[stage2].max():.3f} m (ref 2.6), "
        f"e_slot(300) = {e_slot[_at(rec, 300.0)]:.3f} m"
    )
    assert e_slot[stage2].max() <= 0.5 * D_M
    assert e_slot[_at(rec, 300.0)] <= 0.1 * D_M
    # The manoeuvre rotated the course, so the slots moved with it.
    course = np.degrees(np.arctan2(rec.leader_vel_ned_m_s[:, 1], rec.leader_vel_ned_m_s[:, 0]))
    assert np.ptp(course[stage2]) > 5.0


# ----------------------------------------------------------------------------- D-T4


def test_dt4_total_variation_reported(
    enhanced: SimulationResult,
    original: SimulationResult,
    record_property: Callable[[str, object], None],
) -> None:
    tv_enh, tv_orig = _total_variation(enhanced.recording), _total_variation(original.recording)
    print(
        f"\nD-T4 TV over [0, 50] s per follower (UAV2..5), m/s:\n"
        f"  enhanced {np.round(tv_enh, 3).tolist()} total {tv_enh.sum():.3f}\n"
        f"  original {np.round(tv_orig, 3).tolist()} total {tv_orig.sum():.3f}"
    )
    record_property("dt4_tv_enhanced_m_s", tv_enh.round(4).tolist())
    record_property("dt4_tv_original_m_s", tv_orig.round(4).tolist())
    # Informational only (laws.md §1.7): just check the metric the law reports is this one.
    np.testing.assert_allclose(enhanced.metrics["law_metrics"]["tv_vel_m_s"], tv_enh)
    np.testing.assert_allclose(original.metrics["law_metrics"]["tv_vel_m_s"], tv_orig)
