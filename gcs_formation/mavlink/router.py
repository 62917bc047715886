"""Many links, many vehicles: receive, decode and dispatch by (link, system id).

One :class:`MavCodec` per peer (link, remote address) so sequence numbers and partial
frames never mix between vehicles. Traffic from system ids we do not expect on a link is
counted and reported, never obeyed.

Receiving is bounded twice per :meth:`FleetRouter.poll`: at most
``max_datagrams_per_link`` from one link and ``max_datagrams_per_poll`` in all, so a
telemetry flood can delay telemetry but never the control tick that follows the poll.
Only links whose socket is readable are read (one ``epoll`` call instead of one failing
``recvfrom`` per link: a fleet on a thousand ports costs what its traffic costs).

Hot path: datagrams go through each peer's
:class:`~gcs_formation.mavlink.fastpath.PeerDecoder`, which decodes HEARTBEAT,
LOCAL_POSITION_NED and GLOBAL_POSITION_INT with ``struct`` (same acceptance and counters
as the codec) and hands the rest to pymavlink; position payloads update the sessions in
place.
"""

from __future__ import annotations

import selectors
from collections import Counter
from collections.abc import Callable
from typing import Any

from gcs_formation.mavlink.codec import MavCodec
from gcs_formation.mavlink.fastpath import (
    FAST_PATH_AVAILABLE,
    MSG_GLOBAL_POSITION_INT,
    MSG_HEARTBEAT,
    MSG_LOCAL_POSITION_NED,
    PeerDecoder,
)
from gcs_formation.mavlink.link import Link, SerialLink, TcpLink
from gcs_formation.mavlink.vehicle import (
    GCS_COMPONENT_ID,
    GCS_SYSTEM_ID,
    VehicleSession,
    global_position_record,
    local_position_record,
)

Addr = tuple[str, int]
_POSITION_TYPES = frozenset({"LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"})


def is_stream_link(link: Link) -> bool:
    """Does ``link`` carry a byte stream (TCP, serial) rather than whole-frame datagrams?

    A link may say so itself with a ``stream`` attribute; wrappers that expose the link
    they wrap as ``inner`` (the tlog tee of ``fly``) are looked through.
    """
    seen = 0
    while seen < 8:
        flag = getattr(link, "stream", None)
        if isinstance(flag, bool):
            return flag
        if isinstance(link, (TcpLink, SerialLink)):
            return True
        inner = getattr(link, "inner", None)
        if inner is None:
            return False
        link, seen = inner, seen + 1
    return False


