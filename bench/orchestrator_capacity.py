"""Capacity of the ``fly`` orchestrator's hot path on one core; prints JSON.

What runs is the real flight loop: :class:`~gcs_formation.orchestrator.runner.FlightRunner`
(discovery, then ``formation()``: its ``_cycle`` loop, ``observe``, the
:class:`~gcs_formation.orchestrator.core.FormationController` tick with a real law for N
vehicles, one SET_POSITION_TARGET_LOCAL_NED encoded and ``sendto`` per vehicle and tick)
over :class:`~gcs_formation.mavlink.router.FleetRouter` and its sessions, on UDP sockets.
Mission row r (id r + 1) has MAVLink ``system_id`` ``r % 250 + 1`` on GCS port
``r // 250`` (``--layout shared``, as vehicles multiplexed per radio or network) or on
its own GCS port (``--layout per-vehicle``, as SITL instances on 14550, 14560, ...).

The vehicles are a lightweight generator in a second process pinned to the other core:
one UDP socket per vehicle (its own peer address), sending pre-encoded frames at 40
messages per vehicle-second (LOCAL_POSITION_NED 20 Hz, GLOBAL_POSITION_INT 19 Hz,
HEARTBEAT 1 Hz; HOME_POSITION during set-up only), spread evenly in time, and draining
and counting the setpoints it receives. The orchestrator process is pinned to core 0.

``capacity.n_max``: the largest N (doubling from ``--start``, then bisection to
``--resolution``) for which a ``--trial-s`` run at 20 Hz setpoints has

* zero late ticks: every setpoint tick finished (last setpoint sent) less than one stream
  period after it was due;
* all telemetry served: no datagram dropped by the GCS sockets (``/proc/net/udp``) and
  at least 99.5 % of what the generator sent in the window decoded and dispatched;
* every vehicle served: the generator received >= 99 % of N x 20 Hz setpoints, all valid;
* a generator that kept its schedule (otherwise the trial is void).

A trial that fails while the machine is busy with other work (``other_processes_cpu``
> 10 %, or a void one) is run once more; both are logged.

``latency``, at N = 10 and N = 250 (p50/p99/max, ms, over every setpoint of a
``--latency-s`` run): ``arrival_to_send`` is the time from the arrival of the newest
telemetry datagram the tick consumed (its kernel receive timestamp, SIOCGSTAMP) to the
setpoint's ``sendto``; ``tick_start_to_send`` is the part spent in the tick. The loop
ticks on time, not on arrival, so ``arrival_to_send`` also holds the gap between the last
arrival and the tick: up to 1/(40 N) s, i.e. 2.5 ms at N = 10 and 0.1 ms at N = 250.

``--pymavlink`` runs everything through pymavlink (no fast path) for comparison;
``--gc-freeze`` freezes the set-up objects before formation here too (``fly``'s runner
freezes its heap when it builds the law: FlightPhases._build_controller); ``--tlog`` records
the traffic as ``fly`` does. ``--profile`` runs the latency runs' formation loop under
cProfile and adds ``profile``: the CPU per tick [us] by module and the functions with the
most own time (cProfile's own overhead inflates the figures: read them as shares).

The mission has the separation shield on (its default, 2 m) unless ``--separation off``.
The generator's vehicles stand still whatever they are told, so a law that wants them to
move keeps the shield's full certificate running every tick (its worst case, not its fast
path).

Usage: ``python bench/orchestrator_capacity.py [--trial-s 8] [--layout shared] [--law pigeon_apf]
[--separation on|off]``
"""

from __future__ import annotations

import argparse
import contextlib
import cProfile
import fcntl
import gc
import inspect
import json
import multiprocessing as mp
import os
import platform
import pstats
import resource
import selectors
import socket
import struct
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from gcs_formation.geodesy import GeoPoint
from gcs_formation.logs import EventLog, TlogWriter
from gcs_formation.mavlink.codec import MavCodec, fast_crc_active
from gcs_formation.mavlink.link import UdpLink
from gcs_formation.mavlink.router import FleetRouter
from gcs_formation.mission.schema import Mission, TimingConfig, VehicleConfig
from gcs_formation.orchestrator.fly import _TeeLink
from gcs_formation.orchestrator.runner import FlightRunner

ROOT = Path(__file__).resolve().parents[1]
HOME = GeoPoint(-35.363261, 149.165230, 584.0)
STREAM_HZ = 20.0
PERIOD_S = 1.0 / STREAM_HZ
IDS_PER_PORT = 250
SIOCGSTAMP = 0x8906
BUCKET_S = 0.1
SETPOINT_ID = bytes([84, 0, 0])  # SET_POSITION_TARGET_LOCAL_NED, 24-bit little-endian
# per vehicle-second: index j of the 40 slots -> message
MIX = {"LOCAL_POSITION_NED": 20, "GLOBAL_POSITION_INT": 19, "HEARTBEAT": 1}


