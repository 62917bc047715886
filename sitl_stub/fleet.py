"""Runs N stub vehicles on one loop: real time (scaled by ``speedup``) over UDP, or
in-process with a manual clock over in-memory links.

Time: everything (physics, stream rates, timeouts) runs in simulated seconds. Physics steps
at ``physics_hz`` (default 50 Hz); the state machines tick every 0.1 s. In real time the
loop sleeps in ``selectors.select`` until the next step, reads at most 32 datagrams per
socket per iteration, and counts a step *late* when it runs more than one step period
(wall clock) after it was due.

Addressing: vehicle k (system id k) owns one socket and streams to its GCS address
(default 127.0.0.1:14550+10(k-1) for ardupilot, 127.0.0.1:14540+(k-1) for px4); it also
answers, and streams to, whoever sent it a valid datagram within the last 10 s.
"""

from __future__ import annotations

import heapq
import selectors
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from gcs_formation.mavlink.link import Addr, ManualClock, MemoryLink, UdpLink, memory_link_pair
from gcs_formation.models import VelocityLimits
from sitl_stub.faults import FaultInjector, LinkFaults
from sitl_stub.physics import FleetPhysics
from sitl_stub.vehicle import SimVehicle, VehicleSpec, make_vehicle

PEER_TIMEOUT_S = 10.0
TICK_PERIOD_S = 0.1
MAX_DATAGRAMS_PER_SOCKET = 32


def default_gcs_port(flavour: str, sysid: int) -> int:
    """Where a real SITL instance with this system id would send its stream."""
    return 14550 + 10 * (sysid - 1) if flavour == "ardupilot" else 14540 + (sysid - 1)


def default_vehicle_port(flavour: str, sysid: int) -> int:
    """Local port of a vehicle socket: PX4 SITL's 14580+i, ArduPilot udpclient: ephemeral."""
    return 14580 + (sysid - 1) if flavour == "px4" else 0


@dataclass
class FleetStats:
    steps: int = 0
    late_steps: int = 0
    max_lateness_s: float = 0.0
    datagrams_in: int = 0
    datagrams_out: int = 0
    wall_s: float = 0.0
    busy_s: float = 0.0  # wall time spent working (not sleeping in select)


@dataclass
class _Peers:
    gcs: Addr | None
    recent: dict[Addr, float] = field(default_factory=dict)


