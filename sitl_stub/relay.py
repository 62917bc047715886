"""A lossy UDP relay between a real autopilot SITL and a GCS.

A real ArduCopter or PX4 SITL binary cannot be given :class:`~sitl_stub.faults.LinkFaults`
like the stub's vehicles, so this relay sits on its link instead and applies them from the
very first datagram. For each *pair*:

* the **vehicle-side** socket is bound on ``bind_host:vehicle_port`` (0 = ephemeral), the port
  the autopilot sends to (ArduPilot ``--serial0 udpclient:127.0.0.1:PORT``; PX4 sends from its
  fixed port 14580+i to 14540+i, so bind 14540+i). What arrives there goes, direction
  ``down``, out of the GCS-side socket to ``gcs_addr``;
* the **GCS-side** socket is bound on an ephemeral port of ``bind_host``. The GCS (listening
  with ``udpin:127.0.0.1:GCSPORT``) answers the address it heard from, i.e. this socket; what
  arrives there goes, direction ``up``, out of the vehicle-side socket to the address the
  vehicle last sent from. Until the vehicle has spoken that is nowhere: such datagrams are
  counted as ``dropped_no_peer``. Sending from the vehicle-side socket matters: ArduPilot's
  ``udpclient`` connects its socket and would ignore replies from any other port.

Each pair has its own :class:`~sitl_stub.faults.FaultInjector` seeded with
``(seed, pair_index + 1)``, so a run is reproducible: the same sequence of received
datagrams gets the same drops and delays. The injector's one RNG serves both directions,
so with traffic both ways the decisions depend on how the two streams interleave in time.
Delays are wall seconds; blackout windows and ``die_at_s`` are wall seconds since
:meth:`LossyRelay.start`. Delayed datagrams wait in a heap, and one thread serves all pairs
with a :mod:`selectors` loop whose timeout is the next due time (``select()``, whose timeout
has microsecond resolution, while the descriptors allow), so a datagram leaves within a
fraction of a millisecond of its due time on an idle machine.

Command line::

    python -m sitl_stub.relay --pair 5760:127.0.0.1:14550 --loss 0.3 --latency 0.2 --seed 7

prints ``RELAY {json}`` (the bound ports), relays until SIGINT/SIGTERM, then prints
``STATS {json}`` (the counters) and exits 0. Bad arguments: one line ``relay: error: ...``
on stderr, exit 2.
"""

from __future__ import annotations

import argparse
import contextlib
import heapq
import itertools
import json
import math
import selectors
import signal
import socket
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from types import TracebackType
from typing import Any, NoReturn

from gcs_formation.errors import FormationError
from sitl_stub.faults import FaultInjector, LinkFaults

DIRECTIONS = ("up", "down")
_MAX_DATAGRAM = 65535
_DRAIN_BATCH = 256  # datagrams read per socket per wake-up, so due sends are not starved
_FD_SETSIZE = 1024  # select()'s limit on Linux and macOS
_SOCKET_BUFFER = 1 << 20  # bytes; bursts at telemetry rates must not overflow the kernel's default


@dataclass(frozen=True)
class RelayPair:
    """One link: the vehicle-side port to bind (0 = ephemeral) and the GCS address to send to."""

    vehicle_port: int
    gcs_addr: tuple[str, int]

    def __post_init__(self) -> None:
        if not 0 <= self.vehicle_port <= 65535:
            raise ValueError(f"vehicle port must be 0..65535, got {self.vehicle_port}")
        host, port = self.gcs_addr
        if not host or not 1 <= port <= 65535:
            raise ValueError(f"GCS address must be HOST:PORT with PORT 1..65535, got {host}:{port}")

    @classmethod
    def parse(cls, text: str) -> RelayPair:
        """``VEHICLE_PORT:GCS_HOST:GCS_PORT``, e.g. ``5760:127.0.0.1:14550``."""
        vport, sep, rest = text.partition(":")
        host, sep2, gport = rest.rpartition(":")
        if not (sep and sep2 and host and vport.isdigit() and gport.isdigit()):
            raise ValueError(f"expected VEHICLE_PORT:GCS_HOST:GCS_PORT, got {text!r}")
        return cls(int(vport), (host, int(gport)))


@dataclass
class DirectionCounters:
    """Datagram counts of one direction of one pair.

    ``received``: read from the socket; ``dropped``: lost by the fault model (loss, blackout,
    dead link); ``duplicated``: delivered twice by it; ``delivered``: sent on (a duplicate
    counts twice); ``dropped_no_peer``: due upwards before the vehicle had ever spoken;
    ``send_errors``: refused by the kernel (full buffer, unreachable).
    """

    received: int = 0
    delivered: int = 0
    dropped: int = 0
    duplicated: int = 0
    dropped_no_peer: int = 0
    send_errors: int = 0