# --------------------------------------------------------------------------- mission


#: every bench vehicle's speed limit [m/s]
MAX_SPEED_M_S = 15.0


def build_mission(n: int, law: str, duration_s: float, separation: str = "on") -> Mission:
    """An n-vehicle mission of ``law`` flying a 20 Hz law (one law sample per tick), with the
    separation shield at its default (2 m) or ``separation: off``.

    Validated with 3 vehicles, then given n (mission ids are system ids and stop at 254,
    so n > 254 cannot pass the schema; the ids here are row numbers 1..n).
    """
    if law == "pigeon_apf":
        base: dict[str, Any] = {
            "leader": {
                "vehicle_id": 1,
                "profile": {"kind": "stages", "stages": [{"accel_ned_m_s2": [0.0, 0.0, 0.0]}]},
            },
            "formation": {"law": "pigeon_apf"},
        }
    elif law == "backstepping":
        base = {
            "leader": {"virtual": {"speed_m_s": 3.0, "course_rad": 1.5707963}},
            "formation": {
                "law": "backstepping",
                "shape": {"name": "column", "spacing_m": 5.0},
                "graph": {"kind": "ring", "pinned": [1]},
                "inner_loop": "accel_ff",
            },
        }
    else:
        raise SystemExit(f"unknown law {law}")
    doc = {
        "schema_version": 1,
        "name": f"bench_{law}_{n}",
        "vehicles": [
            {
                "id": k,
                "initial": {"position_ned_m": [5.0 * k, 0.0, -20.0]},
                "model": {"kind": "first_order", "tau_s": [1.0, 1.0, 1.0]},
                # a multirotor's: without a limit a standing fleet's law asks for 61 m/s and
                # the shield certifies setpoints it would never send
                "limits": {"max_speed_m_s": MAX_SPEED_M_S},
            }
            for k in (1, 2, 3)
        ],
        "timing": {
            "law_period_s": PERIOD_S,
            "duration_s": duration_s,
            "formation_tolerance_m": 1.0,
            "stream_rate_hz": STREAM_HZ,
        },
        "outputs": {"plots": False},
        "safety": {"separation": separation},
        **base,
    }
    small = Mission.model_validate(doc)
    proto = small.vehicles[1]
    vehicles = [
        VehicleConfig.model_construct(
            id=k + 1,
            initial=proto.initial.model_copy(update={"position_ned_m": initial_position(k)}),
            model=proto.model,
            limits=proto.limits,
        )
        for k in range(n)
    ]
    timing = TimingConfig(
        law_period_s=PERIOD_S, duration_s=duration_s, formation_tolerance_m=1.0, stream_rate_hz=STREAM_HZ
    )
    formation = small.formation
    if law == "backstepping":
        offsets = {k + 1: (-5.0 * k, 0.0, 0.0) for k in range(n)}
        formation = formation.model_copy(
            update={
                "offsets_ned_m": offsets,
                "shape": None,
                "graph": formation.graph.model_copy(update={"pinned": [1]}),
            }
        )
    return small.model_copy(update={"vehicles": vehicles, "timing": timing, "formation": formation})


