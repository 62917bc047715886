"""Transports: a tiny link protocol, UDP/TCP/serial implementations and an in-memory pair.

A :class:`Link` moves opaque datagrams (bytes that hold whole MAVLink frames):

* ``send(data, addr=None)``: send one datagram, to ``addr`` or to the link's default peer;
* ``recv(max_datagrams)``: non-blocking, returns at most ``max_datagrams`` ``(data, addr)``
  pairs that have arrived. The bound keeps one busy peer from starving the others inside a
  single event-loop iteration;
* ``close()``; and ``fileno()`` for ``selectors`` / ``loop.add_reader`` (-1 for memory).

Connection strings follow MAVProxy's habit (:func:`parse_connection_string`):
``udpin:HOST:PORT`` (listen; replies go to the last sender), ``udpout:HOST:PORT`` (send to),
``tcp:HOST:PORT`` (TCP client), ``DEVICE,BAUD`` or ``serial:DEVICE:BAUD`` (needs pyserial).
MAVSDK's URLs name the same links: ``udpin://HOST:PORT``, ``udpout://HOST:PORT``,
``tcpout://HOST:PORT`` (or ``tcp://``), ``serial://DEVICE:BAUD``, and MAVSDK 1.x's
``udp://HOST:PORT`` (listen). An empty HOST binds 127.0.0.1: nothing listens on other
interfaces unless asked.

:func:`memory_link_pair` joins two endpoints through a queue with configurable loss,
latency and jitter driven by a :class:`ManualClock`, for deterministic tests.
"""

from __future__ import annotations

import heapq
import random
import select
import socket
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from gcs_formation.errors import LinkError

__all__ = [
    "DEFAULT_RCVBUF_BYTES",
    "ConnectionSpec",
    "Link",
    "ManualClock",
    "MemoryLink",
    "SerialLink",
    "TcpLink",
    "UdpLink",
    "memory_link_pair",
    "open_link",
    "parse_connection_string",
]

Addr = tuple[str, int]
DEFAULT_RCVBUF_BYTES = 4 * 1024 * 1024  # why: bursts of 500 vehicles' streams overflow 208 kB
_MAX_DATAGRAM = 65535


@runtime_checkable
class Link(Protocol):
    """What the codec layer needs from a transport."""

    def send(self, data: bytes, addr: Addr | None = None) -> None: ...
    def recv(self, max_datagrams: int = 64) -> list[tuple[bytes, Addr]]: ...
    def close(self) -> None: ...
    def fileno(self) -> int: ...


# --------------------------------------------------------------------------- parsing


@dataclass(frozen=True)
class ConnectionSpec:
    """A parsed connection string. ``kind`` is udpin, udpout, tcp or serial."""

    kind: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0

    def __str__(self) -> str:
        if self.kind == "serial":
            return f"{self.device},{self.baud}"
        return f"{self.kind}:{self.host}:{self.port}"


_ACCEPTED = (
    "expected udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, serial:DEVICE:BAUD or DEVICE,BAUD "
    "(MAVSDK-style: udpin://HOST:PORT, udpout://HOST:PORT, tcpout://HOST:PORT, serial://DEVICE:BAUD)"
)
# MAVSDK URL scheme -> kind; udp:// is MAVSDK 1.x's listening form.
_URL_KINDS = {"udpin": "udpin", "udp": "udpin", "udpout": "udpout", "tcpout": "tcp", "tcp": "tcp"}


def _host_port(text: str, kind: str, original: str, expected: str = "expected HOST:PORT") -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit() or any(c in host for c in ":/ "):
        raise LinkError(f"bad connection string {original!r}: {expected}")
    low = 0 if kind == "udpin" else 1  # udpin port 0 = any free port; nothing listens on port 0
    if not low <= int(port) <= 65535:
        raise LinkError(f"bad connection string {original!r}: port {int(port)} is not in {low}..65535")
    return host or "127.0.0.1", int(port)


def _serial(text: str, original: str, expected: str = "expected serial:DEVICE:BAUD") -> ConnectionSpec:
    dev, _, baud = text.rpartition(":")
    if not dev or not baud.isdigit():
        raise LinkError(f"bad connection string {original!r}: {expected}")
    return ConnectionSpec("serial", device=dev, baud=int(baud))


def _parse_url(s: str, original: str) -> ConnectionSpec:
    scheme, _, rest = s.partition("://")
    scheme = scheme.lower()
    if scheme == "serial":
        return _serial(rest, original, _ACCEPTED)
    if scheme not in _URL_KINDS:
        raise LinkError(f"bad connection string {original!r}: {_ACCEPTED}")
    kind = _URL_KINDS[scheme]
    return ConnectionSpec(kind, *_host_port(rest, kind, original, _ACCEPTED))