class Fleet:
    """N vehicles of one flavour.

    Args:
        flavour: ``ardupilot`` or ``px4``.
        specs: one :class:`VehicleSpec` per vehicle (system ids must be distinct).
        transport: ``udp`` (sockets bound on ``bind_host``) or ``memory`` (see
            :meth:`client_link`; time only moves with :meth:`advance`).
        gcs_addrs: per-vehicle GCS address (udp); None = the flavour's default ports.
        vehicle_ports: per-vehicle local port (udp); 0 = ephemeral; None = flavour default.
        faults: one :class:`LinkFaults` for all vehicles, or a dict by system id.
        memory_latency_s: base latency of the in-memory links (faults come on top).
        allow_duplicate_ids: MAVLink ids stop at 255; fleets larger than that (benchmarks)
            repeat ids, each vehicle still on its own socket.
    """

    def __init__(
        self, flavour: str, specs: Sequence[VehicleSpec], *, transport: str = "udp",
        physics_hz: float = 50.0, seed: int = 0, bind_host: str = "127.0.0.1",
        gcs_addrs: Sequence[Addr] | None = None, vehicle_ports: Sequence[int] | None = None,
        faults: LinkFaults | dict[int, LinkFaults] | None = None,
        memory_latency_s: float = 0.0, allow_duplicate_ids: bool = False,
    ) -> None:
        ids = [s.sysid for s in specs]
        if not allow_duplicate_ids and len(set(ids)) != len(ids):
            raise ValueError(f"system ids must be distinct, got {ids}")
        if transport not in ("udp", "memory"):
            raise ValueError("transport must be 'udp' or 'memory'")
        self.flavour = flavour
        self.transport = transport
        self.dt_s = 1.0 / physics_hz
        self._tick_every = max(1, round(TICK_PERIOD_S / self.dt_s))
        self.t = 0.0
        self.seed = seed
        self.stats = FleetStats()
        n = len(specs)
        limits = VelocityLimits.stack([s.limits or VelocityLimits.unbounded(1) for s in specs])
        self.phys = FleetPhysics(n, limits, np.ones((n, 3)), seed=seed)
        wall_epoch = time.time()
        self.vehicles: list[SimVehicle] = []
        for row, spec in enumerate(specs):
            v = make_vehicle(flavour, spec, self.phys, row,
                             lambda data, row=row: self._emit(row, data),
                             seed=seed, wall_epoch_s=wall_epoch)
            v.on_interval_change = self._interval_changed
            self.vehicles.append(v)
        if isinstance(faults, LinkFaults) or faults is None:
            fmap = {s.sysid: faults or LinkFaults() for s in specs}
        else:
            fmap = {s.sysid: faults.get(s.sysid, LinkFaults()) for s in specs}
        self.faults = [FaultInjector(fmap[s.sysid], seed, s.sysid) for s in specs]
        self._clean = [fmap[s.sysid].is_clean for s in specs]
        self._delayed: list[tuple[float, int, str, int, bytes, Addr | None]] = []
        self._dseq = 0
        self._streams: list[tuple[float, int, int, int, int]] = []
        self._sseq = 0
        self._gen: dict[tuple[int, int], int] = {}
        # transports
        self.clock: ManualClock | None = None
        self._mem: list[MemoryLink] = []
        self._client: list[MemoryLink] = []
        self._udp: list[UdpLink] = []
        self._peers: list[_Peers] = []
        if transport == "memory":
            self.clock = ManualClock(0.0)
            for spec in specs:
                client, vehicle_end = memory_link_pair(
                    self.clock, latency_s=memory_latency_s, seed=seed + spec.sysid,
                    names=(f"gcs{spec.sysid}", f"vehicle{spec.sysid}"))
                self._client.append(client)
                self._mem.append(vehicle_end)
        else:
            for i, spec in enumerate(specs):
                port = (vehicle_ports[i] if vehicle_ports is not None
                        else default_vehicle_port(flavour, spec.sysid))
                self._udp.append(UdpLink((bind_host, port)))
                gcs = gcs_addrs[i] if gcs_addrs is not None else (
                    "127.0.0.1", default_gcs_port(flavour, spec.sysid))
                self._peers.append(_Peers(gcs))
        for row, v in enumerate(self.vehicles):
            for k, (mid, iv) in enumerate(sorted(v.intervals.items())):
                # stagger first sends so N vehicles do not all burst on the same step
                phase = ((row * 0.6180339887 + k * 0.1) % 1.0) * iv
                self._push_stream(phase, row, mid)
        self._stop = threading.Event()

    # ------------------------------------------------------------------ info
    def vehicle(self, sysid: int) -> SimVehicle:
        for v in self.vehicles:
            if v.sysid == sysid:
                return v
        raise KeyError(sysid)

    def client_link(self, sysid: int) -> MemoryLink:
        """Memory transport: the GCS-side endpoint joined to vehicle ``sysid``."""
        return self._client[self.vehicles.index(self.vehicle(sysid))]

    def port_map(self) -> list[dict[str, object]]:
        """One row per vehicle: system id, local socket, GCS address."""
        rows: list[dict[str, object]] = []
        for i, v in enumerate(self.vehicles):
            row: dict[str, object] = {"sysid": v.sysid, "autopilot": self.flavour}
            if self.transport == "udp":
                host, port = self._udp[i].local_addr
                row["vehicle"] = f"{host}:{port}"
                gcs = self._peers[i].gcs
                row["gcs"] = f"{gcs[0]}:{gcs[1]}" if gcs else "-"
            else:
                row["vehicle"] = self._mem[i].name
                row["gcs"] = self._client[i].name
            rows.append(row)
        return rows

    def invalid_counts(self) -> dict[str, int]:
        """Everything the fleet counted and ignored, summed over vehicles."""
        out: dict[str, int] = {}
        for v in self.vehicles:
            for name, value in vars(v.codec.stats).items():
                out["codec." + name] = out.get("codec." + name, 0) + value
            for name, value in vars(v.counters).items():
                out[name] = out.get(name, 0) + value
        return out

    # ------------------------------------------------------------------ I/O paths
    def _emit(self, row: int, data: bytes) -> None:
        if self._clean[row]:
            self._transmit(row, data)
            return
        for d in self.faults[row].delays("down", self.t):
            if d <= 0:
                self._transmit(row, data)
            else:
                self._dseq += 1
                heapq.heappush(self._delayed, (self.t + d, self._dseq, "down", row, data, None))

    def _transmit(self, row: int, data: bytes) -> None:
        self.stats.datagrams_out += 1
        if self.transport == "memory":
            self._mem[row].send(data)
            return
        link = self._udp[row]
        peers = self._peers[row]
        if peers.gcs is not None:
            link.send(data, peers.gcs)
        if peers.recent:
            for addr, seen in list(peers.recent.items()):
                if self.t - seen > PEER_TIMEOUT_S:
                    del peers.recent[addr]
                elif addr != peers.gcs:
                    link.send(data, addr)

    def _ingest(self, row: int, data: bytes, addr: Addr | None) -> None:
        self.stats.datagrams_in += 1
        if self._clean[row]:
            self._deliver(row, data, addr)
            return
        for d in self.faults[row].delays("up", self.t):
            if d <= 0:
                self._deliver(row, data, addr)
            else:
                self._dseq += 1
                heapq.heappush(self._delayed, (self.t + d, self._dseq, "up", row, data, addr))

    def _deliver(self, row: int, data: bytes, addr: Addr | None) -> None:
        v = self.vehicles[row]
        if not v.alive:
            return
        before = v.codec.stats.frames_received
        v.handle_datagram(data, self.t)
        if addr is not None and self.transport == "udp" and v.codec.stats.frames_received > before:
            self._peers[row].recent[addr] = self.t  # answer whoever speaks valid MAVLink to us

    # ------------------------------------------------------------------ streams
    def _push_stream(self, due: float, row: int, msg_id: int) -> None:
        self._sseq += 1
        gen = self._gen.get((row, msg_id), 0)
        heapq.heappush(self._streams, (due, self._sseq, row, msg_id, gen))

    def _interval_changed(self, v: SimVehicle, msg_id: int) -> None:
        key = (v.row, msg_id)
        self._gen[key] = self._gen.get(key, 0) + 1
        if msg_id in v.intervals:
            self._push_stream(self.t, v.row, msg_id)

    def _run_streams(self) -> None:
        heap = self._streams
        t = self.t + 1e-9
        while heap and heap[0][0] <= t:
            due, _, row, mid, gen = heapq.heappop(heap)
            if self._gen.get((row, mid), 0) != gen:
                continue  # interval changed since this entry was scheduled
            v = self.vehicles[row]
            iv = v.intervals.get(mid)
            if iv is None:
                continue
            if v.alive:
                msg = v.build(mid)
                if msg is not None:
                    v.send_msg(msg)
            nxt = due + iv
            if nxt <= self.t:
                nxt = self.t + iv  # we fell behind: do not burst to catch up
            self._push_stream(nxt, row, mid)

    # ------------------------------------------------------------------ stepping
    def _step_once(self) -> None:
        self.stats.steps += 1
        self.t = self.stats.steps * self.dt_s
        if self.clock is not None:
            self.clock.set(self.t)
            for row, link in enumerate(self._mem):
                for data, addr in link.recv(MAX_DATAGRAMS_PER_SOCKET * 8):
                    self._ingest(row, data, addr)
        delayed = self._delayed
        while delayed and delayed[0][0] <= self.t + 1e-9:
            _, _, direction, row, data, addr = heapq.heappop(delayed)
            if direction == "up":
                self._deliver(row, data, addr)
            else:
                self._transmit(row, data)
        for row, inj in enumerate(self.faults):
            v = self.vehicles[row]
            if v.alive and inj.dead(self.t):
                v.kill()
        self.phys.step(self.dt_s)
        if self.stats.steps % self._tick_every == 0:
            for v in self.vehicles:
                v.tick(self.t)
        self._run_streams()

    def advance(self, dt_s: float) -> None:
        """Memory or UDP transport without real time: run ``dt_s`` simulated seconds now."""
        n = max(1, round(dt_s / self.dt_s))
        for _ in range(n):
            if self.transport == "udp":
                self._poll_udp(0.0)
            self._step_once()

    def _poll_udp(self, timeout_s: float, sel: selectors.BaseSelector | None = None) -> None:
        if sel is None:
            for row, link in enumerate(self._udp):
                for data, addr in link.recv(MAX_DATAGRAMS_PER_SOCKET):
                    self._ingest(row, data, addr)
            return
        for key, _ in sel.select(timeout_s):
            row = key.data
            for data, addr in self._udp[row].recv(MAX_DATAGRAMS_PER_SOCKET):
                self._ingest(row, data, addr)

    def stop(self) -> None:
        """Ask :meth:`run` (possibly in another thread) to return."""
        self._stop.set()

    def run(self, duration_s: float | None = None, speedup: float = 1.0) -> FleetStats:
        """Real time x ``speedup`` over UDP until :meth:`stop` or ``duration_s`` simulated s."""
        if self.transport != "udp":
            raise RuntimeError("run() needs the udp transport; use advance() with memory links")
        sel = selectors.DefaultSelector()
        for row, link in enumerate(self._udp):
            sel.register(link.fileno(), selectors.EVENT_READ, row)
        clock = time.perf_counter
        wall0 = clock()
        t0 = self.t
        steps0 = self.stats.steps
        dt = self.dt_s
        period = dt / speedup
        busy = 0.0
        try:
            while not self._stop.is_set():
                if duration_s is not None and self.t - t0 >= duration_s - 1e-9:
                    break
                work0 = clock()
                target = t0 + (work0 - wall0) * speedup
                while self.t + dt <= target + 1e-12:
                    due_wall = (self.stats.steps - steps0 + 1) * period
                    lateness = (clock() - wall0) - due_wall
                    if lateness > period:
                        self.stats.late_steps += 1
                    self.stats.max_lateness_s = max(self.stats.max_lateness_s, lateness)
                    self._step_once()
                    if duration_s is not None and self.t - t0 >= duration_s - 1e-9:
                        break
                next_wall = wall0 + (self.stats.steps - steps0 + 1) * period
                now = clock()
                busy += now - work0
                self._poll_udp(max(0.0, next_wall - now), sel)
                busy += clock() - max(now, next_wall) if clock() > next_wall else 0.0
        finally:
            sel.close()
        self.stats.wall_s += clock() - wall0
        self.stats.busy_s += busy
        return self.stats

    def close(self) -> None:
        for link in self._udp:
            link.close()
        for link in self._mem + self._client:
            link.close()
