"""LossyRelay: a UDP relay applying LinkFaults in wall time between an autopilot and a GCS.

Plain UDP sockets play the two ends: the "vehicle" sends to the relay's vehicle-side port
(as ArduPilot's ``udpclient`` does), the "GCS" receives and answers the address it heard from
(as a ``udpin`` GCS does). Every socket binds 127.0.0.1 and is closed; every wait has a deadline.
"""

from __future__ import annotations

import json
import os
import queue
import signal
import socket
import statistics
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator

import pytest

from sitl_stub.faults import FaultInjector, LinkFaults
from sitl_stub.relay import LossyRelay, RelayPair

pytestmark = pytest.mark.network

HOST = "127.0.0.1"
_TICK = threading.Event()  # never set: its wait(timeout) is a bounded pause inside deadline loops


@pytest.fixture
def udp() -> Iterator[Callable[[], socket.socket]]:
    """A factory of UDP sockets bound on 127.0.0.1 (ephemeral), all closed at teardown."""
    made: list[socket.socket] = []

    def make() -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        made.append(s)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        s.bind((HOST, 0))
        return s

    yield make
    for s in made:
        s.close()


def recv_n(sock: socket.socket, n: int, timeout_s: float) -> list[tuple[bytes, tuple[str, int], float]]:
    """Up to ``n`` datagrams as (data, sender, arrival time [s, monotonic]) within ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    out = []
    while len(out) < n:
        left = deadline - time.monotonic()
        if left <= 0:
            break
        sock.settimeout(left)
        try:
            data, addr = sock.recvfrom(65535)
        except TimeoutError:
            break
        out.append((data, addr, time.monotonic()))
    return out


def wait_until(cond: Callable[[], bool], timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            return False
        _TICK.wait(0.001)
    return True


# ---------------------------------------------------------------------- clean link


def test_clean_link_relays_both_ways_intact_and_in_order(udp):
    gcs, vehicle = udp(), udp()
    relay = LossyRelay([RelayPair(0, gcs.getsockname())])
    with relay:
        (vport,) = relay.ports
        assert vport != 0
        # before the vehicle has spoken, the up direction has nowhere to go
        gcs.sendto(b"too early", (HOST, relay.gcs_side_ports[0]))
        assert wait_until(lambda: relay.counters(0, "up").dropped_no_peer == 1, 2.0)

        down = [f"down {i:03d} ".encode() + bytes(range(i % 256)) for i in range(200)]
        got = []
        for k in range(0, 200, 50):  # batches: no socket buffer can overflow
            for d in down[k : k + 50]:
                vehicle.sendto(d, (HOST, vport))
            got += recv_n(gcs, 50, 5.0)
        assert [g[0] for g in got] == down
        relay_addr = got[0][1]
        assert {g[1] for g in got} == {relay_addr} == {(HOST, relay.gcs_side_ports[0])}

        up = [f"up {i:03d} ".encode() + bytes(range(255, 255 - i % 256, -1)) for i in range(200)]
        back = []
        for k in range(0, 200, 50):
            for u in up[k : k + 50]:
                gcs.sendto(u, relay_addr)  # the GCS answers where it heard from
            back += recv_n(vehicle, 50, 5.0)
        assert [b[0] for b in back] == up
        # it comes from the port the vehicle sends to, as a connected udpclient requires
        assert {b[1] for b in back} == {(HOST, vport)}

        assert wait_until(lambda: relay.counters(0, "up").delivered == 200, 2.0)
        down_c, up_c = relay.counters(0, "down"), relay.counters(0, "up")
        assert (down_c.received, down_c.delivered, down_c.dropped, down_c.duplicated) == (200, 200, 0, 0)
        assert (up_c.received, up_c.delivered, up_c.dropped, up_c.dropped_no_peer) == (201, 200, 0, 1)
        assert relay.stats()[0]["vehicle_peer"] == f"{HOST}:{vehicle.getsockname()[1]}"
    assert not relay.running
    relay.stop()  # idempotent


def test_a_cut_drops_one_direction_of_one_pair_until_it_is_lifted(udp):
    gcs1, gcs2, v1, v2 = udp(), udp(), udp(), udp()
    relay = LossyRelay([RelayPair(0, gcs1.getsockname()), RelayPair(0, gcs2.getsockname())])
    with relay:
        p1, p2 = relay.ports
        v1.sendto(b"hello", (HOST, p1))
        (_, relay_addr, _), *_ = recv_n(gcs1, 1, 5.0)
        relay.cut(0, "down")
        for i in range(10):
            v1.sendto(b"lost %d" % i, (HOST, p1))
            v2.sendto(b"other %d" % i, (HOST, p2))
        assert [g[0] for g in recv_n(gcs2, 10, 5.0)] == [b"other %d" % i for i in range(10)]
        gcs1.sendto(b"up still", relay_addr)  # the other direction of the cut pair passes
        assert [b[0] for b in recv_n(v1, 1, 5.0)] == [b"up still"]
        assert wait_until(lambda: relay.counters(0, "down").dropped == 10, 2.0)
        relay.cut(0, "down", cut=False)
        v1.sendto(b"back", (HOST, p1))
        assert [g[0] for g in recv_n(gcs1, 1, 5.0)] == [b"back"]  # nothing of the cut came late
        assert relay.counters(0, "down").delivered == 2 and relay.counters(1, "down").dropped == 0
        with pytest.raises(ValueError, match="no pair 2 or direction 'sideways'"):
            relay.cut(2, "sideways")


def test_pairs_are_independent_and_follow_the_vehicles_last_address(udp):
    gcs0, gcs1, veh0, veh1 = udp(), udp(), udp(), udp()
    with LossyRelay([(0, gcs0.getsockname()), (0, gcs1.getsockname())]) as relay:
        p0, p1 = relay.ports
        veh0.sendto(b"from 0", (HOST, p0))
        veh1.sendto(b"from 1", (HOST, p1))
        (got0,), (got1,) = recv_n(gcs0, 1, 5.0), recv_n(gcs1, 1, 5.0)
        assert (got0[0], got1[0]) == (b"from 0", b"from 1")
        gcs1.sendto(b"to 1", got1[1])
        assert [b[0] for b in recv_n(veh1, 1, 5.0)] == [b"to 1"]
        # vehicle 0 restarts on another source port: replies follow it there
        veh0b = udp()
        veh0b.sendto(b"from 0 again", (HOST, p0))
        assert [g[0] for g in recv_n(gcs0, 1, 5.0)] == [b"from 0 again"]
        gcs0.sendto(b"to 0", got0[1])
        assert [b[0] for b in recv_n(veh0b, 1, 5.0)] == [b"to 0"]
        assert recv_n(veh0, 1, 0.05) == [] and recv_n(gcs1, 1, 0.05) == []
        assert [s["down"]["received"] for s in relay.stats()] == [2, 1]


# ---------------------------------------------------------------------- loss, determinism


def run_lossy(udp, seed: int, n: int) -> tuple[list[int], list[int], LossyRelay]:
    """``n`` indexed datagrams down, then ``n`` up, through 30 % loss each way; delivered indices."""
    gcs, vehicle = udp(), udp()
    relay = LossyRelay([(0, gcs.getsockname())], LinkFaults(loss_up=0.3, loss_down=0.3), seed=seed)
    with relay:
        dest = (HOST, relay.ports[0])
        delivered: dict[str, list[int]] = {"down": [], "up": []}
        gcs_side = None
        for direction, src, dst in (("down", vehicle, gcs), ("up", gcs, vehicle)):
            for k in range(0, n, 100):
                for i in range(k, min(n, k + 100)):
                    src.sendto(struct.pack(">I", i) + b"\0" * 60, dest)
                # the fault model's draws follow arrival order: let the relay read them all, and
                # send every one it keeps (counted as received before it leaves the relay's queue)
                sent = min(n, k + 100)
                assert wait_until(
                    lambda d=direction, s=sent: relay.counters(0, d).received >= s and relay.pending == 0, 5.0
                )
                out = relay.counters(0, direction).delivered
                got = recv_n(dst, out - len(delivered[direction]), 5.0)
                delivered[direction] += [struct.unpack(">I", g[0][:4])[0] for g in got]
                gcs_side = gcs_side or (got[0][1] if got else None)
            assert len(delivered[direction]) == relay.counters(0, direction).delivered
            dest = gcs_side  # the GCS answers the address the relay sent from
    return delivered["down"], delivered["up"], relay


def test_loss_fractions_and_determinism_under_a_seed(udp):
    n = 2000
    down_a, up_a, relay = run_lossy(udp, 7, n)
    down_b, up_b, _ = run_lossy(udp, 7, n)
    for got in (down_a, up_a):
        assert got == sorted(got)  # no latency: order kept
        assert 0.66 <= len(got) / n <= 0.74
    assert (down_a, up_a) == (down_b, up_b)  # same datagram indices dropped
    c = relay.counters(0, "down")
    assert c.received == n and c.dropped == n - len(down_a)

    # and they are exactly what the pair's FaultInjector(seed, pair 0 + 1) decides
    inj = FaultInjector(LinkFaults(loss_up=0.3, loss_down=0.3), 7, 1)
    expect_down = [i for i in range(n) if inj.delays("down", 0.0)]
    expect_up = [i for i in range(n) if inj.delays("up", 0.0)]
    assert (down_a, up_a) == (expect_down, expect_up)

    down_c, _, _ = run_lossy(udp, 8, n)
    assert down_c != down_a  # another seed, other drops


# ---------------------------------------------------------------------- latency


def relay_delays(udp, faults: LinkFaults, rounds: int, per_round: int) -> dict[str, list[float]]:
    """One-way delays [s] per direction, from time.monotonic() stamps in the payloads."""
    gcs, vehicle = udp(), udp()
    out: dict[str, list[float]] = {"down": [], "up": []}
    with LossyRelay([(0, gcs.getsockname())], faults, seed=1) as relay:
        vehicle.sendto(b"hello", (HOST, relay.ports[0]))  # the relay learns the vehicle
        assert recv_n(gcs, 1, 5.0)
        for direction, src, dst, dest in (
            ("down", vehicle, gcs, (HOST, relay.ports[0])),
            ("up", gcs, vehicle, (HOST, relay.gcs_side_ports[0])),
        ):
            for _ in range(rounds):
                for i in range(per_round):
                    src.sendto(struct.pack(">Id", i, time.monotonic()), dest)
                got = recv_n(dst, per_round, 5.0)
                assert len(got) == per_round
                out[direction] += [t - struct.unpack(">Id", data)[1] for data, _, t in got]
    return out


def test_latency_is_respected_and_accurate(udp):
    delays = relay_delays(udp, LinkFaults(latency_s=0.2), rounds=5, per_round=20)
    for direction, ds in delays.items():
        assert len(ds) == 100
        assert min(ds) >= 0.2, direction  # never early
        extra = statistics.median(ds) - 0.2
        assert extra < 0.010, (direction, extra)  # the select timeout is the due time, not a tick


def test_jitter_spreads_delays_within_bounds(udp):
    delays = relay_delays(udp, LinkFaults(latency_s=0.05, jitter_s=0.05), rounds=2, per_round=20)
    for ds in delays.values():
        assert min(ds) >= 0.05 and max(ds) < 0.1 + 0.02
        assert max(ds) - min(ds) > 0.02  # spread, not one fixed delay


# ---------------------------------------------------------------------- command line


def relay_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "sitl_stub.relay", *args]


def test_cli_bad_pair_is_one_line_error():
    r = subprocess.run(relay_cmd("--pair", "x"), capture_output=True, text=True, timeout=30)
    assert r.returncode == 2
    assert r.stdout == ""
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("relay: error: "), r.stderr
    assert "VEHICLE_PORT:GCS_HOST:GCS_PORT" in lines[0]
    r = subprocess.run(
        relay_cmd("--pair", "0:127.0.0.1:9", "--loss", "1.5"), capture_output=True, text=True, timeout=30
    )
    assert r.returncode == 2 and r.stderr.startswith("relay: error: ") and len(r.stderr.splitlines()) == 1


def test_cli_relays_and_reports_stats_on_sigterm(udp, tmp_path):
    gcs, vehicle = udp(), udp()
    err = tmp_path / "stderr.txt"
    lines: queue.Queue[str] = queue.Queue()
    with err.open("w") as err_f:
        proc = subprocess.Popen(
            relay_cmd("--pair", f"0:{HOST}:{gcs.getsockname()[1]}", "--latency", "0.01", "--seed", "3"),
            stdout=subprocess.PIPE,
            stderr=err_f,
            text=True,
        )
    reader = threading.Thread(target=lambda: [lines.put(line) for line in proc.stdout], daemon=True)
    reader.start()
    try:
        first = lines.get(timeout=30)
        assert first.startswith("RELAY "), first
        info = json.loads(first.removeprefix("RELAY "))
        (vport,) = info["ports"]
        assert info["pairs"][0]["gcs"] == f"{HOST}:{gcs.getsockname()[1]}"

        for i in range(5):
            vehicle.sendto(b"hb %d" % i, (HOST, vport))
        got = recv_n(gcs, 5, 5.0)
        assert [g[0] for g in got] == [b"hb %d" % i for i in range(5)]
        gcs.sendto(b"cmd", got[0][1])
        assert [b[0] for b in recv_n(vehicle, 1, 5.0)] == [b"cmd"]

        os.kill(proc.pid, signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
        reader.join(timeout=5)
        rest = []
        while not lines.empty():
            rest.append(lines.get_nowait())
        stats_lines = [line for line in rest if line.startswith("STATS ")]
        assert len(stats_lines) == 1, rest
        (pair,) = json.loads(stats_lines[0].removeprefix("STATS "))["pairs"]
        assert pair["down"]["received"] == pair["down"]["delivered"] == 5
        assert pair["up"]["received"] == pair["up"]["delivered"] == 1
        assert "Traceback" not in err.read_text()
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
        proc.stdout.close()
