"""CPU of one formation tick (law sample plus safety layer) hot and as the flight loop runs it; prints JSON.

``fly``'s stream tick at 20 Hz runs :meth:`FormationController.tick_arrays` once per 50 ms
and sleeps (or serves telemetry) in between. On a VM core the same tick costs several times
more after such a pause than back to back (caches and branch predictors cold, the core
clocked down): ``bench/orchestrator_capacity.py``'s ``tick_cpu_ms`` is the second figure.
This bench separates the two, on the capacity bench's mission (a standing fleet: the law
wants the vehicles to move, they do not, so the shield runs its full certificate):

* ``hot``: ticks back to back, the code's own cost;
* ``after_idle``: each tick after ``--idle-ms`` of sleep, what the flight pays;
* ``reference_after_idle_ratio``: the same ratio for a fixed numpy/dict workload of ours
  that is not the tick, so a reader sees how much of the penalty is the machine's.

CPU is ``time.thread_time`` around each tick; p50/p99 over ``--ticks`` after 10 warm-up
ticks. Usage: ``python bench/tick_cost.py [--vehicles 10,250] [--law pigeon_apf]
[--separation on|off] [--idle-ms 50]``
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from orchestrator_capacity import build_mission, initial_position

from gcs_formation.orchestrator.core import FleetObservation, FormationController

WARMUP_TICKS = 10


def _ticks_cpu_ms(n: int, law: str, separation: str, ticks: int, idle_s: float) -> list[float]:
    """thread CPU [ms] of ``ticks`` stream ticks of a standing n-vehicle fleet, each after
    ``idle_s`` of sleep (0: back to back)."""
    mission = build_mission(n, law, 3600.0, separation)
    period_s = mission.timing.law_period_s
    controller = FormationController(
        mission, sends_feedforward=True, position_loop_m_s=1.0, setpoint_hold_s=period_s
    )
    controller.start(0.0)
    pos = np.array([initial_position(r) for r in range(n)], dtype=float)
    fleet = FleetObservation(pos, np.zeros((n, 3)), np.full(n, 0.5 * period_s))
    out = []
    for k in range(WARMUP_TICKS + ticks):
        if idle_s > 0.0:
            time.sleep(idle_s)
        t0 = time.thread_time()
        controller.tick_arrays(k * period_s, fleet)
        out.append((time.thread_time() - t0) * 1e3)
    return out[WARMUP_TICKS:]


def _reference_workload() -> float:
    """A fixed piece of numpy and dict work, not the tick (the machine's own penalty)."""
    a = np.zeros((10, 3))
    total = 0.0
    for _ in range(60):
        a = a + 1.0
        total += float(np.linalg.norm(a))
    table = {i: 2 * i for i in range(300)}
    return total + len(table)


def _reference_cpu_ms(ticks: int, idle_s: float) -> list[float]:
    out = []
    for _ in range(WARMUP_TICKS + ticks):
        if idle_s > 0.0:
            time.sleep(idle_s)
        t0 = time.thread_time()
        _reference_workload()
        out.append((time.thread_time() - t0) * 1e3)
    return out[WARMUP_TICKS:]


def _dist(values: list[float]) -> dict[str, float]:
    return {
        "p50": round(float(np.percentile(values, 50)), 3),
        "p99": round(float(np.percentile(values, 99)), 3),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", default="10,250")
    ap.add_argument("--law", choices=["pigeon_apf", "backstepping"], default="pigeon_apf")
    ap.add_argument("--separation", choices=["on", "off"], default="on")
    ap.add_argument("--ticks", type=int, default=100)
    ap.add_argument("--idle-ms", type=float, default=50.0)
    args = ap.parse_args(argv)
    idle_s = args.idle_ms / 1e3
    ref_hot = _reference_cpu_ms(args.ticks, 0.0)
    ref_idle = _reference_cpu_ms(args.ticks, idle_s)
    results = {}
    for n in (int(x) for x in args.vehicles.split(",")):
        hot = _ticks_cpu_ms(n, args.law, args.separation, args.ticks, 0.0)
        idle = _ticks_cpu_ms(n, args.law, args.separation, args.ticks, idle_s)
        results[str(n)] = {
            "tick_cpu_ms_hot": _dist(hot),
            "tick_cpu_ms_after_idle": _dist(idle),
            "after_idle_ratio_p50": round(float(np.median(idle) / np.median(hot)), 2),
        }
    print(
        json.dumps(
            {
                "machine": {
                    "cpu_count": os.cpu_count(),
                    "platform": platform.platform(),
                    "python": platform.python_version(),
                    "numpy": np.__version__,
                },
                "setup": {
                    "law": args.law,
                    "separation": args.separation,
                    "ticks": args.ticks,
                    "idle_ms": args.idle_ms,
                    "fleet": "standing (the capacity bench's: the law wants motion, none comes)",
                },
                "reference_after_idle_ratio": round(float(np.median(ref_idle) / np.median(ref_hot)), 2),
                "vehicles": results,
            },
            indent=1,
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
