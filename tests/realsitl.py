"""Flying real autopilot SITL from a test: missions with overrides, flights, leftovers."""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from helpers import MISSIONS

from gcs_formation.laws.base import Recording
from gcs_formation.mission.loader import load_mission
from gcs_formation.mission.schema import Mission
from gcs_formation.orchestrator.fly import FlyOptions, fly_mission
from gcs_formation.orchestrator.runner import FlightResult


@dataclass(frozen=True)
class Flown:
    """One flight of ``fly`` on real SITL, as the test saw it."""

    mission: Mission
    result: FlightResult
    metrics: dict[str, Any]
    rec: Recording
    events: list[dict[str, Any]]
    out: Path

    def error_m(self, t0_s: float, t1_s: float = np.inf) -> np.ndarray:
        """Formation error of the followers from the recorded positions, mission time in
        [t0_s, t1_s]: (samples, followers) [m]."""
        rec = self.rec
        keep = (rec.t_s >= t0_s) & (rec.t_s <= t1_s)
        return rec.formation_error_m[keep][:, rec.follower_rows]


def mission_file(tmp_path: Path, name: str, **sections: dict[str, Any]) -> Path:
    """``missions/NAME.yaml`` with ``sections`` merged in (one level deep), written to tmp."""
    doc = yaml.safe_load((MISSIONS / f"{name}.yaml").read_text())
    for key, value in sections.items():
        doc[key] = {**doc.get(key, {}), **value}
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def fly_real(path: Path, simulator: str, binary: Path, out: Path, speedup: float) -> Flown:
    """Fly the mission at ``path`` on ``simulator`` in this process (as ``fly --simulator``)."""
    mission = load_mission(path)
    opts = FlyOptions(out_dir=out, speedup=speedup, plots=False, simulator=simulator, sitl_binary=binary,
                      alert=lambda _line: None)
    result, metrics = fly_mission(mission, path, opts)
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    assert result.controller is not None, result.error
    return Flown(mission, result, metrics, result.controller.recording(), events, out)


def processes_left(started: dict[str, Any]) -> list[int]:
    """Pids of a ``simulator_started`` event that still run (zombies do not count)."""
    left = []
    for pid in started.get("pids", {}).values():
        try:
            status = Path(f"/proc/{pid}/status").read_text()
        except OSError:
            continue
        if not re.search(r"^State:\s+Z", status, re.M):
            left.append(int(pid))
    return left


def first(events: list[dict[str, Any]], name: str) -> dict[str, Any]:
    return next(e for e in events if e["event"] == name)


def copter_backstepping_3(tmp_path: Path) -> Path:
    """Z-T1 at copter scale, with a floor. As written it is beyond a quadcopter: its virtual
    leader flies 12 m/s and its transients command ~130 m/s (the paper's plant is an
    unbounded point mass), where the SITL quads top out at about 11 m/s (30 deg of lean);
    unbounded, it flew two real ArduCopters into the ground at 15 m/s. Here every speed is
    halved (leader 6 m/s, initial 5-7 m/s; the geometry and gains as written), the
    setpoints are bounded to 10 m/s (3 m/s vertically, 5 m/s^2), and a geofence floor is
    5 m above the ground (the mission frame is 30 m up)."""
    doc = yaml.safe_load((MISSIONS / "backstepping_3.yaml").read_text())
    for v in doc["vehicles"]:
        v["initial"]["speed_m_s"] *= 0.5
        v["limits"] = {"max_speed_m_s": 10.0, "vel_min_ned_m_s": [None, None, -3.0],
                       "vel_max_ned_m_s": [None, None, 3.0], "max_accel_m_s2": 5.0}
    doc["leader"]["virtual"]["speed_m_s"] *= 0.5
    doc["safety"] = {"geofence": {"radius_m": 2000.0, "min_alt_m": -25.0, "max_alt_m": 70.0}}
    doc["name"] = "backstepping_3_copter"
    path = tmp_path / "backstepping_3_copter.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path