class FleetRouter:
    """Owns the links and the vehicle sessions.

    Args:
        on_raw: optional callback ``(link_index, data, addr, now_s)`` for every datagram
            received (the GCS forwarder uses it).
        on_frame: optional callback ``(frame_bytes, now_s)`` for every valid frame received
            (the tlog uses it: one frame per record, as mavlogdump expects).
        max_datagrams_per_link: receive bound per link and poll.
        max_datagrams_per_poll: receive bound per poll over all links.
        fast_path: decode the hot messages with :mod:`~gcs_formation.mavlink.fastpath`
            (default: when ``fastcrc`` is available); False sends everything through
            pymavlink (same results, several times slower).
        position_records: also return LOCAL_POSITION_NED / GLOBAL_POSITION_INT records
            from :meth:`poll` (they are in the sessions either way).
        move_after_s: a vehicle is answered at a new address (reconnect, new port) only
            when an autopilot HEARTBEAT comes from there after its current address has been
            silent this long [s]; until then frames of an expected system id from any other
            address are dropped and counted in :attr:`foreign_address_frames` (otherwise one
            forged or replayed HEARTBEAT would redirect its setpoints, and any sender could
            feed the law positions).
        max_peers: senders whose codec/decoder state is kept; past it, the state of every
            sender that is no vehicle's address is dropped (:attr:`peer_resets`).
    """

    def __init__(
        self,
        *,
        on_raw: Callable[[int, bytes, Addr, float], None] | None = None,
        on_frame: Callable[[bytes, float], None] | None = None,
        max_datagrams_per_link: int = 256,
        max_datagrams_per_poll: int = 4096,
        fast_path: bool | None = None,
        position_records: bool = False,
        move_after_s: float = 2.0,
        max_peers: int = 4096,
    ) -> None:
        self.links: list[Link] = []
        self.vehicles: dict[tuple[int, int], VehicleSession] = {}
        self._by_link: list[dict[int, VehicleSession]] = []  # the same sessions, by sysid per link
        self._expected: dict[int, set[int]] = {}
        self._codecs: dict[tuple[int, Addr], MavCodec] = {}
        self._decoders: dict[tuple[int, Addr], PeerDecoder] = {}
        self._stream: list[bool] = []
        self._selector = selectors.DefaultSelector()
        self._unselectable: list[int] = []  # links without a file descriptor (memory)
        self._next_start = 0
        self.on_raw = on_raw
        self.on_frame = on_frame
        self.max_datagrams_per_link = max_datagrams_per_link
        self.max_datagrams_per_poll = max_datagrams_per_poll
        self.fast_path = FAST_PATH_AVAILABLE if fast_path is None else bool(fast_path and FAST_PATH_AVAILABLE)
        self.position_records = position_records
        self.unexpected_systems: Counter[tuple[int, int]] = Counter()
        self.foreign_address_frames: Counter[tuple[int, int]] = Counter()
        self.move_after_s = move_after_s
        #: per-address state kept at most for this many senders before strangers are forgotten
        self.max_peers = max_peers
        self.peer_resets = 0
        self._forgotten_invalid = 0
        self.datagrams_received = 0

    def add_link(self, link: Link) -> int:
        """Register a link; returns its index."""
        self.links.append(link)
        index = len(self.links) - 1
        self._expected[index] = set()
        self._by_link.append({})
        self._stream.append(is_stream_link(link))
        if link.fileno() >= 0:
            self._selector.register(link.fileno(), selectors.EVENT_READ, index)
        else:
            self._unselectable.append(index)
        return index

    def expect(self, link_index: int, system_id: int) -> None:
        """Vehicle ``system_id`` is expected on ``link_index``."""
        self._expected[link_index].add(system_id)

    def codec_for(self, link_index: int, addr: Addr | None) -> MavCodec:
        """The codec of the peer at ``addr`` on ``link_index`` (created on first use)."""
        key = (link_index, addr or ("", 0))
        codec = self._codecs.get(key)
        if codec is None:
            codec = MavCodec(GCS_SYSTEM_ID, GCS_COMPONENT_ID, datagram_mode=not self._stream[link_index])
            self._codecs[key] = codec
        return codec

    def _decoder_for(self, link_index: int, addr: Addr | None) -> PeerDecoder:
        key = (link_index, addr or ("", 0))
        dec = self._decoders.get(key)
        if dec is None:
            if len(self._codecs) >= self.max_peers:
                self._forget_strangers()
            dec = self._decoders[key] = PeerDecoder(self.codec_for(link_index, addr))
            dec.enabled = self.fast_path
        return dec

    def _forget_strangers(self) -> None:
        """Drop the per-address state of every sender that is not a vehicle's address (a
        flood from spoofed source ports would otherwise grow it without bound; ~4 KB each),
        keeping their invalid-input counts."""
        keep = {(i, s.addr or ("", 0)) for (i, _), s in self.vehicles.items()}
        for key in [k for k in self._codecs if k not in keep]:
            self._forgotten_invalid += self._codecs.pop(key).stats.invalid
            self._decoders.pop(key, None)
        self.peer_resets += 1

    def invalid_datagrams(self) -> int:
        """Invalid frames/bytes counted by every codec (also those of forgotten senders)."""
        return self._forgotten_invalid + sum(c.stats.invalid for c in self._codecs.values())

    def wait(self, timeout_s: float) -> None:
        """Block until a socket is readable or ``timeout_s`` passes (no-op for memory links)."""
        if timeout_s > 0 and self._selector.get_map():
            self._selector.select(timeout_s)

    def _ready_links(self) -> list[int]:
        """Indices of the links worth reading now, rotated for fairness."""
        ready = list(self._unselectable)
        if self._selector.get_map():
            ready += [key.data for key, _ in self._selector.select(0)]
        if len(ready) > 1:
            k = self._next_start % len(ready)
            self._next_start += 1
            ready = ready[k:] + ready[:k]
        return ready

    def poll(
        self, now_s: float, clock: Callable[[], float] | None = None
    ) -> list[tuple[VehicleSession, Any]]:
        """Read what has arrived (bounded per link and per poll) and dispatch it.

        ``now_s`` is the receive time given to what was read; with ``clock`` it is read
        again after the reads instead: a report sent between the caller's clock read and
        ours would otherwise be received "before" its own ``time_boot_ms`` by a clock that
        moves in the sender's steps (the shared simulated clock), and :class:`BootClock`'s
        running minimum would keep that too-small offset.

        Returns ``(session, telemetry record)`` pairs for the records the caller may log:
        heartbeats, acks, status texts, home positions. Position telemetry only updates
        the sessions (unless ``position_records``).
        """
        out: list[tuple[VehicleSession, Any]] = []
        budget = self.max_datagrams_per_poll
        per_link = self.max_datagrams_per_link
        links = self.links
        batches: list[tuple[int, list[tuple[bytes, Addr]]]] = []
        for index in self._ready_links():
            if budget <= 0:
                break
            batch = links[index].recv(min(per_link, budget))
            if not batch:
                continue
            budget -= len(batch)
            batches.append((index, batch))
        if batches and clock is not None:
            now_s = clock()
        for index, batch in batches:
            self._dispatch(index, batch, now_s, out)
        return out

    def _dispatch(
        self, index: int, batch: list[tuple[bytes, Addr]], now_s: float, out: list[tuple[VehicleSession, Any]]
    ) -> None:
        self.datagrams_received += len(batch)
        on_raw, on_frame = self.on_raw, self.on_frame
        expected = self._expected[index]
        by_sysid = self._by_link[index]
        decoders = self._decoders
        positions = self.position_records
        for data, addr in batch:
            if on_raw is not None:
                on_raw(index, data, addr, now_s)
            dec = decoders.get((index, addr))
            if dec is None:
                dec = self._decoder_for(index, addr)
            for item in dec.decode(data):
                if item.__class__ is tuple:  # a fast-path frame
                    msg_id, sysid, compid, fields, start, end = item
                    if on_frame is not None:
                        on_frame(data[start:end], now_s)
                    if sysid not in expected:
                        self.unexpected_systems[(index, sysid)] += 1
                        continue
                    session = by_sysid.get(sysid)
                    if session is None:
                        session = self._new_session(index, sysid, addr)
                    elif session.addr != addr and not (
                        msg_id == MSG_HEARTBEAT
                        and compid == 1
                        and self._may_move(session, index, addr, now_s)
                    ):
                        self.foreign_address_frames[(index, sysid)] += 1
                        continue
                    if msg_id == MSG_LOCAL_POSITION_NED:
                        session.on_local_position_ned(fields, now_s)
                        if positions:
                            out.append((session, local_position_record(sysid, fields)))
                    elif msg_id == MSG_GLOBAL_POSITION_INT:
                        session.on_global_position_int(fields, now_s)
                        if positions:
                            out.append((session, global_position_record(sysid, fields)))
                    elif msg_id == MSG_HEARTBEAT:
                        out.append((session, session.on_heartbeat(compid, fields, now_s)))
                    continue
                msg = item
                if on_frame is not None:
                    on_frame(bytes(msg.get_msgbuf()), now_s)
                sysid = msg.get_srcSystem()
                if sysid not in expected:
                    self.unexpected_systems[(index, sysid)] += 1
                    continue
                session = by_sysid.get(sysid)
                if session is None:
                    session = self._new_session(index, sysid, addr)
                elif session.addr != addr and not (
                    msg.get_type() == "HEARTBEAT"
                    and msg.get_srcComponent() == 1
                    and self._may_move(session, index, addr, now_s)
                ):
                    self.foreign_address_frames[(index, sysid)] += 1
                    continue
                rec = session.on_message(msg, now_s)
                if rec is not None and (positions or msg.get_type() not in _POSITION_TYPES):
                    out.append((session, rec))

    def _new_session(self, index: int, sysid: int, addr: Addr) -> VehicleSession:
        # First word from an expected vehicle: answer it where it spoke from.
        session = VehicleSession(sysid, self.links[index], addr, self.codec_for(index, addr))
        session.fast_path = self.fast_path
        self.vehicles[(index, sysid)] = session
        self._by_link[index][sysid] = session
        return session

    def _may_move(self, session: VehicleSession, index: int, addr: Addr, now_s: float) -> bool:
        """An autopilot HEARTBEAT from ``addr``: move the session there if its current
        address has been silent for ``move_after_s`` (every frame the session has taken
        came from that address, so its newest receive time says when it last spoke)."""
        last_s = max(session.heartbeat_at_s, session.local_at_s, session.global_at_s)
        if now_s - last_s < self.move_after_s:
            return False
        session.addr = addr
        session.codec = self.codec_for(index, addr)
        return True

    def close(self) -> None:
        for link in self.links:
            link.close()
        self._selector.close()
