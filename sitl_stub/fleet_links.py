"""The fleet's links: UDP sockets or in-memory links, peers, coalescing and link faults.

:class:`FleetLinks` is the part of :class:`sitl_stub.fleet.Fleet` that moves datagrams. It
opens one socket (or one in-memory link pair) per vehicle, reads what arrived, delivers it
to the vehicle, and sends what the vehicle says; link faults (:class:`~sitl_stub.faults.FaultInjector`)
drop, duplicate or delay datagrams both ways, the delayed ones waiting in a heap of
simulated due times.

Datagrams: the ArduPilot flavour coalesces what a vehicle sends during one step (or in
answer to one batch of input) into one datagram of whole frames, up to 1400 bytes, as
ArduPilot's UDP ports do; the PX4 flavour sends one frame per datagram, as PX4 does.

Addressing: vehicle k (system id k) owns one socket and streams to its GCS address
(default 127.0.0.1:14550+10(k-1) for ardupilot, 127.0.0.1:14540+(k-1) for px4); it also
answers, and streams to, whoever sent it a valid datagram within the last 10 s.
"""

from __future__ import annotations

import heapq
import select
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from gcs_formation.mavlink.link import Addr, ManualClock, MemoryLink, UdpLink, memory_link_pair
from sitl_stub.faults import FaultInjector
from sitl_stub.vehicle_core import VehicleSpec
from sitl_stub.vehicle_handlers import SimVehicle

if TYPE_CHECKING:
    from sitl_stub.fleet import FleetStats

PEER_TIMEOUT_S = 10.0
MAX_DATAGRAMS_PER_SOCKET = 32
MAX_DATAGRAM_BYTES = 1400  # coalesced datagrams stay below a typical MTU


def default_gcs_port(flavour: str, sysid: int) -> int:
    """Where a real SITL instance with this system id would send its stream."""
    return 14550 + 10 * (sysid - 1) if flavour == "ardupilot" else 14540 + (sysid - 1)


def default_vehicle_port(flavour: str, sysid: int) -> int:
    """Local port of a vehicle socket: PX4 SITL's 14580+i, ArduPilot udpclient: ephemeral."""
    return 14580 + (sysid - 1) if flavour == "px4" else 0


@dataclass
class _Peers:
    gcs: Addr | None
    recent: dict[Addr, float] = field(default_factory=dict)


