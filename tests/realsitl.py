"""Flying real autopilot SITL from a test: missions with overrides, flights, leftovers."""

from __future__ import annotations

import contextlib
import json
import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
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
    """Fly the mission at ``path`` on ``simulator`` in this process (as ``fly --simulator``).

    The stall margin is raised to 0.6 wall seconds at ``speedup``: four SITL instances at 5x
    and our loop share 2 cores here, and a 0.25 wall s hiccup (the default's 1.25 s at 5x)
    aborted B-T3 in one real-tier run of three; that is this machine, not the loop."""
    mission = load_mission(path)
    margin_s = max(mission.failsafe.stall_margin_s, 0.6 * speedup)
    mission = mission.model_copy(
        update={"failsafe": mission.failsafe.model_copy(update={"stall_margin_s": margin_s})}
    )
    opts = FlyOptions(
        out_dir=out,
        speedup=speedup,
        plots=False,
        simulator=simulator,
        sitl_binary=binary,
        alert=lambda _line: None,
    )
    result, metrics = fly_mission(mission, path, opts)
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    assert result.controller is not None, result.error
    return Flown(mission, result, metrics, result.controller.recording(), events, out)


#: more law samples skipped than this and a flight measured this host, not the loop
STARVED_LAW_SAMPLES = 50
#: a vehicle's clock that lost more than this against ours [s, its time] stood still
#: meanwhile while the mission ran on (BootClock.lost_s): its simulator was starved
STARVED_LOST_S = 0.2


def starved(metrics: dict[str, Any]) -> str | None:
    """Why the host starved this flight (fly or a simulator), or None."""
    counters = metrics.get("counters", {})  # none: fly wrote no metrics
    skipped = counters.get("skipped_law_samples") or 0
    if skipped > STARVED_LAW_SAMPLES:
        return f"this host starved fly: {skipped} law samples skipped"
    lost = (counters.get("vehicle_clock") or {}).get("time_lost_s", {})
    worst = max(lost, key=lost.get, default=None)
    if worst is not None and lost[worst] > STARVED_LOST_S:
        return (
            f"this host starved the simulator: vehicle {worst}'s clock lost {lost[worst]:.2f} s against ours"
        )
    return None


@contextlib.contextmanager
def unless_starved(metrics: dict[str, Any], where: Path) -> Iterator[None]:
    """Control-quality checks of a real-SITL flight: a failed one fails the test, unless the
    host starved the flight, when it skips saying both.

    SITL instances and our loop share the cores; on a slow host ``fly`` skips law samples
    it had no CPU for (B-T3 at 5x on a slowed host: 5,455 and 14,680 of 80,000), or a SITL
    instance stands still for a while (CI's Z-T1: every vehicle lost 1.0-1.5 s, 15 m behind
    the virtual leader at 10 m/s), and the errors then measure the host. A flight the host
    did not starve is held to every band; the flight's other checks run before this."""
    try:
        yield
    except AssertionError as exc:
        why = starved(metrics)
        if why is None:
            raise
        first_line = str(exc).splitlines()[0] if str(exc) else "assert"
        pytest.skip(f"{why} (see {where}); the band it then missed: {first_line}")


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
