"""``gcs-formation plan``: the mission checked without flying, its paths for a map."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import yaml
from click.testing import CliRunner
from helpers import MISSIONS

from gcs_formation.cli import cli
from gcs_formation.geodesy import GeoPoint, geodetic_to_ned
from gcs_formation.simulators.embedded import DEFAULT_ORIGIN


def _plan(path: Path, out: Path):
    return CliRunner().invoke(cli, ["plan", str(path), "--out", str(out), "--no-plots"])


def test_plan_writes_the_phases_on_a_map_and_exits_0(tmp_path: Path) -> None:
    res = _plan(MISSIONS / "phases_6.yaml", tmp_path)
    assert res.exit_code == 0, res.output
    assert "plan ok" in res.output and "transition to v: planned 18.3 s (CAPT)" in res.output
    paths = json.loads((tmp_path / "plan.geojson").read_text())
    features = paths["features"]
    assert len(features) == 6 * 5  # every vehicle in every phase and transition
    assert {f["properties"]["stretch"] for f in features} == {
        "column",
        "transition to v",
        "v",
        "transition to line abreast",
        "line abreast",
    }
    # back to the mission frame: the leader's column path starts at its initial position,
    # 10 m above the origin's ground (no origin given: ArduPilot SITL's default home)
    lon, lat, alt = next(f for f in features if f["properties"]["vehicle"] == 1)["geometry"]["coordinates"][0]
    ned = geodetic_to_ned(GeoPoint(lat, lon, alt), DEFAULT_ORIGIN)
    np.testing.assert_allclose(ned, [0.0, 0.0, -10.0], atol=0.01)
    kml = ET.parse(tmp_path / "plan.kml").getroot()
    ns = {"k": "http://www.opengis.net/kml/2.2"}
    marks = kml.findall(".//k:Placemark", ns)
    assert len(marks) == 30 and marks[0].find("k:name", ns).text == "vehicle 1: column"
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert [p["kind"] for p in metrics["phases"]] == ["phase", "transition", "phase", "transition", "phase"]


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (
            lambda d: d.update(safety={"geofence": {"radius_m": 150.0, "min_alt_m": 0.0, "max_alt_m": 50.0}}),
            # lag carries it over (under the default 2 m shield: without it, vehicle 6 at 152.2 s)
            "safety.geofence: vehicle 5 outside the fence at t = 152.7 s",
        ),
        (
            lambda d: d["phases"][1]["end"].update(formed_for_s=10.0, timeout_s=1.0),
            "phases[1].end: v: not formed for 10 s before timeout_s (1 s)",
        ),
        (
            lambda d: d["phases"][0].update(end={"leader_reaches_ne_m": [50.0, 90.0], "timeout_s": 70.0}),
            "phases[0].end: column: the leader never came within 2 m of (50, 90) m before timeout_s (70 s)",
        ),
    ],
)
def test_plan_names_each_violation_and_exits_2(tmp_path: Path, edit, message: str) -> None:
    doc = yaml.safe_load((MISSIONS / "phases_6.yaml").read_text())
    edit(doc)
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(doc))
    res = _plan(path, tmp_path / "out")
    assert res.exit_code == 2, res.output
    assert "the plan breaks the mission's limits" in res.output and message in res.output
    assert (tmp_path / "out" / "plan.geojson").exists()  # written anyway: look at it on a map


def test_plan_refuses_an_unseparable_transition_with_its_key_path(tmp_path: Path) -> None:
    doc = yaml.safe_load((MISSIONS / "phases_6.yaml").read_text())
    doc["safety"] = {"min_separation_m": 9.0}
    path = tmp_path / "tight.yaml"
    path.write_text(yaml.safe_dump(doc))
    res = _plan(path, tmp_path / "out")
    assert res.exit_code == 2
    assert "tight.yaml: phases[1]: the transition into it: starts 0 and 1 are 8.000 m apart" in res.output


def test_a_phase_ends_when_the_leader_reaches_its_waypoint(tmp_path: Path) -> None:
    doc = yaml.safe_load((MISSIONS / "phases_6.yaml").read_text())
    # the leader flies East at 1.5 m/s from the origin: 2 m short of 90 m East at 58.67 s
    doc["phases"][0]["end"] = {"leader_reaches_ne_m": [0.0, 90.0], "timeout_s": 70.0}
    path = tmp_path / "waypoint.yaml"
    path.write_text(yaml.safe_dump(doc))
    res = _plan(path, tmp_path / "out")
    assert res.exit_code == 0, res.output
    phases = json.loads((tmp_path / "out" / "metrics.json").read_text())["phases"]
    assert [p.get("ended_by") for p in phases] == ["leader_reached", None, "formed", None, "mission_end"]
    assert phases[1]["t_start_s"] == pytest.approx(58.67, abs=1e-6)  # the first law sample within 2 m