class _Link:
    """Sockets, peer, fault model and counters of one pair (peer and counters under the relay's lock)."""

    def __init__(self, index: int, pair: RelayPair, faults: LinkFaults, seed: int, bind_host: str) -> None:
        self.index = index
        self.pair = pair
        # resolve once: sendto() with a host name would resolve on every datagram
        try:
            infos = socket.getaddrinfo(pair.gcs_addr[0], pair.gcs_addr[1], socket.AF_INET, socket.SOCK_DGRAM)
        except socket.gaierror as exc:
            raise ValueError(f"cannot resolve GCS host {pair.gcs_addr[0]!r}: {exc.strerror}") from None
        self.gcs_addr: tuple[str, int] = infos[0][4][:2]
        self.injector = FaultInjector(faults, seed, index + 1)
        self.counters = {d: DirectionCounters() for d in DIRECTIONS}
        self.vehicle_peer: tuple[str, int] | None = None
        self.vsock = _udp_socket(bind_host, pair.vehicle_port)
        try:
            self.gsock = _udp_socket(bind_host, 0)
        except OSError:
            self.vsock.close()
            raise
        # kept, so the addresses can still be reported after the sockets are closed
        self.vehicle_side: tuple[str, int] = self.vsock.getsockname()[:2]
        self.gcs_side: tuple[str, int] = self.gsock.getsockname()[:2]

    def close(self) -> None:
        self.vsock.close()
        self.gsock.close()


def _udp_socket(host: str, port: int) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for opt in (socket.SO_RCVBUF, socket.SO_SNDBUF):
            # a smaller buffer still works, it only overflows sooner
            with contextlib.suppress(OSError):
                s.setsockopt(socket.SOL_SOCKET, opt, _SOCKET_BUFFER)
        s.bind((host, port))
        s.setblocking(False)
    except OSError as exc:
        s.close()
        raise OSError(exc.errno, f"cannot bind UDP {host}:{port}: {exc.strerror}") from None
    return s


def _fmt(addr: tuple[str, int] | None) -> str | None:
    return None if addr is None else f"{addr[0]}:{addr[1]}"


