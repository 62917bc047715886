"""Flown formation error per mission and simulator: the embedded stub beside real SITL.

Flies each mission with ``fly`` (in this process, as ``fly --simulator KIND``) on the
embedded stub and on real ArduCopter / PX4 SITL where their binaries are found
(``--ardupilot`` / ``--px4`` or ``GCS_FORMATION_ARDUPILOT_SITL`` / ``GCS_FORMATION_PX4_SITL``)
and prints one JSON document: the machine, then per flight the formation error of the
followers from the recorded positions over the mission's window (max and mean [m]), the
final error, the formation time and the wall time. A simulator without a binary is listed
under ``skipped`` with the reason.

Usage: ``python bench/real_sitl.py [--missions diamond,pigeon_v5] [--simulators embedded,ardupilot_sitl]``
(about 25 min for everything on 2 cores).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from gcs_formation.errors import FormationError
from gcs_formation.mission.loader import load_mission
from gcs_formation.orchestrator.fly import FlyOptions, fly_mission
from gcs_formation.simulators import ardupilot_sitl, px4_sitl
from gcs_formation.simulators.base import find_binary

MISSIONS = Path(__file__).resolve().parent.parent / "missions"
#: mission -> the windows [s, mission time] its acceptance is read over (laws.md's scenarios)
WINDOWS: dict[str, dict[str, tuple[float, float]]] = {
    "diamond": {"late": (60.0, 120.0)},
    "des_commloss": {"link_up": (300.0, 400.0), "leader_lost": (400.0, 800.0)},
    "pigeon_v5": {"late": (290.0, 300.0), "formed": (100.0, 300.0)},
    "backstepping_3_copter": {"late": (15.0, 20.0)},
}
#: speed-ups that 4 instances hold on 2 cores (PX4 SIH paces itself on wall time); the
#: embedded stub shares its clock with us, so its errors do not depend on it
SPEEDUPS = {"embedded": 8.0, "ardupilot_sitl": 5.0, "px4_sitl": 1.0}
#: what each simulator flies by default: PX4 the diamond and Z-T1, as the real-SITL tests
DEFAULT_MISSIONS = {
    "embedded": list(WINDOWS),
    "ardupilot_sitl": list(WINDOWS),
    "px4_sitl": ["diamond", "backstepping_3_copter"],
}


def _binary(kind: str, given: str | None) -> Path:
    module = ardupilot_sitl if kind == "ardupilot_sitl" else px4_sitl
    return find_binary(given, module.BINARY_ENV, kind, module.HOW_TO_BUILD)


def fly_once(mission_name: str, kind: str, binary: Path | None, out: Path) -> dict[str, Any]:
    """Fly one mission on one simulator; its row of the table."""
    path = MISSIONS / f"{mission_name}.yaml"
    mission = load_mission(path)
    speedup = max(SPEEDUPS[kind], mission.flight.speedup) if kind == "embedded" else SPEEDUPS[kind]
    opts = FlyOptions(
        out_dir=out,
        speedup=speedup,
        plots=False,
        simulator=kind,
        sitl_binary=binary,
        alert=lambda _line: None,
    )
    wall0 = time.monotonic()
    result, metrics = fly_mission(mission, path, opts)
    row: dict[str, Any] = {
        "mission": mission_name,
        "simulator": kind,
        "speedup": speedup,
        "ok": result.ok,
        "error": result.error,
        "wall_s": round(time.monotonic() - wall0, 1),
        "final_m": _round(metrics.get("final_formation_error_m")),
        "formation_time_s": metrics.get("formation_time_s"),
    }
    if result.controller is None:
        return row
    rec = result.controller.recording()
    followers = rec.formation_error_m[:, rec.follower_rows]
    for name, (t0, t1) in WINDOWS.get(mission_name, {"late": (0.75 * rec.t_s[-1], rec.t_s[-1])}).items():
        window = followers[(rec.t_s >= t0) & (rec.t_s <= t1)]
        if window.size:
            row[f"{name}_{t0:g}_{t1:g}_s"] = {
                "max_m": _round(np.nanmax(window)),
                "mean_m": _round(np.nanmean(window)),
            }
    return row


def _round(x: Any) -> Any:
    return None if x is None else round(float(x), 4)


def machine() -> dict[str, Any]:
    cpuinfo = Path("/proc/cpuinfo")
    lines = cpuinfo.read_text().splitlines() if cpuinfo.exists() else []
    model = next(
        (line.split(":", 1)[1].strip() for line in lines if line.startswith("model name")),
        platform.processor(),
    )
    return {
        "cores": os.cpu_count(),
        "cpu": model,
        "python": platform.python_version(),
        "platform": platform.platform(),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--missions", help="comma-separated mission names (default: per simulator)")
    ap.add_argument("--simulators", default="embedded,ardupilot_sitl,px4_sitl")
    ap.add_argument("--ardupilot", help="arducopter SITL binary")
    ap.add_argument("--px4", help="PX4 SITL bin/px4")
    args = ap.parse_args(argv)
    rows, skipped = [], {}
    with tempfile.TemporaryDirectory(prefix="real-sitl-bench-") as tmp:
        for kind in args.simulators.split(","):
            binary = None
            if kind != "embedded":
                try:
                    binary = _binary(kind, args.ardupilot if kind == "ardupilot_sitl" else args.px4)
                except FormationError as exc:
                    skipped[kind] = str(exc)
                    continue
            names = args.missions.split(",") if args.missions else DEFAULT_MISSIONS[kind]
            for name in names:
                rows.append(fly_once(name, kind, binary, Path(tmp) / f"{kind}-{name}"))
                print(json.dumps(rows[-1]), file=sys.stderr, flush=True)  # progress
    json.dump(
        {"bench": "real_sitl", "machine": machine(), "flights": rows, "skipped": skipped},
        sys.stdout,
        indent=1,
    )
    print()
    return 0 if all(r["ok"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
