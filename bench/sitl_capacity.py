"""Capacity of one sitl-stub process on one core; prints JSON.

1. ``realtime_vehicles``: the largest fleet one process simulates in real time (speedup 1)
   with **no late physics step** over a ``--trial-s`` run. Searched by doubling from 50,
   then bisection to ``--resolution`` vehicles.
2. ``max_speedup_5_vehicles``: the highest speedup at which 5 vehicles keep up (simulated /
   wall ratio >= 99 % of the speedup, at most 1 % late steps), by doubling then bisection.

A step is late as :mod:`sitl_stub.fleet` defines it: it ran more than one wake period
after it was due (one step period, or ``MIN_WAKE_S`` = 1 ms of wall time when the loop runs
several steps per wake-up at high speed-ups). Because the machine may be shared, a trial
is tried up to ``--attempts`` times and passes if one attempt does (every attempt is in
the JSON), and ``noise_floor`` reports how often an *empty* loop sleeping on the same core
wakes more than 1 ms late: late steps below that rate are the machine, not the stub.

The stub process is pinned to one core (``sched_setaffinity``); a GCS peer process on the
other core drains the vehicles' streams from one UDP socket and, in the ``gcs_loop``
profile, sends each vehicle a velocity setpoint (SET_POSITION_TARGET_LOCAL_NED, type mask
3527) at 20 Hz of simulated time, as the orchestrator does. Profiles:
``ardupilot`` (defaults: HEARTBEAT only, as ArduCopter), ``px4`` (~29 messages/s/vehicle),
``gcs_load`` (ardupilot plus LOCAL_POSITION_NED and GLOBAL_POSITION_INT at 20 Hz, the
rates the orchestrator asks for) and ``gcs_loop`` (gcs_load plus the 20 Hz setpoints).

Usage: ``python bench/sitl_capacity.py [--profiles ardupilot,px4,gcs_load,gcs_loop] [--trial-s 6]``
"""

from __future__ import annotations

import argparse
import contextlib
import json
import multiprocessing as mp
import os
import platform
import queue
import resource
import socket
import time

from gcs_formation.geodesy import GeoPoint, ned_to_geodetic
from gcs_formation.mavlink.codec import MavCodec, fast_crc_active
from gcs_formation.mavlink.messages import Setpoint, setpoint_fields
from sitl_stub.fleet import MIN_WAKE_S, Fleet
from sitl_stub.vehicle_core import VehicleSpec

HOME = GeoPoint(-35.363262, 149.165237, 584.0)
POSITION_RATE_HZ = 20.0
SETPOINT_RATE_HZ = 20.0
PROFILES = {  # name: (flavour, position streams, setpoints in)
    "ardupilot": ("ardupilot", False, False),
    "px4": ("px4", False, False),
    "gcs_load": ("ardupilot", True, False),
    "gcs_loop": ("ardupilot", True, True),
}


