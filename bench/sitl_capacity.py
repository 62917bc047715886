"""Capacity of one sitl-stub process on one core; prints JSON.

1. ``realtime_vehicles``: the largest fleet one process simulates in real time (speedup 1)
   at the flavour's default stream rates with **no late physics step** (a step is late when
   it runs more than one step period after it was due) over a ``--trial-s`` run. Searched by
   doubling from 50, then bisection to ``--resolution`` vehicles.
2. ``max_speedup_5_vehicles``: the highest speedup at which 5 vehicles keep up (simulated /
   wall ratio >= 99 % of the speedup, at most 1 % late steps), by doubling then bisection.

The stub process is pinned to one core (``sched_setaffinity``); a child process on the
other core drains the vehicles' streams from one UDP sink, like a GCS would. Profiles:
``ardupilot`` (defaults: HEARTBEAT only, as ArduCopter), ``px4`` (~29 messages/s/vehicle),
and ``gcs_load`` (ardupilot plus LOCAL_POSITION_NED and GLOBAL_POSITION_INT at 10 Hz, as
the orchestrator asks).

Usage: ``python bench/sitl_capacity.py [--profiles ardupilot,px4,gcs_load] [--trial-s 6]``
"""

from __future__ import annotations

import argparse
import contextlib
import json
import multiprocessing as mp
import os
import platform
import resource
import socket
import time

from gcs_formation.mavlink.codec import fast_crc_active
from sitl_stub.fleet import Fleet
from sitl_stub.geo import GeoPoint, ned_to_geodetic
from sitl_stub.vehicle import VehicleSpec

HOME = GeoPoint(-35.363262, 149.165237, 584.0)


def _sink(port_q: mp.Queue, stop: mp.Event) -> None:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.2)
    port_q.put(s.getsockname()[1])
    while not stop.is_set():
        with contextlib.suppress(TimeoutError):
            s.recv(65535)


def _trial(n: int, flavour: str, profile: str, speedup: float, sim_s: float, sink: int) -> dict:
    # system ids stop at 254: larger fleets repeat them, each vehicle on its own socket
    specs = [VehicleSpec((k - 1) % 254 + 1, ned_to_geodetic(HOME, 0.0, 5.0 * (k - 1), 0.0),
                         warmup_s=1.0) for k in range(1, n + 1)]
    fleet = Fleet(flavour, specs, gcs_addrs=[("127.0.0.1", sink)] * n, vehicle_ports=[0] * n,
                  allow_duplicate_ids=True)
    try:
        if profile == "gcs_load":
            for v in fleet.vehicles:
                v._set_interval(32, 0.1)
                v._set_interval(33, 0.1)
        fleet.advance(1.0)  # warm caches, settle the first heartbeat burst
        steps0, late0, out0 = fleet.stats.steps, fleet.stats.late_steps, fleet.stats.datagrams_out
        t_sim0 = fleet.t
        w0 = time.perf_counter()
        fleet.run(duration_s=sim_s, speedup=speedup)
        wall = time.perf_counter() - w0
        return {
            "vehicles": n, "speedup": speedup, "sim_s": round(fleet.t - t_sim0, 3),
            "wall_s": round(wall, 3), "steps": fleet.stats.steps - steps0,
            "late_steps": fleet.stats.late_steps - late0,
            "max_lateness_ms": round(fleet.stats.max_lateness_s * 1e3, 2),
            "msgs_per_s": round((fleet.stats.datagrams_out - out0) / wall),
        }
    finally:
        fleet.close()


def _ok_realtime(r: dict) -> bool:
    return r["late_steps"] == 0


def _ok_speedup(r: dict) -> bool:
    # at high speedup a step period is < 1 ms, below this VM's scheduling noise, so a few
    # late steps are tolerated (<= 1 %) as long as simulated time keeps up with the speedup
    return r["late_steps"] <= 0.01 * r["steps"] and r["sim_s"] / r["wall_s"] >= 0.99 * r["speedup"]


def search(lo: float, ok, hi_cap: float, resolution: float, trial) -> tuple[float, list[dict]]:
    """Largest x in [lo, hi_cap] with ok(trial(x)), doubling then bisecting."""
    log: list[dict] = []
    good, bad = None, None
    x = lo
    while x <= hi_cap:
        r = trial(x)
        log.append(r)
        if ok(r):
            good = x
            x *= 2
        else:
            bad = x
            break
    if good is None:
        return 0.0, log
    if bad is None:
        return good, log
    while bad - good > resolution:
        mid = (good + bad) / 2
        r = trial(mid)
        log.append(r)
        if ok(r):
            good = mid
        else:
            bad = mid
    return good, log


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--profiles", default="ardupilot,px4,gcs_load")
    ap.add_argument("--trial-s", type=float, default=6.0, help="simulated seconds per trial")
    ap.add_argument("--resolution", type=int, default=25, help="vehicles")
    ap.add_argument("--max-vehicles", type=int, default=3200)
    args = ap.parse_args()
    _, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    resource.setrlimit(resource.RLIMIT_NOFILE, (hard, hard))  # one socket per vehicle
    ncpu = os.cpu_count() or 1
    os.sched_setaffinity(0, {0})
    q: mp.Queue = mp.Queue()
    stop = mp.Event()
    sink = mp.Process(target=_sink, args=(q, stop), daemon=True)
    sink.start()
    if ncpu > 1:
        os.sched_setaffinity(sink.pid, set(range(1, ncpu)))
    port = q.get(timeout=10)
    out: dict = {
        "machine": {"cpu_count": ncpu, "platform": platform.platform(),
                    "processor": platform.processor() or platform.machine(),
                    "python": platform.python_version(), "fast_crc": fast_crc_active(),
                    "stub_pinned_to_cpu": 0, "nofile_limit": hard},
        "physics_hz": 50,
        "criterion": {"realtime": "no late physics step over the trial",
                      "speedup": "sim/wall >= 0.99 K and <= 1 % late steps"},
        "profiles": {},
    }
    try:
        for profile in args.profiles.split(","):
            flavour = "px4" if profile == "px4" else "ardupilot"
            n, log = search(50, _ok_realtime, min(args.max_vehicles, hard - 64), args.resolution,
                            lambda x, f=flavour, p=profile: _trial(int(x), f, p, 1.0, args.trial_s, port))
            k, klog = search(8, _ok_speedup, 4096, 4,
                             lambda x, f=flavour, p=profile: _trial(5, f, p, x, 3.0 * x, port))
            out["profiles"][profile] = {
                "realtime_vehicles": int(n), "max_speedup_5_vehicles": k,
                "realtime_trials": log, "speedup_trials": klog,
            }
    finally:
        stop.set()
        sink.join(5)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
