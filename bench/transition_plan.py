"""Cost of :func:`gcs_formation.planning.plan_transition` (CAPT transitions); prints JSON.

Per fleet size N, ``--runs`` seeded transitions between two shapes that satisfy the CAPT
condition (every start and every goal pair more than ``sqrt(2) d_min`` apart, d_min 2 m):
a jittered square grid (spacing ``--spacing``, jitter 0.3 m) to a jittered circle of the
same chord spacing, turned and shifted at random, speed 5 m/s, acceleration 2 m/s^2.

Per N: ``ms_per_plan`` p50 / p99 / max wall time of ``plan_transition`` (after 3 warm-up
calls), ``duration_over_capt_min`` (the plan's duration over ``capt_min_time_s``; 1.0 for the
plain CAPT plan, > 1 when a fallback flew), the fallbacks used and the smallest exact
separation reached. A second case, ``tight`` (grid to circle at 1.2 d_min spacing, one
altitude), exercises the altitude-layer fallback. ``missions``: every planned transition of the missions
in phases (``PHASE_MISSIONS``), its duration over the CAPT minimum. Machine: see ``machine``;
one core's figures.

Usage: ``python bench/transition_plan.py [--sizes 10,50,100,250] [--runs 50] [--spacing 3.5]``
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gcs_formation.laws import build_law  # noqa: E402
from gcs_formation.mission.loader import load_mission  # noqa: E402
from gcs_formation.planning import capt_min_time_s, plan_transition  # noqa: E402
from gcs_formation.planning.phases import plan_phases  # noqa: E402

#: the missions in phases whose transitions are reported (plan only: no flight)
PHASE_MISSIONS = ("phases_6", "grid_circle_16", "v_then_column")

MIN_SEPARATION_M = 2.0
MAX_SPEED_M_S = 5.0
MAX_ACCEL_M_S2 = 2.0
JITTER_M = 0.3


def _shapes(n: int, spacing_m: float, rng: np.random.Generator, flat: bool) -> tuple[np.ndarray, np.ndarray]:
    """A grid (n, 3) and a circle (n, 3), both spacing_m apart before jitter, NED offsets [m]."""
    side = math.ceil(math.sqrt(n))
    grid = np.array([(spacing_m * (k // side), spacing_m * (k % side), 0.0) for k in range(n)])
    r = spacing_m / (2 * math.sin(math.pi / n))
    a = 2 * math.pi * np.arange(n) / n + rng.uniform(0, 2 * math.pi)
    circle = np.c_[r * np.cos(a), r * np.sin(a), np.zeros(n)] + rng.uniform(-5, 5, 3)
    jitter = 0.0 if flat else JITTER_M / math.sqrt(3)
    grid += rng.uniform(-jitter, jitter, (n, 3))
    circle += rng.uniform(-jitter, jitter, (n, 3))
    if flat:
        circle[:, 2] = 0.0
    down = np.array([0.0, 0.0, -20.0])
    return grid + down, circle + down


def run(n: int, case: str, runs: int, spacing_m: float, seed: int) -> dict[str, Any]:
    rng = np.random.default_rng(seed + n)
    times: list[float] = []
    ratios: list[float] = []
    fallbacks: dict[str, int] = {}
    closest = math.inf
    for k in range(runs + 3):
        s, g = _shapes(n, spacing_m, rng, flat=case == "tight")
        t0 = time.perf_counter()
        plan = plan_transition(s, g, MIN_SEPARATION_M, MAX_SPEED_M_S, MAX_ACCEL_M_S2)
        dt = time.perf_counter() - t0
        if k < 3:
            continue
        times.append(dt)
        ratios.append(plan.duration_s / capt_min_time_s(s, g, MAX_SPEED_M_S, MAX_ACCEL_M_S2))
        name = plan.fallback or "none"
        fallbacks[name] = fallbacks.get(name, 0) + 1
        closest = min(closest, plan.min_separation_m)
    ms = np.array(times) * 1e3
    return {
        "n": n,
        "case": case,
        "runs": runs,
        "ms_per_plan": {
            "p50": round(float(np.percentile(ms, 50)), 2),
            "p99": round(float(np.percentile(ms, 99)), 2),
            "max": round(float(ms.max()), 2),
        },
        "duration_over_capt_min": {
            "min": round(min(ratios), 3),
            "max": round(max(ratios), 3),
        },
        "fallbacks": fallbacks,
        "min_separation_m": round(closest, 3),
    }


def mission_transitions(name: str) -> dict[str, Any]:
    """Each planned transition of ``missions/<name>.yaml``: its duration over the CAPT
    minimum-time transition within the same limits, the fallback and the planned separation."""
    mission = load_mission(ROOT / "missions" / f"{name}.yaml")
    assert mission.phases is not None
    laws = [build_law(mission.phase_mission(k)) for k in range(len(mission.phases))]
    started = time.perf_counter()
    planned = plan_phases(mission, laws)  # type: ignore[arg-type]
    wall_ms = (time.perf_counter() - started) * 1e3
    return {
        "mission": name,
        "vehicles": len(mission.vehicles),
        "ms_to_plan_every_transition": round(wall_ms, 2),
        "transitions": [
            {
                "into": mission.phases[t.into].name,
                "duration_s": round(t.plan.duration_s, 3),
                "duration_over_capt_min": round(t.plan.duration_s / t.capt_min_time_s, 4),
                "fallback": t.plan.fallback,
                "planned_min_separation_m": round(t.plan.min_separation_m, 3),
            }
            for t in planned
        ],
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default="10,50,100,250", help="fleet sizes, comma-separated")
    ap.add_argument("--runs", type=int, default=50, help="timed plans per size")
    ap.add_argument("--spacing", type=float, default=3.5, help="CAPT shapes' spacing [m]")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    if args.spacing - 2 * JITTER_M <= math.sqrt(2) * MIN_SEPARATION_M:
        ap.error(f"--spacing must exceed sqrt(2) * {MIN_SEPARATION_M} + {2 * JITTER_M} m")
    results = [run(int(n), "capt", args.runs, args.spacing, args.seed) for n in args.sizes.split(",")]
    tight = 1.2 * MIN_SEPARATION_M
    results += [run(int(n), "tight", max(5, args.runs // 5), tight, args.seed) for n in args.sizes.split(",")]
    print(
        json.dumps(
            {
                "machine": {
                    "python": platform.python_version(),
                    "cpus": os.cpu_count(),
                    "processor": platform.processor() or platform.machine(),
                },
                "min_separation_m": MIN_SEPARATION_M,
                "max_speed_m_s": MAX_SPEED_M_S,
                "max_accel_m_s2": MAX_ACCEL_M_S2,
                "spacing_m": args.spacing,
                "results": results,
                "missions": [mission_transitions(name) for name in PHASE_MISSIONS],
            },
            indent=2,
        )
    )
    bad = [r for r in results if r["min_separation_m"] < MIN_SEPARATION_M]
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
