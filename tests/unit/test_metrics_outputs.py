"""Metrics and output writers on synthetic recordings."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
from helpers import MISSIONS

from gcs_formation.evaluation import log_slope_1_s
from gcs_formation.laws import build_law
from gcs_formation.laws.base import Recording
from gcs_formation.logs import EventLog
from gcs_formation.metrics import core_metrics, formation_time_s, min_pairwise_separation_m
from gcs_formation.mission.loader import load_mission
from gcs_formation.orchestrator.fly import _LiveTimeseries
from gcs_formation.outputs import (
    TIMESERIES_COLUMNS,
    TimeseriesAppender,
    write_metrics_json,
    write_timeseries_csv,
)
from gcs_formation.plots import write_plots
from gcs_formation.recording import RecordingBuilder


def _recording(k: int = 101, n: int = 3) -> Recording:
    t = np.linspace(0.0, 10.0, k)
    pos = np.zeros((k, n, 3))
    pos[:, :, 1] = t[:, None]  # everyone flies East at 1 m/s
    pos[:, :, 0] = np.arange(n)[None, :] * 5.0  # 5 m apart in North
    vel = np.zeros((k, n, 3))
    vel[:, :, 1] = 1.0
    err = np.zeros((k, n))
    err[:, 1:] = np.exp(-t)[:, None] * np.array([1.0, 2.0])
    return Recording(
        vehicle_ids=tuple(range(1, n + 1)),
        follower_rows=np.arange(1, n),
        t_s=t,
        pos_ned_m=pos,
        vel_ned_m_s=vel,
        vel_sp_ned_m_s=vel.copy(),
        leader_pos_ned_m=pos[:, 0],
        leader_vel_ned_m_s=vel[:, 0],
        formation_error_m=err,
        diagnostics={},
    )


def test_formation_time_is_first_time_error_stays_inside() -> None:
    t = np.arange(6.0)
    err = np.array([[3.0], [0.5], [2.0], [0.5], [0.4], [0.3]])
    assert formation_time_s(t, err, 1.0) == 3.0
    assert formation_time_s(t, err, 5.0) == 0.0
    err[-1] = 2.0
    assert formation_time_s(t, err, 1.0) is None


def test_core_metrics_values() -> None:
    rec = _recording()
    m = core_metrics(rec, tolerance_m=0.1)
    # worst follower error 2 exp(-t) <= 0.1 from t = ln 20 = 2.996 s; samples every 0.1 s
    assert m["formation_time_s"] == pytest.approx(3.0)
    assert m["final_formation_error_m"] == pytest.approx(2 * math.exp(-10.0))
    assert m["max_formation_error_after_formed_m"] <= 0.1
    assert m["min_separation_m"] == pytest.approx(5.0)
    assert m["max_speed_m_s"] == pytest.approx(1.0)


def test_log_slope_recovers_rate() -> None:
    t = np.linspace(0, 20, 2001)
    assert log_slope_1_s(t, 3.0 * np.exp(-0.536 * t), 5, 15) == pytest.approx(0.536, rel=1e-9)


def test_min_separation_sees_a_crossing() -> None:
    pos = np.zeros((3, 2, 3))
    pos[:, 1, 0] = [4.0, 0.3, 4.0]
    assert min_pairwise_separation_m(pos) == pytest.approx(0.3)


def test_timeseries_csv_columns_rows_and_decimation(tmp_path: Path) -> None:
    rec = _recording()
    f = tmp_path / "timeseries.csv"
    assert write_timeseries_csv(rec, f) == 101 * 3
    with f.open() as fh:
        rows = list(csv.reader(fh))
    assert tuple(rows[0]) == TIMESERIES_COLUMNS
    assert rows[0] == [
        "t_s",
        "vehicle_id",
        "north_m",
        "east_m",
        "down_m",
        "vn_m_s",
        "ve_m_s",
        "vd_m_s",
        "sp_vn_m_s",
        "sp_ve_m_s",
        "sp_vd_m_s",
        "formation_error_m",
    ]
    assert len(rows) == 1 + 303
    last = rows[-1]
    assert float(last[0]) == pytest.approx(10.0) and last[1] == "3"
    assert float(last[3]) == pytest.approx(10.0)
    assert write_timeseries_csv(rec, f, period_s=1.0) == 11 * 3


def _random_recording(k: int, n: int = 4, seed: int = 0) -> Recording:
    rng = np.random.default_rng(seed)
    return Recording(
        vehicle_ids=tuple(range(1, n + 1)),
        follower_rows=np.arange(1, n),
        t_s=np.arange(k) * 0.01,
        pos_ned_m=rng.normal(size=(k, n, 3)) * 100.0,
        vel_ned_m_s=rng.normal(size=(k, n, 3)),
        vel_sp_ned_m_s=rng.normal(size=(k, n, 3)),
        leader_pos_ned_m=rng.normal(size=(k, 3)),
        leader_vel_ned_m_s=rng.normal(size=(k, 3)),
        formation_error_m=np.abs(rng.normal(size=(k, n))),
        diagnostics={},
    )


@pytest.mark.parametrize("period_s", [None, 0.1, 0.35])
def test_appended_timeseries_is_a_prefix_of_the_final_file(tmp_path: Path, period_s: float | None) -> None:
    # fly writes timeseries.csv as the recording grows (in uneven chunks, as flushes fall);
    # at every point the file must be a prefix of the final write, byte for byte, ending on
    # a whole line, and lack only the final write's last sample at the end.
    k = 1234
    rec = _random_recording(k)
    final = tmp_path / "final.csv"
    write_timeseries_csv(rec, final, period_s)
    want = final.read_text()
    live = tmp_path / "live.csv"
    app = TimeseriesAppender(live, rec.vehicle_ids, period_s)
    assert app.due(1, rec.t_s[:1]) == range(0) or period_s is None
    rng = np.random.default_rng(1)
    n = 0
    while n < k:
        n = min(k, n + int(rng.integers(1, 80)))
        due = app.due(n, rec.t_s[:2])
        idx = list(due)
        app.append(
            due,
            rec.t_s[idx],
            rec.pos_ned_m[idx],
            rec.vel_ned_m_s[idx],
            rec.vel_sp_ned_m_s[idx],
            rec.formation_error_m[idx],
        )
        app.flush()
        got = live.read_text()
        assert want.startswith(got) and got.endswith("\n")
    app.close()
    got_lines, want_lines = live.read_text().splitlines(), want.splitlines()
    missing = want_lines[len(got_lines) :]
    assert len(missing) in (0, 4)  # the final write adds the last sample when it is off the step
    assert app.rows == len(got_lines) - 1


def test_live_timeseries_matches_the_final_write_with_a_real_law(tmp_path: Path) -> None:
    # The live writer computes formation errors on each batch of samples; they must equal
    # the ones computed on the whole recording (the laws' errors are per sample), so the
    # live file is the final file's prefix, driven here as fly drives it: by the event
    # log's flush.
    mission = load_mission(MISSIONS / "diamond.yaml")
    law = build_law(mission)
    ids = mission.vehicle_ids
    builder = RecordingBuilder(ids, np.arange(1, len(ids)))
    controller = type("Controller", (), {"recorder": builder, "formation_error_m": law.formation_error_m})()
    live = _LiveTimeseries(tmp_path / "timeseries.csv", mission.outputs.timeseries_period_s)
    events = EventLog(tmp_path / "events.jsonl", flush_period_s=3600)
    events.flush_hooks.append(lambda: live.update(controller))  # type: ignore[arg-type]
    rng = np.random.default_rng(2)
    for k in range(2000):
        t = k * mission.timing.law_period_s
        lead = np.array([90.0 * np.cos(t / 90.0) - 95.0, 90.0 * np.sin(t / 90.0), -10.0])
        pos = lead + rng.normal(size=(len(ids), 3)) * 10.0
        builder.append(
            t,
            pos,
            rng.normal(size=pos.shape),
            rng.normal(size=pos.shape),
            lead,
            np.array([-np.sin(t / 90.0), np.cos(t / 90.0), 0.0]),
            {},
        )
        if k % 97 == 0:
            events.flush()  # what a failsafe (or the periodic flush) does
    events.flush()
    live.close()
    events.close()
    got = (tmp_path / "timeseries.csv").read_text()
    final = tmp_path / "final.csv"
    write_timeseries_csv(builder.build(law), final, mission.outputs.timeseries_period_s)
    want = final.read_text()
    assert want.startswith(got)
    assert len(want.splitlines()) - len(got.splitlines()) == len(ids)  # the last sample, off the step
    errors = np.loadtxt(tmp_path / "timeseries.csv", delimiter=",", skiprows=1)[:, 11]
    assert errors.max() > 1.0  # real errors, not zeros


def test_metrics_json_is_strict_json(tmp_path: Path) -> None:
    f = tmp_path / "metrics.json"
    write_metrics_json({"a": float("nan"), "b": np.float64(2.5), "c": [np.int64(3)], "d": None}, f)
    assert json.loads(f.read_text()) == {"a": None, "b": 2.5, "c": [3], "d": None}


def test_plots_are_written(tmp_path: Path) -> None:
    paths = write_plots(_recording(), tmp_path, "synthetic", 0.1, [0.0, 5.0, 10.0])
    for p in paths:
        assert p.stat().st_size > 10_000  # a real PNG, not an empty canvas
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