class FleetLinks:
    """Transport half of :class:`sitl_stub.fleet.Fleet` (a base class: the fleet sets the state)."""

    transport: str
    flavour: str
    t: float
    stats: FleetStats
    vehicles: list[SimVehicle]
    faults: list[FaultInjector]
    clock: ManualClock | None
    _clean: list[bool]
    _coalesce: bool
    _outbox: list[list[bytes]]
    _dirty: list[int]
    _delayed: list[tuple[float, int, str, int, bytes, Addr | None]]
    _dseq: int
    _mem: list[MemoryLink]
    _client: list[MemoryLink]
    _udp: list[UdpLink]
    _peers: list[_Peers]
    _epoll: select.epoll | None
    _row_of_fd: dict[int, int]

    # ------------------------------------------------------------------ opening
    def _open_links(
        self,
        specs: Sequence[VehicleSpec],
        bind_host: str,
        gcs_addrs: Sequence[Addr] | None,
        vehicle_ports: Sequence[int] | None,
        memory_latency_s: float,
        seed: int,
    ) -> None:
        """One link per vehicle: in-memory pairs on a manual clock, or bound UDP sockets."""
        self.clock = None
        self._mem = []
        self._client = []
        self._udp = []
        self._peers = []
        self._epoll = None
        self._row_of_fd = {}
        if self.transport == "memory":
            self._open_memory(specs, memory_latency_s, seed)
        else:
            self._open_udp(specs, bind_host, gcs_addrs, vehicle_ports)

    def _open_memory(self, specs: Sequence[VehicleSpec], memory_latency_s: float, seed: int) -> None:
        self.clock = ManualClock(0.0)
        for spec in specs:
            client, vehicle_end = memory_link_pair(
                self.clock,
                latency_s=memory_latency_s,
                seed=seed + spec.sysid,
                names=(f"gcs{spec.sysid}", f"vehicle{spec.sysid}"),
            )
            self._client.append(client)
            self._mem.append(vehicle_end)

    def _open_udp(
        self,
        specs: Sequence[VehicleSpec],
        bind_host: str,
        gcs_addrs: Sequence[Addr] | None,
        vehicle_ports: Sequence[int] | None,
    ) -> None:
        flavour = self.flavour
        self._epoll = select.epoll()
        try:
            for i, spec in enumerate(specs):
                port = (
                    vehicle_ports[i]
                    if vehicle_ports is not None
                    else default_vehicle_port(flavour, spec.sysid)
                )
                link = UdpLink((bind_host, port))
                self._udp.append(link)
                self._row_of_fd[link.fileno()] = i
                self._epoll.register(link.fileno(), select.EPOLLIN)
                gcs = (
                    gcs_addrs[i]
                    if gcs_addrs is not None
                    else ("127.0.0.1", default_gcs_port(flavour, spec.sysid))
                )
                self._peers.append(_Peers(gcs))
        except BaseException:
            self.close()
            raise

    # ------------------------------------------------------------------ info
    def client_link_of_row(self, row: int) -> MemoryLink:
        """Memory transport: the GCS-side endpoint of vehicle row ``row`` (system ids may repeat)."""
        return self._client[row]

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

    # ------------------------------------------------------------------ I/O paths
    def _queue(self, row: int, data: bytes) -> None:
        """Coalescing flavours: hold a frame until :meth:`_flush`."""
        box = self._outbox[row]
        if not box:
            self._dirty.append(row)
        box.append(data)

    def _flush(self) -> None:
        """Send each vehicle's held frames as datagrams of whole frames."""
        dirty = self._dirty
        if not dirty:
            return
        outbox = self._outbox
        for row in dirty:
            box = outbox[row]
            if len(box) == 1:
                self._emit(row, box[0])
            else:
                chunk: list[bytes] = []
                size = 0
                for frame in box:
                    if size + len(frame) > MAX_DATAGRAM_BYTES and chunk:
                        self._emit(row, b"".join(chunk))
                        chunk, size = [], 0
                    chunk.append(frame)
                    size += len(frame)
                self._emit(row, b"".join(chunk))
            box.clear()
        dirty.clear()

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

    def _recv_memory(self, t: float) -> None:
        """Memory transport: move the links' clock to ``t`` and take in what arrived."""
        assert self.clock is not None
        self.clock.set(t)
        for row, link in enumerate(self._mem):
            for data, addr in link.recv(MAX_DATAGRAMS_PER_SOCKET * 8):
                self._ingest(row, data, addr)

    def _release_delayed(self, t: float) -> None:
        """Deliver or send the delayed datagrams due by ``t`` (unless their link died)."""
        delayed = self._delayed
        while delayed and delayed[0][0] <= t + 1e-9:
            _, _, direction, row, data, addr = heapq.heappop(delayed)
            if self.faults[row].dead(t):
                continue  # in flight when the link died: lost with it
            if direction == "up":
                self._deliver(row, data, addr)
            else:
                self._transmit(row, data)

    def _read(self, timeout_s: float) -> None:
        """UDP: wait up to ``timeout_s`` (epoll, ms resolution) and take in what arrived."""
        assert self._epoll is not None
        events = self._epoll.poll(timeout_s)
        if not events:
            return
        udp = self._udp
        rows = self._row_of_fd
        for fd, _ in events:
            row = rows[fd]
            for data, addr in udp[row].recv(MAX_DATAGRAMS_PER_SOCKET):
                self._ingest(row, data, addr)
        self._flush()

    def close(self) -> None:
        for link in self._udp:
            link.close()
        for link in self._mem + self._client:
            link.close()
        if self._epoll is not None:
            self._epoll.close()