def initial_position(row: int) -> tuple[float, float, float]:
    """Where vehicle ``row`` is (and stays, in the generator's telemetry): a 10 m grid."""
    return (10.0 * (row // 50), 10.0 * (row % 50), -20.0 - (row % 3))


def layout(n: int, kind: str) -> list[tuple[int, int]]:
    """(GCS port index, system id) of every vehicle row."""
    if kind == "shared":
        return [(r // IDS_PER_PORT, r % IDS_PER_PORT + 1) for r in range(n)]
    return [(r, r % IDS_PER_PORT + 1) for r in range(n)]


# --------------------------------------------------------------------------- generator


def _frames(row: int, sysid: int) -> tuple[list[bytes], bytes]:
    """One second of a vehicle's telemetry (40 pre-encoded frames) and its HOME_POSITION."""
    codec = MavCodec(sysid, 1)
    x, y, z = initial_position(row)
    lat, lon = int(HOME.lat_deg * 1e7), int(HOME.lon_deg * 1e7)
    seq_of = []
    n_lpn = n_gpi = 0
    for j in range(40):
        if j == 39:
            kind = "HEARTBEAT"
        elif j % 2 == 0:
            kind = "LOCAL_POSITION_NED"
            n_lpn += 1
        else:
            kind = "GLOBAL_POSITION_INT"
            n_gpi += 1
        t_ms = 25 * j
        if kind == "HEARTBEAT":
            fields = {
                "type": 2,
                "autopilot": 3,
                "base_mode": 217,
                "custom_mode": 4,
                "system_status": 4,
                "mavlink_version": 3,
            }
        elif kind == "LOCAL_POSITION_NED":
            fields = {"time_boot_ms": t_ms, "x": x, "y": y, "z": z, "vx": 0.0, "vy": 3.0, "vz": 0.0}
        else:
            fields = {
                "time_boot_ms": t_ms,
                "lat": lat + int(x * 90),
                "lon": lon + int(y * 110),
                "alt": int((HOME.alt_m - z) * 1000),
                "relative_alt": int(-z * 1000),
                "vx": 0,
                "vy": 300,
                "vz": 0,
                "hdg": 9000,
            }
        seq_of.append(codec.encode(kind, fields))
    assert (n_lpn, n_gpi) == (MIX["LOCAL_POSITION_NED"], MIX["GLOBAL_POSITION_INT"])
    home = codec.encode(
        "HOME_POSITION",
        {
            "latitude": lat,
            "longitude": lon,
            "altitude": int(HOME.alt_m * 1000),
            "x": 0.0,
            "y": 0.0,
            "z": 0.0,
            "q": [1.0, 0.0, 0.0, 0.0],
            "approach_x": 0.0,
            "approach_y": 0.0,
            "approach_z": 0.0,
            "time_usec": 0,
        },
    )
    return seq_of, home


def generator(cfg: dict[str, Any], setup_done: Any, stop: Any, out_q: Any) -> None:
    """Child process: send every vehicle's telemetry on schedule, drain the setpoints."""
    os.sched_setaffinity(0, set(cfg["cpus"]))
    _, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    resource.setrlimit(resource.RLIMIT_NOFILE, (hard, hard))
    ports, keys = cfg["ports"], cfg["layout"]
    n = len(keys)
    socks, frames, homes = [], [], []
    sel = selectors.DefaultSelector()
    for row, (port_index, sysid) in enumerate(keys):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 18)
        s.bind(("127.0.0.1", 0))
        s.connect(("127.0.0.1", ports[port_index]))
        s.setblocking(False)
        sel.register(s, selectors.EVENT_READ, row)
        f, h = _frames(row, sysid)
        socks.append(s)
        frames.append(f)
        homes.append(h)
    # one send slot per millisecond, vehicles spread evenly over the 25 slots of a 40 Hz
    # period; the slot clock runs 0.05 % slow so that the telemetry's phase to the GCS's
    # 20 Hz tick sweeps every value within seconds (real vehicles' clocks are not locked)
    slot_s = 1e-3 * (1.0 + 5e-4)
    groups = [[r for r in range(n) if (r * 25) // n == p] for p in range(25)]
    group_sends = [[(socks[r].send, frames[r]) for r in g] for g in groups]
    n_buckets = int(cfg["max_s"] / BUCKET_S) + 2
    sent = [0] * n_buckets
    got = [0] * n_buckets
    got_per_vehicle = [0] * n
    invalid = 0
    checked = 0
    checker = MavCodec(254, 1)
    t0 = time.monotonic() + 0.05
    k = 0
    max_lag = 0.0
    behind_slots = 0
    setup = True
    out_q.put(("started", t0))
    cpu0, w0 = time.process_time(), time.monotonic()
    try:
        while not stop.is_set():
            due = t0 + k * slot_s
            now = time.monotonic()
            if due > now:
                time.sleep(due - now)
            else:
                lag = now - due
                if lag > 0.002:
                    behind_slots += 1
                max_lag = max(max_lag, lag)
            j = (k // 25) % 40
            group = groups[k % 25]
            for send, fr in group_sends[k % 25]:
                try:  # noqa: SIM105 - contextlib.suppress would cost a context manager per datagram
                    send(fr[j])
                except OSError:  # e.g. ECONNREFUSED once the GCS has closed
                    pass
            bucket = int((due - t0) / BUCKET_S)
            if bucket < n_buckets:
                sent[bucket] += len(group)
            if setup:
                if setup_done.is_set():
                    setup = False
                elif j == 0:  # once a second: HOME_POSITION, for the set-up
                    for r in group:
                        with contextlib.suppress(OSError):
                            socks[r].send(homes[r])
            # drain setpoints
            t_rx = time.monotonic()
            b_rx = min(int((t_rx - t0) / BUCKET_S), n_buckets - 1)
            for key, _ in sel.select(0):  # one datagram per ready socket and ms is plenty
                row = key.data
                try:
                    data = socks[row].recv(2048)
                except OSError:
                    continue
                if data[7:10] == SETPOINT_ID:  # not the GCS heartbeat
                    got[b_rx] += 1
                    got_per_vehicle[row] += 1
                    if (got[b_rx] & 127) == 0:  # decode one in 128 fully
                        checked += 1
                        msgs = checker.decode(data)
                        ok = (
                            len(msgs) == 1
                            and msgs[0].get_type() == "SET_POSITION_TARGET_LOCAL_NED"
                            and msgs[0].target_system == keys[row][1]
                        )
                        invalid += not ok
            k += 1
    finally:
        out_q.put(
            (
                "result",
                {
                    "t0": t0,
                    "sent": sent,
                    "got": got,
                    "got_per_vehicle_min": min(got_per_vehicle),
                    "got_total": sum(got_per_vehicle),
                    "invalid_setpoints": invalid,
                    "checked": checked,
                    "max_lag_ms": round(max_lag * 1e3, 3),
                    "behind_slots": behind_slots,
                    "slots": k,
                    "cpu_s_per_s": (time.process_time() - cpu0) / max(1e-9, time.monotonic() - w0),
                },
            )
        )
        for s in socks:
            s.close()


# --------------------------------------------------------------------------- orchestrator side


class Tap:
    """What the instrumented links saw: the newest telemetry arrival, the sends of a tick."""

    def __init__(self) -> None:
        self.t_in = -1.0
        self.in_tick = False
        self.sends: list[float] = []
        self.rt_offset = time.time() - time.monotonic()


class StampedLink:
    """A UdpLink that notes the kernel arrival time of the newest datagram read (SIOCGSTAMP)
    and the time of every send during a tick. Used only for the latency runs."""

    def __init__(self, inner: UdpLink, tap: Tap) -> None:
        self.inner = inner
        self.tap = tap
        self._fd = inner.fileno()
        self._buf = bytes(16)

    def recv(self, max_datagrams: int = 64) -> list[tuple[bytes, tuple[str, int]]]:
        out = self.inner.recv(max_datagrams)
        if out:
            sec, usec = struct.unpack("qq", fcntl.ioctl(self._fd, SIOCGSTAMP, self._buf))
            t = sec + usec * 1e-6 - self.tap.rt_offset
            if t > self.tap.t_in:
                self.tap.t_in = t
        return out

    def send(self, data: bytes, addr: tuple[str, int] | None = None) -> None:
        self.inner.send(data, addr)
        if self.tap.in_tick:
            self.tap.sends.append(time.monotonic())

    def fileno(self) -> int:
        return self.inner.fileno()

    def close(self) -> None:
        self.inner.close()


def keyed_runner(
    mission: Mission, router: FleetRouter, keys: list[tuple[int, int]], **kw: Any
) -> FlightRunner:
    """The stock FlightRunner with mission row r on link ``keys[r][0]`` as system id
    ``keys[r][1]`` (the mission's ``system_id``): more than 254 vehicles across links."""
    vehicles = [
        v.model_construct(**{**dict(v), "system_id": keys[r][1]}) for r, v in enumerate(mission.vehicles)
    ]
    mission = mission.model_copy(update={"vehicles": vehicles})
    link_of = {vid: keys[r][0] for r, vid in enumerate(mission.vehicle_ids)}
    return FlightRunner(mission, router, link_of, **kw)


def _udp_drops(ports: set[int]) -> tuple[int, int]:
    """(drops, bytes queued) summed over our sockets bound to ``ports`` (/proc/net/udp)."""
    drops = queued = 0
    with contextlib.suppress(OSError), open("/proc/net/udp") as fh:
        next(fh)
        for line in fh:
            f = line.split()
            if int(f[1].split(":")[1], 16) in ports:
                drops += int(f[-1])
                queued += int(f[4].split(":")[1], 16)
    return drops, queued


def _pct(values: list[float] | np.ndarray, q: float) -> float | None:
    """Percentile ``q`` of ``values`` [s] in ms."""
    return _ms(float(np.percentile(values, q))) if len(values) else None


def _ms(seconds: float) -> float:
    return round(seconds * 1e3, 3)


def _dist(values: list[float]) -> dict[str, float | None]:
    return {"p50": _pct(values, 50), "p99": _pct(values, 99), "max": _pct(values, 100)}


class Meter:
    """Times the runner's setpoint ticks and marks the measured window (after warm-up).

    Wraps the runner's own ``_stream_tick`` and ``_cycle`` (instance attributes; the code
    they run is unchanged)."""

    def __init__(self, runner: FlightRunner, tap: Tap, window_start_s: float, stamped: bool) -> None:
        self.runner, self.tap, self.t_a, self.stamped = runner, tap, window_start_s, stamped
        self.ticks: list[tuple[float, float, float, float]] = []  # due, start, end, cpu
        self.arrival_to_send: list[float] = []
        self.arrival_to_last_send: list[float] = []
        self.start_to_send: list[float] = []
        self.at_window: tuple[int, float, float] | None = None  # datagrams, our CPU, machine busy
        self._tick, self._cycle = runner._stream_tick, runner._cycle
        runner._stream_tick = self.stream_tick  # type: ignore[method-assign]
        runner._cycle = self.cycle  # type: ignore[method-assign]

    def cycle(self, until_s: float) -> None:
        if self.at_window is None and time.monotonic() >= self.t_a:
            self.at_window = (self.runner.router.datagrams_received, time.process_time(), _busy_cpu_s())
        self._cycle(until_s)

    def stream_tick(self, now_s: float) -> None:
        tap = self.tap
        due = self.runner.next_stream_s
        t_in = tap.t_in
        tap.sends = []
        tap.in_tick = True
        start = time.monotonic()
        c0 = time.thread_time()
        self._tick(now_s)
        cpu = time.thread_time() - c0
        end = time.monotonic()
        tap.in_tick = False
        if start < self.t_a:
            return
        self.ticks.append((due, start, end, cpu))
        if self.stamped and tap.sends and t_in > 0:
            self.arrival_to_send.extend(t - t_in for t in tap.sends)
            self.arrival_to_last_send.append(tap.sends[-1] - t_in)
            self.start_to_send.extend(t - start for t in tap.sends)


class GcWatch:
    """Collects the duration of every garbage collection by generation, from ``start_s``."""

    def __init__(self, start_s: float) -> None:
        self.pauses: list[tuple[int, float]] = []
        self._t = 0.0
        self.start_s = start_s
        gc.callbacks.append(self)

    def __call__(self, phase: str, info: dict[str, Any]) -> None:
        if phase == "start":
            self._t = time.monotonic()
        elif self._t >= self.start_s:
            self.pauses.append((info["generation"], time.monotonic() - self._t))

    def close(self) -> dict[str, Any]:
        gc.callbacks.remove(self)
        return {
            f"gen{k}": {
                "count": sum(1 for gen, _ in self.pauses if gen == k),
                "max_ms": _ms(max((d for gen, d in self.pauses if gen == k), default=0.0)),
            }
            for k in (0, 1, 2)
        }


def _busy_cpu_s() -> float:
    """CPU seconds the whole machine spent busy so far (/proc/stat)."""
    with open("/proc/stat") as fh:
        f = [int(x) for x in fh.readline().split()[1:]]
    busy = f[0] + f[1] + f[2] + f[5] + f[6] + (f[7] if len(f) > 7 else 0)  # + irq softirq steal
    return busy / os.sysconf("SC_CLK_TCK")


def _where(filename: str) -> str:
    """A profiled function's module: the repository path, else the library or builtin."""
    path = Path(filename)
    with contextlib.suppress(ValueError):
        return str(path.relative_to(ROOT))
    parts = path.parts
    if "site-packages" in parts:
        return parts[parts.index("site-packages") + 1]
    return "python" if filename not in ("~", "") else "builtins"


# what the loop blocks in while it waits (the profile counts it as time, not as work)
_WAITS = ("<method 'poll' of 'select.epoll' objects>", "<method 'select' of 'select.epoll' objects>")


def profile_breakdown(prof: cProfile.Profile, ticks: int, top: int = 25) -> dict[str, Any]:
    """Own CPU per tick [us] by module and the ``top`` functions by own time."""
    raw: dict[tuple[str, int, str], tuple[Any, ...]] = pstats.Stats(prof).stats  # type: ignore[attr-defined]
    per_tick = 1e6 / max(ticks, 1)
    modules: dict[str, float] = {}
    funcs = []
    waiting = 0.0
    for (filename, line, name), (_cc, ncalls, tottime, cumtime, _callers) in raw.items():
        if name in _WAITS:  # the loop idling until the next datagram or tick: not work
            waiting += tottime
            continue
        where = _where(filename)
        modules[where] = modules.get(where, 0.0) + tottime
        funcs.append((tottime, cumtime, ncalls, f"{where}:{line}:{name}"))
    total = sum(modules.values())
    funcs.sort(reverse=True)
    return {
        "ticks": ticks,
        "own_cpu_us_per_tick": round(total * per_tick, 1),
        "waiting_us_per_tick": round(waiting * per_tick, 1),
        "by_module_us_per_tick": {
            k: round(v * per_tick, 1)
            for k, v in sorted(modules.items(), key=lambda kv: -kv[1])
            if v * per_tick >= 1.0
        },
        "top_functions": [
            {
                "function": f,
                "own_us_per_tick": round(tt * per_tick, 1),
                "cum_us_per_tick": round(ct * per_tick, 1),
                "calls_per_tick": round(nc / max(ticks, 1), 2),
            }
            for tt, ct, nc, f in funcs[:top]
        ],
    }


def trial(n: int, args: argparse.Namespace, *, stamped: bool, fast: bool, trial_s: float) -> dict[str, Any]:
    """One run with n vehicles; returns its figures and ``ok``."""
    keys = layout(n, args.layout)
    n_links = max(k[0] for k in keys) + 1
    tap = Tap()
    router_kw: dict[str, Any] = {}
    if "fast_path" in inspect.signature(FleetRouter).parameters:  # an older router has only pymavlink
        router_kw["fast_path"] = fast
    tmp = tempfile.TemporaryDirectory()
    tlog = TlogWriter(Path(tmp.name) / "flight.tlog") if args.tlog else None
    if tlog is not None:  # as fly: every frame received and every datagram sent
        router_kw["on_frame"] = lambda frame, _t: tlog.write(frame)
    router = FleetRouter(**router_kw)
    udp = [UdpLink(("127.0.0.1", 0)) for _ in range(n_links)]
    ports = [u.local_addr[1] for u in udp]
    for u in udp:
        link: Any = StampedLink(u, tap) if stamped else u
        router.add_link(_TeeLink(link, tlog) if tlog is not None else link)
    mission = build_mission(n, args.law, args.warmup_s + trial_s, args.separation)
    ctx = mp.get_context("spawn")
    setup_done, stop, q = ctx.Event(), ctx.Event(), ctx.Queue()
    ncpu = os.cpu_count() or 1
    gen = ctx.Process(
        target=generator,
        args=(
            {
                "ports": ports,
                "layout": keys,
                "max_s": 120.0 + args.warmup_s + trial_s,
                "cpus": list(range(1, ncpu)) if ncpu > 1 else [0],
            },
            setup_done,
            stop,
            q,
        ),
        daemon=True,
    )
    gen.start()
    events = EventLog(Path(tmp.name) / "events.jsonl")
    result: dict[str, Any] = {"vehicles": n, "links": n_links}
    try:
        kind, _ = q.get(timeout=120)
        assert kind == "started"
        clock = time.monotonic
        runner = keyed_runner(
            mission,
            router,
            keys,
            clock=clock,
            events=events,
            idle=lambda deadline: router.wait(max(0.0, deadline - clock())),
        )
        runner.origin = HOME
        runner.discover()
        runner.pump_until(
            lambda: all(s.home is not None for s in runner.sessions.values()),
            60.0,
            "HOME_POSITION of every vehicle",
        )
        setup_done.set()
        if args.gc_freeze:  # what a runner that freezes its set-up objects would do
            gc.collect()
            gc.freeze()
        t_a = clock() + args.warmup_s
        meter = Meter(runner, tap, t_a, stamped)
        gcw = GcWatch(t_a)
        drops0, _ = _udp_drops(set(ports))
        prof = cProfile.Profile() if stamped and args.profile else None
        if prof is not None:
            prof.enable()
        runner.formation()
        if prof is not None:
            prof.disable()
        t_b = clock()
        gc_pauses = gcw.close()
        rx_b, cpu_b, busy_b = router.datagrams_received, time.process_time(), _busy_cpu_s()
        drops1, queued = _udp_drops(set(ports))
        stop.set()
        kind, g = q.get(timeout=60)
        assert kind == "result"
        gen.join(10)
        # ------------------------------------------------------------ figures
        ticks = meter.ticks
        late = [t for t in ticks if t[2] - t[0] > PERIOD_S]
        b_a = int(np.ceil((t_a - g["t0"]) / BUCKET_S))
        b_b = int(np.floor((t_b - g["t0"]) / BUCKET_S))
        span = (b_b - b_a) * BUCKET_S
        sent_w, got_w = sum(g["sent"][b_a:b_b]), sum(g["got"][b_a:b_b])
        rx0, cpu0, busy0 = meter.at_window or (rx_b, cpu_b, busy_b)
        wall_w = t_b - t_a
        expected_sp = n * STREAM_HZ * span
        # the generator may stall (a busy machine): it then catches up in a burst, which the
        # GCS has to absorb too; the trial counts if it delivered the rate over the window
        gen_ok = bool(span) and sent_w >= 0.99 * n * sum(MIX.values()) * span
        rx_ratio = (rx_b - rx0) / (sent_w * wall_w / span) if sent_w and span else 0.0
        result.update(
            {
                "ticks": len(ticks),
                "late_ticks": len(late),
                "runner_late_stream_ticks": runner.late_stream_ticks,
                "tick_start_lateness_ms": _dist([t[1] - t[0] for t in ticks]),
                "tick_duration_ms": _dist([t[2] - t[1] for t in ticks]),
                "tick_cpu_ms": _dist([t[3] for t in ticks]),
                "cpu_utilisation": round((cpu_b - cpu0) / wall_w, 3) if wall_w > 0 else None,
                # CPU used by neither process (other work on the machine disturbs the figures)
                "other_processes_cpu": round(
                    max(0.0, busy_b - busy0 - (cpu_b - cpu0) - g["cpu_s_per_s"] * wall_w) / wall_w,
                    3,
                )
                if wall_w > 0
                else None,
                "generator_cpu": round(g["cpu_s_per_s"], 3),
                "gc_pauses": gc_pauses,
                "telemetry_msgs_per_s_sent": round(sent_w / span) if span else None,
                "telemetry_msgs_per_s_dispatched": round((rx_b - rx0) / wall_w) if wall_w else None,
                "telemetry_dispatched_ratio": round(rx_ratio, 4),
                "gcs_socket_drops": drops1 - drops0,
                "gcs_socket_queued_bytes_at_end": queued,
                "setpoints_per_s_received": round(got_w / span) if span else None,
                "setpoints_received_ratio": round(got_w / expected_sp, 4) if expected_sp else None,
                "setpoints_min_per_vehicle": g["got_per_vehicle_min"],
                "setpoints_invalid": g["invalid_setpoints"],
                "setpoints_checked": g["checked"],
                "generator_max_lag_ms": g["max_lag_ms"],
                "generator_ok": gen_ok,
                "invalid_datagrams": router.invalid_datagrams(),
                "skipped_law_samples": runner.controller.skipped_law_samples if runner.controller else None,
            }
        )
        if stamped:
            result["latency_ms"] = {
                "arrival_to_send": _dist(meter.arrival_to_send),
                "arrival_to_last_send_of_tick": _dist(meter.arrival_to_last_send),
                "tick_start_to_send": _dist(meter.start_to_send),
                "samples": len(meter.arrival_to_send),
            }
        result["ok"] = bool(
            gen_ok
            and len(ticks) >= 0.95 * trial_s * STREAM_HZ
            and not late
            and drops1 == drops0
            and rx_ratio >= 0.995
            and expected_sp
            and got_w >= 0.99 * expected_sp
            and g["invalid_setpoints"] == 0
        )
        result["void"] = not gen_ok
        if prof is not None:
            result["profile"] = profile_breakdown(prof, len(ticks))
        return result
    finally:
        stop.set()
        if gen.is_alive():
            gen.join(5)
        if gen.is_alive():
            gen.terminate()
        router.close()
        events.close()
        if tlog is not None:
            result["tlog_frames"] = tlog.frames
            tlog.close()
        tmp.cleanup()
        if args.gc_freeze:
            gc.unfreeze()
        gc.collect()


def search(args: argparse.Namespace, fast: bool) -> tuple[int, list[dict[str, Any]]]:
    """Largest n with an ok trial: doubling from --start, then bisection."""
    log: list[dict[str, Any]] = []

    def run(n: int) -> bool:
        for attempt in (1, 2):
            r = trial(n, args, stamped=False, fast=fast, trial_s=args.trial_s)
            r["attempt"] = attempt
            log.append(r)
            print(
                json.dumps(
                    {
                        k: r[k]
                        for k in (
                            "vehicles",
                            "attempt",
                            "ok",
                            "late_ticks",
                            "cpu_utilisation",
                            "other_processes_cpu",
                            "telemetry_dispatched_ratio",
                            "setpoints_received_ratio",
                            "tick_duration_ms",
                            "gc_pauses",
                            "gcs_socket_drops",
                            "generator_ok",
                        )
                    }
                ),
                file=sys.stderr,
                flush=True,
            )
            if r["ok"] or not (r["void"] or (r["other_processes_cpu"] or 0.0) > 0.1):
                break
        return bool(r["ok"])

    good, bad = 0, None
    n = args.start
    while n <= args.max_vehicles:
        if run(n):
            good = n
            n *= 2
        else:
            bad = n
            break
    if bad is None:
        return good, log
    while bad - good > args.resolution:
        mid = (good + bad) // 2
        if run(mid):
            good = mid
        else:
            bad = mid
    return good, log


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trial-s", type=float, default=8.0, help="measured seconds per capacity trial")
    ap.add_argument("--warmup-s", type=float, default=2.0, help="formation seconds before measuring")
    ap.add_argument("--latency-s", type=float, default=20.0, help="measured seconds per latency run")
    ap.add_argument("--layout", choices=["shared", "per-vehicle"], default="shared")
    ap.add_argument("--law", choices=["pigeon_apf", "backstepping"], default="pigeon_apf")
    ap.add_argument(
        "--separation",
        choices=["on", "off"],
        default="on",
        help="the separation shield (on: the default 2 m; every mission has it unless it opts out)",
    )
    ap.add_argument("--start", type=int, default=250)
    ap.add_argument("--resolution", type=int, default=100)
    ap.add_argument("--max-vehicles", type=int, default=8000)
    ap.add_argument("--latency-n", default="10,250")
    ap.add_argument("--pymavlink", action="store_true", help="no fast path: pymavlink for every frame")
    ap.add_argument(
        "--gc-freeze",
        action="store_true",
        help="gc.freeze() the set-up objects before formation (fly's runner does as it builds the law)",
    )
    ap.add_argument("--tlog", action="store_true", help="record a .tlog of all traffic, as fly does")
    ap.add_argument("--profile", action="store_true", help="cProfile the latency runs (adds 'profile')")
    ap.add_argument("--skip-capacity", action="store_true")
    ap.add_argument("--skip-latency", action="store_true")
    args = ap.parse_args()
    _, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    resource.setrlimit(resource.RLIMIT_NOFILE, (hard, hard))
    ncpu = os.cpu_count() or 1
    os.sched_setaffinity(0, {0})
    fast = not args.pymavlink
    model = "?"
    with contextlib.suppress(OSError), open("/proc/cpuinfo") as fh:
        model = next((ln.split(":", 1)[1].strip() for ln in fh if ln.startswith("model name")), "?")
    out: dict[str, Any] = {
        "machine": {
            "cpu_count": ncpu,
            "cpu_model": model,
            "platform": platform.platform(),
            "python": platform.python_version(),
            "fast_crc": fast_crc_active(),
            "orchestrator_cpu": 0,
            "generator_cpus": list(range(1, ncpu)) or [0],
            "nofile_limit": hard,
        },
        "setup": {
            "stream_hz": STREAM_HZ,
            "telemetry_per_vehicle_s": MIX,
            "law": args.law,
            "separation": args.separation,
            "law_period_s": PERIOD_S,
            "layout": args.layout,
            "ids_per_port": IDS_PER_PORT,
            "fast_path": fast,
            "gc_freeze": args.gc_freeze,
            "tlog": args.tlog,
            "trial_s": args.trial_s,
            "warmup_s": args.warmup_s,
            "latency_s": args.latency_s,
        },
        "criterion": "zero ticks finishing > 1 period after due; no GCS socket drops; >= 99.5 % of "
        "telemetry dispatched; >= 99 % of N x 20 Hz setpoints received, all valid",
    }
    if not args.skip_latency:
        out["latency"] = {}
        for n in (int(x) for x in args.latency_n.split(",")):
            r = trial(n, args, stamped=True, fast=fast, trial_s=args.latency_s)
            out["latency"][str(n)] = r
            print(
                json.dumps(
                    {
                        "latency_n": n,
                        **r["latency_ms"],
                        "late_ticks": r["late_ticks"],
                        "other_processes_cpu": r["other_processes_cpu"],
                    }
                ),
                file=sys.stderr,
                flush=True,
            )
    if not args.skip_capacity:
        n_max, log = search(args, fast)
        out["capacity"] = {"n_max": n_max, "trials": log}
    summary: dict[str, Any] = {"n_max": out.get("capacity", {}).get("n_max")}
    for n, r in out.get("latency", {}).items():
        lat = r["latency_ms"]
        summary[f"latency_ms_n{n}"] = {
            "arrival_to_send_p50": lat["arrival_to_send"]["p50"],
            "arrival_to_send_p99": lat["arrival_to_send"]["p99"],
            "tick_start_to_send_p50": lat["tick_start_to_send"]["p50"],
            "tick_start_to_send_p99": lat["tick_start_to_send"]["p99"],
            "late_ticks": r["late_ticks"],
        }
    out["summary"] = summary
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
