"""Many links, many vehicles: receive, decode and dispatch by (link, system id).

One :class:`MavCodec` per peer (link, remote address) so sequence numbers and partial
frames never mix between vehicles. Each poll reads a bounded number of datagrams per link,
so a telemetry flood on one link cannot starve the control tick. Traffic from system ids
we do not expect on a link is counted and reported, never obeyed.
"""

from __future__ import annotations

import selectors
from collections import Counter
from collections.abc import Callable
from typing import Any

from gcs_formation.mavlink.codec import MavCodec
from gcs_formation.mavlink.link import Link
from gcs_formation.mavlink.vehicle import GCS_COMPONENT_ID, GCS_SYSTEM_ID, VehicleSession

Addr = tuple[str, int]


class FleetRouter:
    """Owns the links and the vehicle sessions.

    Args:
        on_raw: optional callback ``(link_index, data, addr, now_s)`` for every datagram
            received (the GCS forwarder uses it).
        on_frame: optional callback ``(frame_bytes, now_s)`` for every valid frame received
            (the tlog uses it: one frame per record, as mavlogdump expects).
        max_datagrams_per_link: the per-poll receive bound.
    """

    def __init__(self, *, on_raw: Callable[[int, bytes, Addr, float], None] | None = None,
                 on_frame: Callable[[bytes, float], None] | None = None,
                 max_datagrams_per_link: int = 256) -> None:
        self.links: list[Link] = []
        self.vehicles: dict[tuple[int, int], VehicleSession] = {}
        self._expected: dict[int, set[int]] = {}
        self._codecs: dict[tuple[int, Addr], MavCodec] = {}
        self._selector = selectors.DefaultSelector()
        self.on_raw = on_raw
        self.on_frame = on_frame
        self.max_datagrams_per_link = max_datagrams_per_link
        self.unexpected_systems: Counter[tuple[int, int]] = Counter()
        self.datagrams_received = 0

    def add_link(self, link: Link) -> int:
        """Register a link; returns its index."""
        self.links.append(link)
        index = len(self.links) - 1
        self._expected[index] = set()
        if link.fileno() >= 0:
            self._selector.register(link.fileno(), selectors.EVENT_READ, index)
        return index

    def expect(self, link_index: int, system_id: int) -> None:
        """Vehicle ``system_id`` is expected on ``link_index``."""
        self._expected[link_index].add(system_id)

    def codec_for(self, link_index: int, addr: Addr | None) -> MavCodec:
        key = (link_index, addr or ("", 0))
        codec = self._codecs.get(key)
        if codec is None:
            codec = MavCodec(GCS_SYSTEM_ID, GCS_COMPONENT_ID)
            self._codecs[key] = codec
        return codec

    def invalid_datagrams(self) -> int:
        """Invalid frames/bytes counted by every codec."""
        return sum(c.stats.invalid for c in self._codecs.values())

    def wait(self, timeout_s: float) -> None:
        """Block until a socket is readable or ``timeout_s`` passes (no-op for memory links)."""
        if timeout_s > 0 and self._selector.get_map():
            self._selector.select(timeout_s)

    def poll(self, now_s: float) -> list[tuple[VehicleSession, Any]]:
        """Read what has arrived (bounded per link) and dispatch it.

        Returns ``(session, telemetry record)`` pairs for records the caller may log.
        """
        out: list[tuple[VehicleSession, Any]] = []
        for index, link in enumerate(self.links):
            for data, addr in link.recv(self.max_datagrams_per_link):
                self.datagrams_received += 1
                if self.on_raw is not None:
                    self.on_raw(index, data, addr, now_s)
                for msg in self.codec_for(index, addr).decode(data):
                    if self.on_frame is not None:
                        self.on_frame(bytes(msg.get_msgbuf()), now_s)
                    sysid = msg.get_srcSystem()
                    if sysid not in self._expected[index]:
                        self.unexpected_systems[(index, sysid)] += 1
                        continue
                    session = self.vehicles.get((index, sysid))
                    if session is None:
                        # First word from an expected vehicle: answer it where it spoke from.
                        session = VehicleSession(sysid, link, addr, self.codec_for(index, addr))
                        self.vehicles[(index, sysid)] = session
                    elif session.addr != addr and msg.get_type() == "HEARTBEAT":
                        session.addr = addr  # the vehicle moved (reconnect, new port)
                        session.codec = self.codec_for(index, addr)
                    rec = session.on_message(msg, now_s)
                    if rec is not None:
                        out.append((session, rec))
        return out

    def close(self) -> None:
        for link in self.links:
            link.close()
        self._selector.close()