def _peer(port_q: mp.Queue, cmd_q: mp.Queue, stop: mp.Event) -> None:
    """The GCS: drains one UDP socket; on command, sends setpoints to every vehicle."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
    s.bind(("127.0.0.1", 0))
    s.setblocking(False)
    port_q.put(s.getsockname()[1])
    codec = MavCodec(255, 190)
    frames = [
        codec.encode(*setpoint_fields(Setpoint(vel_ned_m_s=(0.0, 0.0, 0.0)), sysid))
        for sysid in range(1, 255)
    ]
    targets: list[tuple[tuple[str, int], bytes]] = []
    period = 0.0
    next_send = 0.0
    while not stop.is_set():
        with contextlib.suppress(queue.Empty):
            addrs, rate_hz = cmd_q.get_nowait()
            targets = [(tuple(a), frames[i % 254]) for i, a in enumerate(addrs)]
            period = 1.0 / rate_hz if rate_hz > 0 else 0.0
            next_send = time.perf_counter()
        with contextlib.suppress(BlockingIOError):
            while True:
                s.recv(65535)
        now = time.perf_counter()
        if period and targets and now >= next_send:
            for addr, frame in targets:
                with contextlib.suppress(OSError):
                    s.sendto(frame, addr)
            next_send = max(next_send + period, now - period)  # no burst after a stall
        time.sleep(min(0.0005, max(0.0, next_send - time.perf_counter())) if period else 0.002)


def _trial(n: int, profile: str, speedup: float, sim_s: float, sink: int, cmd_q: mp.Queue) -> dict:
    flavour, streams, setpoints = PROFILES[profile]
    # system ids stop at 254: larger fleets repeat them, each vehicle on its own socket
    specs = [
        VehicleSpec((k - 1) % 254 + 1, ned_to_geodetic((0.0, 5.0 * (k - 1), 0.0), HOME), warmup_s=1.0)
        for k in range(1, n + 1)
    ]
    fleet = Fleet(
        flavour, specs, gcs_addrs=[("127.0.0.1", sink)] * n, vehicle_ports=[0] * n, allow_duplicate_ids=True
    )
    try:
        if streams:
            for v in fleet.vehicles:
                v._set_interval(32, 1.0 / POSITION_RATE_HZ)
                v._set_interval(33, 1.0 / POSITION_RATE_HZ)
        fleet.advance(1.0)  # warm caches, GPS fix, settle the first heartbeat burst
        if setpoints:
            cmd_q.put(([link.local_addr for link in fleet._udp], SETPOINT_RATE_HZ * speedup))
            time.sleep(0.05)
        st = fleet.stats
        steps0, late0, out0, in0, cpu0 = st.steps, st.late_steps, st.datagrams_out, st.datagrams_in, st.busy_s
        catch0, wall0 = st.catchup_steps, st.wall_s
        st.lag_steps.clear()
        st.max_lateness_s = 0.0
        t_sim0 = fleet.t
        fleet.run(duration_s=sim_s, speedup=speedup)
        wall = st.wall_s - wall0  # the loop's own wall time (not its one gc.collect before)
        steps = st.steps - steps0
        return {
            "vehicles": n,
            "speedup": speedup,
            "sim_s": round(fleet.t - t_sim0, 3),
            "wall_s": round(wall, 3),
            "steps": steps,
            "steps_per_wake": fleet.steps_per_wake,
            "late_steps": st.late_steps - late0,
            "catchup_steps": st.catchup_steps - catch0,
            "max_lateness_ms": round(st.max_lateness_s * 1e3, 2),
            "lag_steps": dict(sorted(st.lag_steps.items(), key=lambda kv: int(kv[0].split("-")[0]))),
            "cpu_pct": round((st.busy_s - cpu0) / wall * 100, 1),
            "cpu_us_per_step": round((st.busy_s - cpu0) / steps * 1e6, 1),
            "msgs_out_per_s": round((st.datagrams_out - out0) / wall),
            "datagrams_in_per_s": round((st.datagrams_in - in0) / wall),
        }
    finally:
        if setpoints:
            cmd_q.put(([], 0.0))
        fleet.close()


def _ok_realtime(r: dict) -> bool:
    return r["late_steps"] == 0


def _ok_speedup(r: dict) -> bool:
    return r["late_steps"] <= 0.01 * r["steps"] and r["sim_s"] / r["wall_s"] >= 0.99 * r["speedup"]


def _attempts(trial, ok, x: float, attempts: int) -> dict:
    """Try ``trial(x)`` up to ``attempts`` times; the first passing one, or the last."""
    tries = []
    for _ in range(attempts):
        r = trial(x)
        tries.append(r)
        if ok(r):
            break
    out = dict(tries[-1])
    out["ok"] = ok(tries[-1])
    if len(tries) > 1:
        out["failed_attempts"] = [
            {k: t[k] for k in ("late_steps", "max_lateness_ms", "sim_s", "wall_s")} for t in tries[:-1]
        ]
    return out


def search(lo: float, ok, hi_cap: float, resolution: float, trial) -> tuple[float, list[dict]]:
    """Largest x in [lo, hi_cap] with a passing trial(x), doubling then bisecting."""
    log: list[dict] = []
    good, bad = None, None
    x = lo
    while x <= hi_cap:
        r = trial(x)
        log.append(r)
        if r["ok"]:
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
        if r["ok"]:
            good = mid
        else:
            bad = mid
    return good, log


def noise_floor(period_s: float, seconds: float = 3.0) -> dict:
    """An empty loop sleeping ``period_s`` at a time on this core: how late it wakes."""
    late = []
    w0 = time.perf_counter()
    k = 1
    while time.perf_counter() - w0 < seconds:
        due = w0 + k * period_s
        now = time.perf_counter()
        if now < due:
            time.sleep(due - now)
            now = time.perf_counter()
        late.append(now - due)
        k = max(k + 1, int((now - w0) / period_s) + 1)
    late.sort()
    return {
        "period_ms": period_s * 1e3,
        "wakeups": len(late),
        "late_over_1ms_pct": round(100 * sum(x > 1e-3 for x in late) / len(late), 3),
        "p99_ms": round(late[int(0.99 * (len(late) - 1))] * 1e3, 3),
        "max_ms": round(late[-1] * 1e3, 2),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--profiles", default=",".join(PROFILES))
    ap.add_argument("--trial-s", type=float, default=6.0, help="simulated seconds per real-time trial")
    ap.add_argument("--resolution", type=int, default=25, help="vehicles")
    ap.add_argument("--max-vehicles", type=int, default=3200)
    ap.add_argument("--attempts", type=int, default=2, help="tries per trial on a shared machine")
    ap.add_argument("--searches", default="realtime,speedup", help="which of the two searches to run")
    args = ap.parse_args()
    _, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    resource.setrlimit(resource.RLIMIT_NOFILE, (hard, hard))  # one socket per vehicle
    ncpu = os.cpu_count() or 1
    os.sched_setaffinity(0, {0})
    port_q: mp.Queue = mp.Queue()
    cmd_q: mp.Queue = mp.Queue()
    stop = mp.Event()
    peer = mp.Process(target=_peer, args=(port_q, cmd_q, stop), daemon=True)
    peer.start()
    if ncpu > 1:
        os.sched_setaffinity(peer.pid, set(range(1, ncpu)))
    port = port_q.get(timeout=10)
    out: dict = {
        "machine": {
            "cpu_count": ncpu,
            "platform": platform.platform(),
            "processor": platform.processor() or platform.machine(),
            "python": platform.python_version(),
            "fast_crc": fast_crc_active(),
            "stub_pinned_to_cpu": 0,
            "nofile_limit": hard,
        },
        "physics_hz": 50,
        "position_rate_hz": POSITION_RATE_HZ,
        "setpoint_rate_hz": SETPOINT_RATE_HZ,
        "criterion": {
            "late_step": f"ran more than one wake period (max(step period, {MIN_WAKE_S * 1e3:g} ms "
            "wall)) after it was due",
            "realtime": "no late step over the trial",
            "speedup": "sim/wall >= 0.99 K and <= 1 % late steps",
            "attempts": args.attempts,
        },
        "noise_floor": [noise_floor(0.0005), noise_floor(0.02)],
        "profiles": {},
    }
    try:
        searches = set(args.searches.split(","))
        for profile in args.profiles.split(","):
            res: dict = {}
            if "realtime" in searches:
                n, log = search(
                    50,
                    _ok_realtime,
                    min(args.max_vehicles, hard - 64),
                    args.resolution,
                    lambda x, p=profile: _attempts(
                        lambda y: _trial(int(y), p, 1.0, args.trial_s, port, cmd_q),
                        _ok_realtime,
                        x,
                        args.attempts,
                    ),
                )
                res.update(realtime_vehicles=int(n), realtime_trials=log)
            if "speedup" in searches:
                k, klog = search(
                    8,
                    _ok_speedup,
                    4096,
                    4,
                    lambda x, p=profile: _attempts(
                        lambda y: _trial(5, p, y, 3.0 * y, port, cmd_q), _ok_speedup, x, args.attempts
                    ),
                )
                res.update(max_speedup_5_vehicles=k, speedup_trials=klog)
            out["profiles"][profile] = res
    finally:
        stop.set()
        peer.join(5)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
