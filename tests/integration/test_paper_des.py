"""The BAST paper cases of laws.md §2.7 through the offline engine: B-T1, B-T2 and B-T3 (a)-(f)
with both ablations and the noise case asserted against their bands, plus the DES-vs-Kalman
comparison (recorded; only boundedness is asserted).

Each scenario runs once per module. The eight runs (about 90 s of CPU) are started together
on a small process pool so they use both cores; each test waits only for the runs it reads.
The bands are the spec's; a result outside one is a finding to report, never a threshold to
move. Errors are recomputed here from the recorded true positions and the paper's setpoint
tables, independently of the law's code.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from gcs_formation.frames import rot2
from gcs_formation.mission.loader import load_mission
from gcs_formation.mission.schema import Mission
from gcs_formation.simulate import SimulationResult, simulate

MISSIONS = Path(__file__).resolve().parents[2] / "missions"

pytestmark = pytest.mark.slow  # minutes of flights: CI runs them, the working tier does not
LINE_SP = np.array([[10.0, 0.0], [10.0, -10.0], [10.0, 10.0]])  # §2.6, yaw 0
DIAMOND_SP = np.array([[20.0, 0.0], [10.0, -10.0], [10.0, 10.0]])  # §2.6, yaw 90 deg
K_GAIN = 5.0  # K = 1/tau [1/s]

# name -> (mission file, formation overrides, timing overrides)
SCENARIOS: dict[str, tuple[str, dict[str, Any], dict[str, Any]]] = {
    "line": ("des_triangle_line", {}, {}),
    "circle": ("diamond", {}, {"duration_s": 400.0}),
    "commloss": ("des_commloss", {}, {}),
    "off": ("des_commloss", {"estimator": "off"}, {"duration_s": 600.0}),
    "hold_last": ("des_commloss", {"estimator": "hold_last"}, {}),
    "noise": ("des_commloss_noise", {}, {"duration_s": 600.0}),
    "kalman": ("des_commloss", {"estimator": "kalman"}, {}),
    "kalman_noise": ("des_commloss_noise", {"estimator": "kalman"}, {}),
}


def scenario_mission(name: str) -> Mission:
    """The mission of scenario ``name``: a file of missions/ with model_copy overrides."""
    file, formation, timing = SCENARIOS[name]
    m = load_mission(MISSIONS / f"{file}.yaml")
    update: dict[str, Any] = {}
    if formation:
        update["formation"] = m.formation.model_copy(update=formation)
    if timing:
        update["timing"] = m.timing.model_copy(update=timing)
    return m.model_copy(update=update) if update else m


@dataclass(frozen=True)
class Run:
    """What the tests read of one run; followers only (rows 1..3), follower 1 first."""

    t: np.ndarray  # (K,) [s]
    e_body: np.ndarray  # (K, 3, 2) true e = rho - p_SP, body [m], recomputed here
    e_norm: np.ndarray  # (K, 3) |e| [m]
    model_error: np.ndarray  # (K, 3, 2) e_m, NED [m]
    metrics: dict[str, Any]

    def window(self, t0: float, t1: float) -> np.ndarray:
        return (self.t >= t0) & (self.t < t1)


def _compact(res: SimulationResult, setpoints: np.ndarray) -> Run:
    rec = res.recording
    yaw = np.radians([v.initial.yaw_deg for v in res.mission.vehicles])
    rel = rec.leader_pos_ned_m[:, None, :2] - rec.pos_ned_m[:, 1:, :2]
    rho = np.stack([rel[:, i] @ rot2(yaw[i + 1]) for i in range(3)], axis=1)  # R^T rel
    e_body = rho - setpoints
    e_norm = np.linalg.norm(e_body, axis=-1)
    # the law's own formation error must be the same quantity
    np.testing.assert_allclose(rec.formation_error_m[:, 1:], e_norm, atol=1e-9)
    return Run(rec.t_s, e_body, e_norm, rec.diagnostics["model_error_ned_m"][:, 1:].copy(), res.metrics)


@pytest.fixture(scope="module")
def pending() -> Iterator[dict[str, Future[SimulationResult]]]:
    # spawn: the children import gcs_formation afresh (no fork of a threaded pytest).
    workers = max(1, min(2, os.cpu_count() or 1))
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = {name: pool.submit(simulate, scenario_mission(name)) for name in SCENARIOS}
        yield futures
        for f in futures.values():
            f.cancel()


def _take(pending: dict[str, Future[SimulationResult]], name: str) -> Run:
    sp = DIAMOND_SP if name == "circle" else LINE_SP
    return _compact(pending.pop(name).result(), sp)  # pop: drop the full recording


@pytest.fixture(scope="module")
def line(pending: dict[str, Future[SimulationResult]]) -> Run:
    return _take(pending, "line")


@pytest.fixture(scope="module")
def circle(pending: dict[str, Future[SimulationResult]]) -> Run:
    return _take(pending, "circle")


@pytest.fixture(scope="module")
def commloss(pending: dict[str, Future[SimulationResult]]) -> Run:
    return _take(pending, "commloss")


@pytest.fixture(scope="module")
def off(pending: dict[str, Future[SimulationResult]]) -> Run:
    return _take(pending, "off")


@pytest.fixture(scope="module")
def hold_last(pending: dict[str, Future[SimulationResult]]) -> Run:
    return _take(pending, "hold_last")


@pytest.fixture(scope="module")
def noise(pending: dict[str, Future[SimulationResult]]) -> Run:
    return _take(pending, "noise")


@pytest.fixture(scope="module")
def kalman(pending: dict[str, Future[SimulationResult]]) -> Run:
    return _take(pending, "kalman")


@pytest.fixture(scope="module")
def kalman_noise(pending: dict[str, Future[SimulationResult]]) -> Run:
    return _take(pending, "kalman_noise")


def _settle_s(run: Run, t0: float, t1: float, tol: float) -> float:
    """Time after t0 from which |e| (all followers) stays <= tol until t1 [s]."""
    w = run.window(t0, t1)
    t, worst = run.t[w], run.e_norm[w].max(axis=1)
    bad = np.flatnonzero(worst > tol)
    if bad.size == 0:
        return 0.0
    if bad[-1] == t.size - 1:
        return float("inf")
    return float(t[bad[-1] + 1] - t0)


# ----------------------------------------------------------------------------- B-T1, B-T2


def test_bt1_line_triangle(line: Run) -> None:
    assert line.e_norm[line.t >= 30.0].max() <= 0.05
    assert line.e_norm[line.t >= 60.0].max() <= 0.01


def test_bt2_diamond_on_the_circle(circle: Run) -> None:
    after = circle.e_norm[circle.t >= 40.0]
    assert after.max() <= 0.05
    assert after.max() <= 0.02  # the residual of the 0.2 s lag under centripetal acceleration


def test_diamond_mission_is_the_quick_start() -> None:
    m = load_mission(MISSIONS / "diamond.yaml")
    assert m.timing.duration_s == 120.0 and m.formation.law == "des_follower"


# ----------------------------------------------------------------------------- B-T3


@pytest.mark.parametrize("window", [(150.0, 200.0), (350.0, 400.0)])
def test_bt3a_steady_errors_with_link(commloss: Run, window: tuple[float, float]) -> None:
    assert np.abs(commloss.e_body[commloss.window(*window)]).max() <= 0.01


@pytest.mark.parametrize(
    ("t0", "t1", "band"),
    [
        (200.0, 400.0, 0.05),  # leader speeds up, link up (ref. 0.017)
        (400.0, 600.0, 0.2),  # link lost (ref. 0.080)
        (600.0, 800.1, 0.1),  # leader slows down without link (ref. 0.040)
    ],
)
def test_bt3b_transient_peaks(commloss: Run, t0: float, t1: float, band: float) -> None:
    assert commloss.e_norm[commloss.window(t0, t1)].max() <= band


@pytest.mark.parametrize(("t0", "t1"), [(400.0, 600.0), (600.0, 800.1)])
def test_bt3c_reconverges_and_does_not_drift_without_link(commloss: Run, t0: float, t1: float) -> None:
    assert _settle_s(commloss, t0, t1, 0.01) <= 20.0  # ref. 10.7 s and 7.1 s


def test_bt3d_model_error(commloss: Run) -> None:
    before = commloss.window(0.0, 400.0)
    assert np.linalg.norm(commloss.model_error[before], axis=-1).max() <= 0.02
    for (t0, t1), v_lx in (((550.0, 600.0), 0.4), ((750.0, 800.0), 0.3)):
        mean_x = commloss.model_error[commloss.window(t0, t1), 0, 0].mean()  # follower 1, x = N
        assert mean_x == pytest.approx(v_lx / K_GAIN, rel=0.10)
    lm = commloss.metrics["law_metrics"]  # the law's own metrics say the same
    assert lm["model_error_max_before_first_loss_m"] <= 0.02
    assert lm["loss_segment_start_s"] == pytest.approx([400.0, 600.0], abs=0.05)
    assert lm["model_error_tail_mean_north_m"] == pytest.approx([0.08, 0.06], rel=0.10)


def test_bt3e_ablation_no_estimator(off: Run, commloss: Run) -> None:
    w = off.window(550.0, 600.0)
    e_x = off.e_body[w, 0, 0]
    assert e_x.min() >= 2.0 and e_x.max() <= 2.1  # V_Lx D_xm / (V_xm (1 - A_y |sigma_y|))
    # the same steady window with the estimator
    assert commloss.e_norm[commloss.window(550.0, 600.0)].max() * 20.0 <= off.e_norm[w].min()


def test_bt3e_ablation_hold_last_velocity(hold_last: Run, commloss: Run) -> None:
    w = hold_last.window(750.0, 800.0)
    e_x = hold_last.e_body[w, 0, 0]
    # "about 0.5 m": the 0.1 m/s velocity error over the x gain 0.2 (1 - A_y |sigma_y|) 1/s
    assert e_x.mean() == pytest.approx(-0.5, rel=0.10)
    assert commloss.e_norm[commloss.window(750.0, 800.0)].max() * 20.0 <= hold_last.e_norm[w].min()


@pytest.mark.parametrize("window", [(100.0, 400.0), (450.0, 600.0)])
def test_bt3f_noise(noise: Run, window: tuple[float, float]) -> None:
    e_x = noise.e_body[noise.window(*window), 0, 0]
    assert np.sqrt(np.mean(e_x**2)) <= 0.02  # ref. 0.002 / 0.007


# ----------------------------------------------------------------------------- DES vs Kalman


def test_kalman_estimator_keeps_the_formation_through_the_loss(kalman: Run, kalman_noise: Run) -> None:
    for run in (kalman, kalman_noise):
        assert run.e_norm[run.window(400.0, 800.1)].max() <= 0.2
    # noise-free it reconverges without link, as the leader model does
    assert _settle_s(kalman, 600.0, 800.1, 0.01) <= 40.0


def test_des_vs_kalman_numbers(
    commloss: Run,
    noise: Run,
    kalman: Run,
    kalman_noise: Run,
    record_property: Any,
) -> None:
    """Record the comparison (visible with -s and in the JUnit XML); no band here."""

    def v_hat_rms(run: Run) -> float:
        return float(run.metrics["law_metrics"]["leader_vel_est_rms_error_link_lost_m_s"])

    def rms_ex(run: Run, t0: float, t1: float) -> float:
        return float(np.sqrt(np.mean(run.e_body[run.window(t0, t1), 0, 0] ** 2)))

    rows: dict[str, dict[str, float]] = {}
    for name, run in (("leader_model", commloss), ("kalman", kalman)):
        rows[name] = {
            "peak_400_m": float(run.e_norm[run.window(400.0, 600.0)].max()),
            "peak_600_m": float(run.e_norm[run.window(600.0, 800.1)].max()),
            "settle_600_s": _settle_s(run, 600.0, 800.1, 0.01),
            "v_hat_rms_error_lost_m_s": v_hat_rms(run),
        }
    for name, run in (("leader_model_noise", noise), ("kalman_noise", kalman_noise)):
        rows[name] = {
            "rms_ex_100_400_m": rms_ex(run, 100.0, 400.0),
            "rms_ex_450_600_m": rms_ex(run, 450.0, 600.0),
            "v_hat_rms_error_lost_m_s": v_hat_rms(run),
        }
    for name, values in rows.items():
        record_property(name, values)
        print(name, values)
    assert all(np.isfinite(v) for values in rows.values() for v in values.values())