class LossyRelay:
    """UDP relay applying :class:`LinkFaults` per pair, in wall time, from the first datagram.

    ``pairs``: :class:`RelayPair` or ``(vehicle_port, (gcs_host, gcs_port))`` tuples.
    ``faults``: one :class:`LinkFaults` for every pair, one per pair, or None (a clean link);
    its probabilities are per datagram in [0, 1], latency and jitter in seconds.
    ``seed``: pair ``i`` draws from ``FaultInjector(faults_i, seed, i + 1)``.
    ``bind_host``: address both sockets of every pair bind.

    The sockets are bound here (so :attr:`ports` is known and a port in use raises
    :class:`OSError` at once); :meth:`start` starts the relay thread, :meth:`stop` joins it and
    closes everything. Datagrams still in flight at :meth:`stop` are discarded.
    """

    def __init__(
        self,
        pairs: Sequence[RelayPair | tuple[int, tuple[str, int]]],
        faults: LinkFaults | Sequence[LinkFaults] | None = None,
        *,
        seed: int = 0,
        bind_host: str = "127.0.0.1",
    ) -> None:
        specs = [p if isinstance(p, RelayPair) else RelayPair(p[0], (p[1][0], p[1][1])) for p in pairs]
        if not specs:
            raise ValueError("a relay needs at least one pair")
        if faults is None or isinstance(faults, LinkFaults):
            per_pair = [faults or LinkFaults()] * len(specs)
        else:
            per_pair = list(faults)
            if len(per_pair) != len(specs):
                raise ValueError(f"{len(specs)} pairs but {len(per_pair)} LinkFaults")
        self.seed = seed
        self._links: list[_Link] = []
        try:
            for i, (spec, f) in enumerate(zip(specs, per_pair, strict=True)):
                self._links.append(_Link(i, spec, f, seed, bind_host))
            self._wake_r, self._wake_w = socket.socketpair()
        except BaseException:
            for link in self._links:
                link.close()
            raise
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._lock = threading.Lock()  # counters and peers: written by the relay thread, read by callers
        self._heap: list[tuple[float, int, int, str, bytes]] = []  # (due, seq, pair, direction, data)
        self._seq = itertools.count()  # ties on due time keep arrival order
        self._t0 = 0.0
        self._thread: threading.Thread | None = None
        self._stopping = False
        self._closed = False
        self.error: BaseException | None = None  # what ended the relay thread, if anything did
        #: (pair, direction) dropping everything now; replaced whole, read by the relay thread
        self._cut: frozenset[tuple[int, str]] = frozenset()

    # ------------------------------------------------------------------ public API

    @property
    def ports(self) -> list[int]:
        """The vehicle-side ports actually bound, one per pair (the autopilots' targets)."""
        return [link.vehicle_side[1] for link in self._links]

    @property
    def gcs_side_ports(self) -> list[int]:
        """The GCS-side ports, one per pair (where the GCS's replies must arrive)."""
        return [link.gcs_side[1] for link in self._links]

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    @property
    def pending(self) -> int:
        """Datagrams delayed and not yet sent."""
        with self._lock:
            return len(self._heap)

    def start(self) -> LossyRelay:
        """Start the relay thread; wall time for blackouts counts from here."""
        if self._thread is not None or self._closed:
            raise RuntimeError("a LossyRelay can be started once")
        self._t0 = time.monotonic()
        self._thread = threading.Thread(target=self._run, name="lossy-relay", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop and join the relay thread, close every socket. Idempotent."""
        if self._closed:
            return
        self._stopping = True
        with contextlib.suppress(OSError):  # the wake-up socket is full: the thread is awake anyway
            self._wake_w.send(b"x")
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join()
        self._closed = True
        for link in self._links:
            link.close()
        self._wake_r.close()
        self._wake_w.close()

    close = stop

    def __enter__(self) -> LossyRelay:
        if self._thread is None:
            self.start()
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.stop()

    def cut(self, pair: int, direction: str, cut: bool = True) -> None:
        """Drop everything on ``pair`` in ``direction`` (up, down or both) from now until
        called again with ``cut=False``: a blackout a caller times itself (counted as dropped)."""
        directions = DIRECTIONS if direction == "both" else (direction,)
        if pair not in range(len(self._links)) or not set(directions) <= set(DIRECTIONS):
            raise ValueError(f"no pair {pair} or direction {direction!r} (up, down, both)")
        keys = {(pair, d) for d in directions}
        self._cut = self._cut | keys if cut else self._cut - keys

    def counters(self, pair: int, direction: str) -> DirectionCounters:
        """A snapshot of the counters of pair ``pair`` (0-based), direction ``up`` or ``down``."""
        with self._lock:
            return DirectionCounters(**asdict(self._links[pair].counters[direction]))

    def stats(self) -> list[dict[str, Any]]:
        """Per pair: its addresses and ``up``/``down`` counters, JSON-ready."""
        with self._lock:
            return [
                {
                    "pair": link.index,
                    "vehicle_port": link.vehicle_side[1],
                    "gcs": _fmt(link.gcs_addr),
                    "vehicle_peer": _fmt(link.vehicle_peer),
                    **{d: asdict(link.counters[d]) for d in DIRECTIONS},
                }
                for link in self._links
            ]

    def describe(self) -> list[dict[str, Any]]:
        """Per pair: the bound vehicle-side and GCS-side addresses and the GCS address."""
        return [
            {
                "pair": link.index,
                "vehicle": _fmt(link.vehicle_side),
                "gcs_side": _fmt(link.gcs_side),
                "gcs": _fmt(link.gcs_addr),
            }
            for link in self._links
        ]

    # ------------------------------------------------------------------ relay thread

    def _run(self) -> None:
        sel = self._selector()
        try:
            sel.register(self._wake_r, selectors.EVENT_READ, None)
            for link in self._links:
                sel.register(link.vsock, selectors.EVENT_READ, (link, "down"))
                sel.register(link.gsock, selectors.EVENT_READ, (link, "up"))
            while not self._stopping:
                now = self._flush()
                # sleep exactly until the next due datagram (or a new arrival), not a fixed tick
                timeout = max(0.0, self._heap[0][0] - now) if self._heap else None
                for key, _ in sel.select(timeout):
                    if key.data is None:
                        self._drain_wake()
                    else:
                        self._receive(*key.data)
        except BaseException as exc:  # keep it for the caller; a daemon thread's traceback is lost
            self.error = exc
        finally:
            sel.close()

    def _selector(self) -> selectors.BaseSelector:
        # select() takes its timeout in microseconds, epoll/poll round it up to a whole
        # millisecond (~0.8 ms late on average); select() only handles descriptors < FD_SETSIZE
        fds = [self._wake_r.fileno()] + [s.fileno() for link in self._links for s in (link.vsock, link.gsock)]
        if max(fds) < _FD_SETSIZE:
            return selectors.SelectSelector()
        return selectors.DefaultSelector()

    def _drain_wake(self) -> None:
        try:
            while self._wake_r.recv(64):
                pass
        except OSError:
            pass

    def _receive(self, link: _Link, direction: str) -> None:
        sock = link.vsock if direction == "down" else link.gsock
        for _ in range(_DRAIN_BATCH):
            try:
                data, addr = sock.recvfrom(_MAX_DATAGRAM)
            except BlockingIOError:
                return
            except OSError:
                continue  # a queued ICMP error (port unreachable) surfaces here on some systems
            now = time.monotonic()
            delays = link.injector.delays(direction, now - self._t0)
            if (link.index, direction) in self._cut:
                delays = []
            with self._lock:
                c = link.counters[direction]
                c.received += 1
                if direction == "down":
                    link.vehicle_peer = addr[:2]  # the vehicle heard, whatever the fault model does
                if not delays:
                    c.dropped += 1
                elif len(delays) > 1:
                    c.duplicated += 1
                for d in delays:
                    heapq.heappush(self._heap, (now + d, next(self._seq), link.index, direction, data))

    def _flush(self) -> float:
        """Send every datagram that is due; returns the time [s, monotonic] it checked against."""
        while True:
            now = time.monotonic()
            with self._lock:
                if not self._heap or self._heap[0][0] > now:
                    return now
                _, _, index, direction, data = heapq.heappop(self._heap)
                link = self._links[index]
                c = link.counters[direction]
                if direction == "down":
                    sock, dest = link.gsock, link.gcs_addr
                else:
                    # the vehicle's address at delivery time: it may have restarted meanwhile
                    sock, dest = link.vsock, link.vehicle_peer
                    if dest is None:
                        c.dropped_no_peer += 1
                        continue
                try:
                    sock.sendto(data, dest)
                    c.delivered += 1
                except OSError:
                    c.send_errors += 1


# ---------------------------------------------------------------------- command line


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        # one line, no usage block: scripts grep for it
        self.exit(2, f"relay: error: {message}\n")


def _pair(text: str) -> RelayPair:
    try:
        return RelayPair.parse(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _finite(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return v


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="relay", description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--pair",
        action="append",
        type=_pair,
        required=True,
        metavar="VEHICLE_PORT:GCS_HOST:GCS_PORT",
        help="bind VEHICLE_PORT (0 = ephemeral) for the autopilot, relay to the GCS (repeatable)",
    )
    p.add_argument("--loss", type=_finite, default=0.0, metavar="P", help="loss probability, both ways")
    p.add_argument("--loss-up", type=_finite, default=None, metavar="P", help="GCS->vehicle loss probability")
    p.add_argument(
        "--loss-down", type=_finite, default=None, metavar="P", help="vehicle->GCS loss probability"
    )
    p.add_argument("--latency", type=_finite, default=0.0, metavar="S", help="one-way delay [s]")
    p.add_argument("--jitter", type=_finite, default=0.0, metavar="S", help="extra uniform delay in [0, S] s")
    p.add_argument("--seed", type=int, default=0, help="seed of the fault model")
    return p


def faults_from_args(args: argparse.Namespace) -> LinkFaults:
    """The one :class:`LinkFaults` every pair gets; raises FormationError when out of range."""
    return LinkFaults(
        loss_up=args.loss if args.loss_up is None else args.loss_up,
        loss_down=args.loss if args.loss_down is None else args.loss_down,
        latency_s=args.latency,
        jitter_s=args.jitter,
    )


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        faults = faults_from_args(args)
        relay = LossyRelay(args.pair, faults, seed=args.seed)
    except (FormationError, ValueError) as exc:
        parser.error(str(exc))
    except OSError as exc:
        parser.error(exc.strerror or str(exc))  # without the "[Errno N]" prefix
    done = threading.Event()

    def _stop(signum: int, frame: object) -> None:
        done.set()

    # before the RELAY line: whoever reads it may signal at once
    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    try:
        relay.start()
        info = {"ports": relay.ports, "pairs": relay.describe(), "seed": args.seed, "faults": asdict(faults)}
        print("RELAY " + json.dumps(info), flush=True)
        # a bounded wait, so the signal handler runs promptly on every platform
        while not done.wait(0.5) and relay.running:
            pass
    finally:
        relay.stop()
    print("STATS " + json.dumps({"pairs": relay.stats()}), flush=True)
    if relay.error is not None:
        print(f"relay: error: relay thread failed: {relay.error!r}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
