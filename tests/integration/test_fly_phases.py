"""Missions in phases flown by ``fly`` against the stub (in memory, and by the command over
UDP): the same phases as offline, announced as events, separated on true states."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
from flyproc import fly_command, read_events
from helpers import MISSIONS
from memflight import fly_in_memory


def test_phases_6_flies_its_three_shapes_with_events_and_true_separation(tmp_path: Path) -> None:
    f = fly_in_memory(MISSIONS / "phases_6.yaml", tmp_path, record_truth=True)
    assert f.result.ok, f.result.error
    names = [
        (e["event"], e.get("name"))
        for e in f.events
        if e["event"] in ("phase_started", "transition_started", "transition_done", "phase_timeout")
    ]
    assert names == [
        ("phase_started", "column"),
        ("transition_started", "v"),
        ("transition_done", None),
        ("phase_started", "v"),
        ("transition_started", "line abreast"),
        ("transition_done", None),
        ("phase_started", "line abreast"),
    ]
    started = [e for e in f.events if e["event"] == "transition_started"]
    assert started[0]["t_s"] == 60.0 and started[0]["fallback"] is None
    phases = f.result.controller.metrics()["phases"]
    assert [p["kind"] for p in phases] == ["phase", "transition", "phase", "transition", "phase"]
    assert truth_windows_min_separation(f, phases) >= 2.0
    for p in phases[0::2]:
        assert p["formation_time_s"] is not None and p["final_formation_error_m"] <= 0.1
    for p in phases[1::2]:  # 0.036-0.039 m with the slots' acceleration fed forward
        assert p["max_error_from_planned_slot_m"] <= 0.1 and p["hand_over"] == "formed"
    assert all(r.final_landed for r in f.result.reports.values())


def test_v_then_column_changes_law_in_flight_with_events_and_true_separation(tmp_path: Path) -> None:
    f = fly_in_memory(MISSIONS / "v_then_column.yaml", tmp_path, record_truth=True)
    assert f.result.ok, f.result.error
    started = [e for e in f.events if e["event"] == "transition_started"]
    assert [(e["name"], e["ended_by"]) for e in started] == [("column", "formed"), ("v again", "after")]
    phases = f.result.controller.metrics()["phases"]
    assert [p.get("law") for p in phases[0::2]] == ["pigeon_apf", "des_follower", "pigeon_apf"]
    assert truth_windows_min_separation(f, phases) >= 5.0
    for p in phases[0::2]:
        assert p["formation_time_s"] is not None and p["final_formation_error_m"] <= 0.5
    for p in phases[1::2]:  # 0.155 and 0.046 m (a fresh DES flies out of the V)
        assert p["max_error_from_planned_slot_m"] <= 0.25 and p["hand_over"] == "formed"
    assert all(r.final_landed for r in f.result.reports.values())


def truth_windows_min_separation(f, phases: list[dict]) -> float:
    """Smallest true 3-D distance of any pair during the transitions [m]."""
    assert f.truth is not None
    t = f.truth.mission_t_s
    d, _ = f.truth.pair_distances_m()
    worst = np.inf
    for p in phases[1::2]:
        sel = (t >= p["t_start_s"]) & (t <= p["t_end_s"])
        assert sel.sum() > 100
        worst = min(worst, float(d[sel].min()))
    return worst


@pytest.mark.slow
def test_grid_circle_16_flies_about_its_virtual_leader_in_memory(tmp_path: Path) -> None:
    f = fly_in_memory(MISSIONS / "grid_circle_16.yaml", tmp_path, record_truth=True)
    assert f.result.ok, f.result.error
    phases = f.result.controller.metrics()["phases"]
    assert [p["name"] for p in phases] == [
        "grid",
        "transition to ring",
        "ring",
        "transition to grid again",
        "grid again",
    ]
    assert truth_windows_min_separation(f, phases) >= 2.0
    for p in phases[0::2]:
        assert p["formation_time_s"] is not None


@pytest.mark.slow
def test_phases_6_flown_by_the_command_over_udp_on_the_embedded_stub(tmp_path: Path) -> None:
    """``gcs-formation fly`` as a user runs it: real UDP, the stub in its own process."""
    out = tmp_path / "out"
    proc = subprocess.run(
        fly_command("fly", str(MISSIONS / "phases_6.yaml"), "--out", str(out), "--quiet", "--no-plots"),
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    events = read_events(out / "events.jsonl")
    starts = [e for e in events if e["event"] == "transition_started"]
    assert [e["name"] for e in starts] == ["v", "line abreast"] and starts[0]["t_s"] == 60.0
    metrics = json.loads((out / "metrics.json").read_text())
    phases = metrics["phases"]
    assert [p["kind"] for p in phases] == ["phase", "transition", "phase", "transition", "phase"]
    assert min(p["min_separation_m"] for p in phases) >= 2.0
    for p in phases[1::2]:
        # 0.067-0.074 m flown at 4x (0.33-0.34 m before the slots' acceleration was fed forward)
        assert p["max_error_from_planned_slot_m"] <= 0.2 and p["hand_over"] == "formed"
    assert all(p["formation_time_s"] is not None for p in phases[0::2])
