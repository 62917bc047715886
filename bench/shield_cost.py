"""Cost of the separation shield (``safety.min_separation_m``) per law sample; prints JSON.

What runs is :meth:`gcs_formation.safety.SetpointShaper.shape`, the call ``simulate`` and
``fly`` make once per law sample, on a fleet of N first-order vehicles (tau 0.2 s, speed
limit 12 m/s) in a square grid ``--spacing`` metres apart, with a 2 m minimum separation:

* ``cruise``: the fleet flies 5 m/s North together, each setpoint perturbed by seeded noise
  (0.3 m/s): what a held formation asks; few pairs need the certificate;
* ``converge``: every vehicle is sent at 3 m/s toward the grid's centre: pairs close in and
  the shield has to slide or brake them (the expensive path).

Per case and N: ``us_per_sample`` p50 / p99 / max over ``--samples`` calls (after 20 warm-up
calls), ``corrections`` (vehicle-samples the shield changed), ``uncertified`` samples and
the smallest pair distance the fleet reached (the shield's own states, integrated at the
law period with the first-order lag). Machine: see ``machine`` in the output; the figures
are one core's.

Baseline: ``BASELINE_US_P99`` holds the p99 [us] of the shield before its pair search was
made incremental (checking every candidate pair on every iteration of the level search),
measured with this script on the 2-core AMD EPYC x86_64 machine (Python 3.11.7, nice 19,
another job sharing it; 50 samples up to 250 vehicles, 10 from 500; n = 4 measured later,
unshared). Each result carries ``baseline_us_p99`` and ``speedup_p99`` (baseline / now)
when a baseline exists for it.
Sizes above 254 vehicles use repeated MAVLink system ids (the mission is only a container).

Usage: ``python bench/shield_cost.py [--sizes 4,16,64,250] [--samples 200] [--spacing 5]``
(``--sizes 500,1000,2000`` for the large fleets).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gcs_formation.mission.loader import parse_mission  # noqa: E402
from gcs_formation.mission.schema import Mission  # noqa: E402
from gcs_formation.safety import SetpointShaper  # noqa: E402

# p99 [us] per (n, case) before the incremental search (see the module docstring).
BASELINE_US_P99: dict[tuple[int, str], float] = {
    (4, "cruise"): 262.1,
    (4, "converge"): 3543.1,
    (16, "cruise"): 451.7,
    (16, "converge"): 7849.2,
    (64, "cruise"): 390.0,
    (64, "converge"): 14564.9,
    (250, "cruise"): 1187.1,
    (250, "converge"): 118366.2,
    (500, "cruise"): 1285.7,
    (500, "converge"): 85497.5,
    (1000, "cruise"): 1986.5,
    (1000, "converge"): 163135.5,
    (2000, "cruise"): 3413.0,
    (2000, "converge"): 249660.7,
}
BASELINE_MACHINE = "2-core AMD EPYC x86_64, Python 3.11.7, nice 19, shared"

PERIOD_S = 0.05
TAU_S = 0.2
MIN_SEPARATION_M = 2.0


def _mission(n: int, spacing_m: float) -> tuple[Mission, np.ndarray]:
    """A des_follower mission of n vehicles on a grid (only its vehicles and safety are used)."""
    side = int(np.ceil(np.sqrt(n)))
    grid = np.array([(spacing_m * (k // side), spacing_m * (k % side), -20.0) for k in range(n)])
    doc = {
        "schema_version": 1,
        "name": f"shield_{n}",
        "vehicles": [
            {
                "id": k + 1,
                "system_id": k % 254 + 1,
                "initial": {"position_ned_m": [float(x) for x in grid[k]], "yaw_deg": 0.0},
                "model": {"kind": "first_order", "tau_s": [TAU_S] * 3},
                "limits": {"max_speed_m_s": 12.0},
            }
            for k in range(n)
        ],
        "leader": {
            "vehicle_id": 1,
            "profile": {"kind": "stages", "stages": [{"until_s": None, "velocity_ned_m_s": [5.0, 0.0, 0.0]}]},
        },
        "formation": {"law": "des_follower", "shape": {"name": "column", "spacing_m": spacing_m}},
        "timing": {"law_period_s": PERIOD_S, "duration_s": 10.0, "formation_tolerance_m": 0.1},
        "safety": {"min_separation_m": MIN_SEPARATION_M},
    }
    return parse_mission(doc, f"shield_{n}"), grid


def run(n: int, case: str, samples: int, spacing_m: float, seed: int) -> dict[str, Any]:
    mission, pos = _mission(n, spacing_m)
    shaper = SetpointShaper(mission)
    rng = np.random.default_rng(seed)
    rows = np.arange(n)
    vel = np.zeros((n, 3))
    centre = pos.mean(axis=0)
    times: list[float] = []
    closest = np.inf
    alpha = 1.0 - np.exp(-PERIOD_S / TAU_S)
    for k in range(samples + 20):
        if case == "cruise":
            want = np.array([5.0, 0.0, 0.0]) + rng.normal(0.0, 0.3, size=(n, 3))
        else:
            to_c = centre - pos
            dist = np.maximum(np.linalg.norm(to_c, axis=1, keepdims=True), 1e-9)
            want = 3.0 * to_c / dist
        t0 = time.perf_counter()
        sp = shaper.shape(pos, want.copy(), rows, vel)
        dt = time.perf_counter() - t0
        if k >= 20:
            times.append(dt)
        # the first-order vehicles fly the setpoint for one law period (exact position)
        new_vel = sp + (vel - sp) * (1.0 - alpha)
        pos = pos + sp * PERIOD_S + (vel - sp) * TAU_S * alpha
        vel = new_vel
        if n > 1:
            near, _ = cKDTree(pos).query(pos, k=2)
            closest = min(closest, float(near[:, 1].min()))
    us = np.array(times) * 1e6
    p99 = round(float(np.percentile(us, 99)), 1)
    base = BASELINE_US_P99.get((n, case))
    return {
        "n": n,
        "case": case,
        "samples": samples,
        "us_per_sample": {
            "p50": round(float(np.percentile(us, 50)), 1),
            "p99": p99,
            "max": round(float(us.max()), 1),
        },
        "baseline_us_p99": base,
        "speedup_p99": None if base is None else round(base / max(p99, 1e-9), 1),
        "corrections": shaper.separation_corrections,
        "uncertified": shaper.separation_uncertified,
        "min_distance_m": round(closest, 3),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default="4,16,64,250", help="fleet sizes, comma-separated")
    ap.add_argument("--samples", type=int, default=200, help="timed law samples per run")
    ap.add_argument("--spacing", type=float, default=5.0, help="grid spacing [m]")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    results = [
        run(int(n), case, args.samples, args.spacing, args.seed)
        for n in args.sizes.split(",")
        for case in ("cruise", "converge")
    ]
    print(
        json.dumps(
            {
                "machine": {
                    "python": platform.python_version(),
                    "cpus": os.cpu_count(),
                    "processor": platform.processor() or platform.machine(),
                },
                "baseline_machine": BASELINE_MACHINE,
                "law_period_s": PERIOD_S,
                "min_separation_m": MIN_SEPARATION_M,
                "spacing_m": args.spacing,
                "results": results,
            },
            indent=2,
        )
    )
    bad = [r for r in results if r["min_distance_m"] < MIN_SEPARATION_M - 0.05]
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
