"""Whole flights of FlightRunner against the stub over in-memory links (deterministic)."""

from __future__ import annotations

from pathlib import Path

import yaml
from helpers import MISSIONS
from memflight import fly_in_memory


def _window_max(rec, t0: float) -> float:
    return float(rec.formation_error_m[rec.t_s >= t0][:, rec.follower_rows].max())


def test_diamond_flown_in_memory_meets_b_t2(tmp_path: Path) -> None:
    f = fly_in_memory(MISSIONS / "diamond.yaml", tmp_path)
    assert f.result.ok, f.result.error
    rec = f.result.controller.recording()
    assert _window_max(rec, 40.0 * 1.2) <= 2 * 0.02  # B-T2, widened 2x
    assert sorted(e["vehicle"] for e in f.events if e["event"] == "discovered") == [1, 2, 3, 4]
    assert all(r.final_landed for r in f.result.reports.values())
    # staggered RTL altitudes (failsafe.rtl_altitude_base_m 15 m + 3 m per vehicle), in cm
    assert [v.params["RTL_ALT"] for v in f.fleet.vehicles] == [1500.0, 1800.0, 2100.0, 2400.0]


def test_more_than_254_vehicles_are_keyed_by_link_and_system_id(tmp_path: Path) -> None:
    # Mission ids above 254, every vehicle answering as system id 1 on its own link (as
    # SITL instances or radios would): nothing may be keyed by the system id alone.
    doc = yaml.safe_load((MISSIONS / "diamond.yaml").read_text())
    for k, v in enumerate(doc["vehicles"]):
        v["id"], v["system_id"] = 300 + k, 1
    doc["leader"]["vehicle_id"] = 300
    doc["timing"]["duration_s"] = 60.0
    doc["outputs"]["snapshot_times_s"] = [0.0, 60.0]
    path = tmp_path / "wide.yaml"
    path.write_text(yaml.safe_dump(doc))
    f = fly_in_memory(path, tmp_path)
    assert f.result.ok, f.result.error
    assert sorted(f.runner.sessions) == [300, 301, 302, 303]
    assert {s.system_id for s in f.runner.sessions.values()} == {1}
    assert len({id(s) for s in f.runner.sessions.values()}) == 4
    rec = f.result.controller.recording()
    assert rec.vehicle_ids == (300, 301, 302, 303)
    assert _window_max(rec, 48.0) <= 2 * 0.02
    sent = f.result.counters["setpoints_sent"]
    assert min(sent.values()) > 0.9 * max(sent.values())  # each vehicle got its own stream


def _entry_crossing(tmp_path: Path, separation_m: float | None):
    # Vehicles 3 and 4 take off from each other's side: their flights to the entry points
    # cross at the same time (an X at 10 m height, 30 m legs at the entry speed).
    doc = yaml.safe_load((MISSIONS / "diamond.yaml").read_text())
    doc["timing"]["duration_s"] = 10.0
    doc["outputs"]["snapshot_times_s"] = [0.0, 10.0]
    doc["safety"] = {"min_separation_m": separation_m}
    path = tmp_path / f"cross_{separation_m}.yaml"
    path.write_text(yaml.safe_dump(doc))
    f = fly_in_memory(
        path, tmp_path, stub_args=("--offset", "3:-80,-16", "--offset", "4:-110,-14"), record_truth=True
    )
    distances, _ = f.truth.pair_distances_m()
    airborne = f.truth.pos_ned_m[:, :, 2].max(axis=1) < -1.0  # every vehicle off the ground
    return f, float(distances[airborne].min())


def test_separation_also_holds_on_the_way_to_the_entry_points(tmp_path: Path) -> None:
    _, closest_off = _entry_crossing(tmp_path, None)
    assert closest_off < 2.0  # the crossing is real
    f, closest = _entry_crossing(tmp_path, 2.0)
    assert f.result.ok, f.result.error
    assert closest >= 2.0 - 0.05  # the stub flies the shield's first-order model per axis