def parse_connection_string(text: str) -> ConnectionSpec:
    """Parse a MAVProxy connection string or a MAVSDK URL (module docstring).

    Raises:
        LinkError: the string is not one of those forms, or its port is out of range.
    """
    s = text.strip()
    if "://" in s:
        return _parse_url(s, text)
    low = s.lower()
    for prefix, kind in (("udpin:", "udpin"), ("udpout:", "udpout"), ("udp:", "udpin"), ("tcp:", "tcp")):
        if low.startswith(prefix):
            return ConnectionSpec(kind, *_host_port(s[len(prefix) :], kind, text))
    if low.startswith("serial:"):
        return _serial(s[len("serial:") :], text)
    if "," in s:
        dev, _, baud = s.rpartition(",")
        if dev and baud.strip().isdigit():
            return ConnectionSpec("serial", device=dev.strip(), baud=int(baud))
    raise LinkError(f"bad connection string {text!r}: {_ACCEPTED}")


def open_link(spec: str | ConnectionSpec, *, rcvbuf_bytes: int = DEFAULT_RCVBUF_BYTES) -> Link:
    """Open the link a connection string names."""
    if isinstance(spec, str):
        spec = parse_connection_string(spec)
    if spec.kind == "udpin":
        return UdpLink((spec.host, spec.port), rcvbuf_bytes=rcvbuf_bytes)
    if spec.kind == "udpout":
        loopback = spec.host.startswith("127.") or spec.host == "localhost"
        return UdpLink(
            ("127.0.0.1" if loopback else "0.0.0.0", 0),
            remote=(spec.host, spec.port),
            rcvbuf_bytes=rcvbuf_bytes,
        )
    if spec.kind == "tcp":
        return TcpLink((spec.host, spec.port))
    return SerialLink(spec.device, spec.baud)


# --------------------------------------------------------------------------- UDP


