"""Benchmark of the offline engine and the law step. Prints one JSON document.

- ``missions``: simulated seconds per wall second for every paper mission (goal: D-T1
  pigeon_v5 >= 1,000x real time).
- ``law_step_us``: median cost of one law step for N = 5, 50, 500 vehicles: pigeon_apf with
  its padded superior lists, backstepping with a sparse Laplacian (a ring graph), and
  des_follower (goal: <= 500 us at N = 500).

Usage: ``python bench/simulate.py [--quick]`` (``--quick`` skips the 800 s DES missions).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gcs_formation.laws import build_law  # noqa: E402
from gcs_formation.laws.base import LawInput, LeaderSample  # noqa: E402
from gcs_formation.mission.loader import load_mission, parse_mission  # noqa: E402
from gcs_formation.simulate import simulate  # noqa: E402

PAPER_MISSIONS = [
    "pigeon_v5",
    "pigeon_v5_original",
    "pigeon_v5_sway",
    "des_triangle_line",
    "diamond",
    "des_commloss",
    "backstepping_3",
    "backstepping_3_noff",
]
LONG = {"des_commloss"}


def machine() -> dict[str, Any]:
    return {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "cpu_count": os.cpu_count(),
        "machine": platform.machine(),
        "processor": platform.processor(),
        "platform": platform.platform(),
    }


def bench_missions(quick: bool) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name in PAPER_MISSIONS:
        path = ROOT / "missions" / f"{name}.yaml"
        if not path.exists() or (quick and name in LONG):
            continue
        mission = load_mission(path)
        start = time.perf_counter()
        result = simulate(mission)
        wall = time.perf_counter() - start
        sim = float(result.recording.t_s[-1])
        out[name] = {
            "simulated_s": sim,
            "wall_s": round(wall, 4),
            "realtime_factor": round(sim / wall, 1),
            "law_steps_per_s": round(result.recording.t_s.size / wall, 1),
        }
    return out


def _pigeon(n: int) -> dict[str, Any]:
    vehicles = []
    for i in range(n):
        rank = (i + 1) // 2
        side = -1.0 if i % 2 else 1.0
        vehicles.append(
            {
                "id": i + 1,
                "initial": {
                    "position_ned_m": [side * 7.5 * rank, -6.5 * rank, 0.0],
                    "velocity_ned_m_s": [0.0, 3.0, 0.0],
                },
                "model": {"kind": "first_order", "tau_s": [1.0, 1.0, 1.0]},
            }
        )
    return {
        "schema_version": 1,
        "name": f"pigeon_{n}",
        "vehicles": vehicles,
        "leader": {"vehicle_id": 1, "profile": {"kind": "stages", "stages": [{"accel_ned_m_s2": [0, 0, 0]}]}},
        "formation": {"law": "pigeon_apf"},
        "timing": {"law_period_s": 0.5, "duration_s": 10.0, "formation_tolerance_m": 0.75},
    }


def _backstepping(n: int) -> dict[str, Any]:
    vehicles = [
        {
            "id": i + 1,
            "initial": {"position_ned_m": [-10.0 * i, 3.0 * i, -10.0], "speed_m_s": 12.0},
            "model": {"kind": "point_mass_3dof"},
        }
        for i in range(n)
    ]
    return {
        "schema_version": 1,
        "name": f"bs_{n}",
        "vehicles": vehicles,
        "leader": {"virtual": {"speed_m_s": 12.0, "course_accel_m_s2": 0.2}},
        "formation": {
            "law": "backstepping",
            "shape": {"name": "column", "spacing_m": 10.0},
            "graph": {"kind": "ring", "pinned": [1]},
        },
        "timing": {"law_period_s": 0.01, "duration_s": 1.0, "formation_tolerance_m": 0.2},
    }


def _des(n: int) -> dict[str, Any]:
    vehicles = [{"id": 1, "initial": {"position_ned_m": [0.0, 0.0, -10.0]}, "model": {"kind": "perfect"}}]
    vehicles += [
        {
            "id": i + 2,
            "initial": {"position_ned_m": [-10.0 * (i + 1), 0.0, -10.0]},
            "model": {"kind": "first_order", "tau_s": [0.2, 0.2, 0.2]},
        }
        for i in range(n - 1)
    ]
    return {
        "schema_version": 1,
        "name": f"des_{n}",
        "vehicles": vehicles,
        "leader": {
            "vehicle_id": 1,
            "profile": {"kind": "stages", "stages": [{"velocity_ned_m_s": [1, 1, 0]}]},
        },
        "formation": {"law": "des_follower", "shape": {"name": "column", "spacing_m": 10.0}},
        "timing": {"law_period_s": 0.01, "duration_s": 1.0, "formation_tolerance_m": 0.05},
    }


def _large_mission(data: dict[str, Any]) -> Any:
    """Validate the mission; past 254 vehicles (one MAVLink network's ids) the extra vehicles
    are copies with ids beyond 254, which only the law step (not a link) sees."""
    vehicles = data["vehicles"]
    if len(vehicles) <= 254:
        return parse_mission(data, "<bench>")
    mission = parse_mission({**data, "vehicles": vehicles[:254]}, "<bench>")
    extra = [
        mission.vehicles[-1].model_copy(
            update={
                "id": v["id"],
                "initial": mission.vehicles[-1].initial.model_copy(
                    update={"position_ned_m": tuple(v["initial"]["position_ned_m"])}
                ),
            }
        )
        for v in vehicles[254:]
    ]
    return mission.model_copy(update={"vehicles": [*mission.vehicles, *extra]})


def time_law_step(data: dict[str, Any], repeats: int = 300) -> float:
    """Median wall time of one law step [us] on a state drawn once (seeded)."""
    mission = _large_mission(data)
    law = build_law(mission)
    n = len(mission.vehicles)
    rng = np.random.default_rng(7)
    pos = np.array([v.initial.position_ned_m for v in mission.vehicles]) + rng.normal(0, 0.5, (n, 3))
    vel = np.array([v.initial.velocity() for v in mission.vehicles]) + rng.normal(0, 0.1, (n, 3))
    leader = LeaderSample(pos[0].copy(), vel[0].copy(), np.zeros(3))
    if mission.leader.virtual is not None:
        leader = LeaderSample(np.zeros(3), np.array([12.0, 0.0, 0.0]), np.zeros(3))
    up, links = np.ones(n, dtype=bool), np.ones((n, n), dtype=bool)
    samples = []
    for k in range(repeats + 20):
        inp = LawInput(
            t_s=k * mission.timing.law_period_s,
            pos_ned_m=pos,
            vel_ned_m_s=vel,
            leader=leader,
            leader_link_up=up,
            neighbor_link_up=links,
            relative_measurement=law.relative_measurement(pos, leader.pos_ned_m),
        )
        start = time.perf_counter()
        law.step(inp)
        samples.append(time.perf_counter() - start)
    return statistics.median(samples[20:]) * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true", help="skip the long DES missions")
    args = parser.parse_args()
    steps: dict[str, dict[str, float]] = {}
    for name, build in (
        ("pigeon_apf", _pigeon),
        ("backstepping_sparse_ring", _backstepping),
        ("des_follower", _des),
    ):
        steps[name] = {str(n): round(time_law_step(build(n)), 1) for n in (5, 50, 500)}
    report = {
        "benchmark": "simulate",
        "machine": machine(),
        "missions": bench_missions(args.quick),
        "law_step_us": steps,
        "goals": {"pigeon_v5_realtime_factor_min": 1000, "law_step_us_max_at_500": 500},
    }
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