class UdpLink:
    """Non-blocking UDP socket.

    Args:
        bind: local address; port 0 picks a free port (see :attr:`local_addr`).
        remote: default destination of :meth:`send`. Without it the link learns the
            destination from the last datagram received (``udpin`` behaviour).
        rcvbuf_bytes: requested SO_RCVBUF (the kernel may cap it at ``rmem_max``).
    """

    def __init__(
        self,
        bind: Addr = ("127.0.0.1", 0),
        remote: Addr | None = None,
        *,
        rcvbuf_bytes: int = DEFAULT_RCVBUF_BYTES,
    ) -> None:
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf_bytes)
            self._sock.bind(bind)
        except OSError as exc:
            self._sock.close()
            raise LinkError(f"cannot bind UDP {bind[0]}:{bind[1]}: {exc}") from exc
        self._sock.setblocking(False)
        self.remote: Addr | None = remote
        self._learn_remote = remote is None
        self.send_errors = 0

    @property
    def local_addr(self) -> Addr:
        return self._sock.getsockname()

    @property
    def rcvbuf_bytes(self) -> int:
        """SO_RCVBUF the kernel granted (Linux reports twice the usable size)."""
        return int(self._sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF))

    def fileno(self) -> int:
        return self._sock.fileno()

    def send(self, data: bytes, addr: Addr | None = None) -> None:
        dest = addr or self.remote
        if dest is None:
            return  # udpin before anyone spoke to us: nowhere to send yet
        try:
            self._sock.sendto(data, dest)
        except OSError:
            # why: a full send buffer or ICMP port-unreachable must not kill a real-time loop
            self.send_errors += 1

    def recv(self, max_datagrams: int = 64) -> list[tuple[bytes, Addr]]:
        out: list[tuple[bytes, Addr]] = []
        sock = self._sock
        for _ in range(max_datagrams):
            try:
                data, addr = sock.recvfrom(_MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # e.g. ECONNREFUSED from an earlier send: skip and go on
                continue
            out.append((data, addr))
        if out and self._learn_remote:
            self.remote = out[-1][1]
        return out

    def wait(self, timeout_s: float) -> bool:
        """Block until a datagram is readable or ``timeout_s`` passes (wall time)."""
        r, _, _ = select.select([self._sock], [], [], max(0.0, timeout_s))
        return bool(r)

    def close(self) -> None:
        self._sock.close()


# --------------------------------------------------------------------------- streams


class TcpLink:
    """TCP client; each :meth:`recv` item is a chunk of the byte stream (decode in stream mode)."""

    def __init__(self, remote: Addr, timeout_s: float = 5.0) -> None:
        try:
            self._sock = socket.create_connection(remote, timeout=timeout_s)
        except OSError as exc:
            raise LinkError(f"cannot connect TCP {remote[0]}:{remote[1]}: {exc}") from exc
        self._sock.setblocking(False)
        self.remote = remote

    def fileno(self) -> int:
        return self._sock.fileno()

    def send(self, data: bytes, addr: Addr | None = None) -> None:
        try:
            self._sock.sendall(data)
        except OSError as exc:
            raise LinkError(f"TCP send failed: {exc}") from exc

    def recv(self, max_datagrams: int = 64) -> list[tuple[bytes, Addr]]:
        out: list[tuple[bytes, Addr]] = []
        for _ in range(max_datagrams):
            try:
                data = self._sock.recv(_MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                break
            if not data:
                raise LinkError("TCP peer closed the connection")
            out.append((data, self.remote))
        return out

    def close(self) -> None:
        self._sock.close()


class SerialLink:
    """Serial port via pyserial (optional dependency); chunks of a byte stream."""

    def __init__(self, device: str, baud: int) -> None:
        try:
            import serial  # type: ignore[import-untyped]
        except ImportError as exc:
            raise LinkError("serial links need pyserial: pip install pyserial") from exc
        try:
            self._port = serial.Serial(device, baud, timeout=0)
        except Exception as exc:
            raise LinkError(f"cannot open serial {device} at {baud} baud: {exc}") from exc
        self.remote: Addr = (device, baud)

    def fileno(self) -> int:
        return int(self._port.fileno())

    def send(self, data: bytes, addr: Addr | None = None) -> None:
        self._port.write(data)

    def recv(self, max_datagrams: int = 64) -> list[tuple[bytes, Addr]]:
        data = self._port.read(self._port.in_waiting or 1)
        return [(bytes(data), self.remote)] if data else []

    def close(self) -> None:
        self._port.close()


# --------------------------------------------------------------------------- in memory


class ManualClock:
    """A clock that only moves when told to; times in seconds."""

    def __init__(self, start_s: float = 0.0) -> None:
        self._now_s = float(start_s)

    def now(self) -> float:
        return self._now_s

    def advance(self, dt_s: float) -> None:
        if dt_s < 0:
            raise ValueError("a clock does not go backwards")
        self._now_s += dt_s

    def set(self, t_s: float) -> None:
        if t_s < self._now_s:
            raise ValueError("a clock does not go backwards")
        self._now_s = float(t_s)


class MemoryLink:
    """One endpoint of :func:`memory_link_pair`. ``send`` queues into the peer's inbox."""

    def __init__(
        self,
        name: str,
        clock: ManualClock,
        rng: random.Random,
        loss: float,
        latency_s: float,
        jitter_s: float,
    ) -> None:
        self.name = name
        self.addr: Addr = ("mem:" + name, 0)
        self._clock = clock
        self._rng = rng
        self.loss = loss
        self.latency_s = latency_s
        self.jitter_s = jitter_s
        self._inbox: list[tuple[float, int, bytes, Addr]] = []
        self._seq = 0
        self.peer: MemoryLink | None = None
        self.closed = False
        self.sent = 0
        self.dropped = 0

    def fileno(self) -> int:
        return -1

    def send(self, data: bytes, addr: Addr | None = None) -> None:
        peer = self.peer
        if self.closed or peer is None or peer.closed:
            return
        self.sent += 1
        if self.loss > 0 and self._rng.random() < self.loss:
            self.dropped += 1
            return
        delay = self.latency_s
        if self.jitter_s > 0:
            delay += self._rng.uniform(0.0, self.jitter_s)
        peer._seq += 1
        heapq.heappush(peer._inbox, (self._clock.now() + delay, peer._seq, bytes(data), self.addr))

    def pending(self) -> int:
        """Datagrams queued for this endpoint, delivered or not yet."""
        return len(self._inbox)

    def recv(self, max_datagrams: int = 64) -> list[tuple[bytes, Addr]]:
        out: list[tuple[bytes, Addr]] = []
        now = self._clock.now()
        inbox = self._inbox
        while inbox and inbox[0][0] <= now + 1e-12 and len(out) < max_datagrams:
            _, _, data, addr = heapq.heappop(inbox)
            out.append((data, addr))
        return out

    def close(self) -> None:
        self.closed = True


def memory_link_pair(
    clock: ManualClock,
    *,
    loss: float = 0.0,
    latency_s: float = 0.0,
    jitter_s: float = 0.0,
    seed: int = 0,
    names: tuple[str, str] = ("a", "b"),
) -> tuple[MemoryLink, MemoryLink]:
    """Two connected in-memory endpoints; loss/latency/jitter apply in both directions.

    Jitter is uniform in [0, jitter_s] added to ``latency_s``, so packets can reorder.
    Deterministic for a given ``seed`` and sequence of calls.
    """
    rng = random.Random(seed)
    a = MemoryLink(names[0], clock, rng, loss, latency_s, jitter_s)
    b = MemoryLink(names[1], clock, rng, loss, latency_s, jitter_s)
    a.peer, b.peer = b, a
    return a, b
