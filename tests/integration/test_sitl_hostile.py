"""100,000 random and mutated datagrams at a running stub, then it flies normally.

The storm mixes: random bytes, valid frames with flipped bytes (bad CRC), truncated frames,
frames with unknown message ids, valid messages for another system, and valid messages with
absurd values (NaN/inf velocities and command parameters, unknown parameters, NaN
PARAM_SET). Every 1,000 datagrams a TIMESYNC round trip proves the stub is alive and has
consumed what came before (one socket is FIFO).
"""

from __future__ import annotations

import contextlib
import json
import math
import random
import socket
import struct
import time

import pytest

from gcs_formation.mavlink.codec import MavCodec
from gcs_formation.mavlink.messages import Setpoint, setpoint_fields
from sitl_stub.launch import StubProcess, free_udp_port

pytestmark = pytest.mark.network
N_DATAGRAMS = 100_000
SPEEDUP = 5.0


class Peer:
    """A raw UDP GCS: our codec, one socket, helpers that wait on deadlines."""

    def __init__(self, port: int, vehicle: tuple[str, int]) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.2)
        self.vehicle = vehicle
        self.codec = MavCodec(255, 190)

    def send(self, data: bytes) -> None:
        self.sock.sendto(data, self.vehicle)

    def msg(self, name: str, **fields) -> bytes:
        return self.codec.encode(name, fields)

    def wait(self, kind: str, cond, timeout_s: float):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                data, _ = self.sock.recvfrom(65535)
            except TimeoutError:
                continue
            for m in self.codec.decode(data):
                if m.get_type() == kind and cond(m):
                    return m
        raise AssertionError(f"no matching {kind} within {timeout_s} s")

    def command(self, cmd: int, *params: float, timeout_s: float = 30.0) -> None:
        p = [*params, *([0.0] * (7 - len(params)))]
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.send(
                self.msg(
                    "COMMAND_LONG",
                    target_system=1,
                    target_component=1,
                    command=cmd,
                    confirmation=0,
                    param1=p[0],
                    param2=p[1],
                    param3=p[2],
                    param4=p[3],
                    param5=p[4],
                    param6=p[5],
                    param7=p[6],
                )
            )
            try:
                ack = self.wait("COMMAND_ACK", lambda m: m.command == cmd, 1.0)
            except AssertionError:
                continue
            if ack.result == 0:
                return
            time.sleep(0.1)
        raise AssertionError(f"command {cmd} not accepted")


def _storm(rng: random.Random, peer: Peer) -> list[bytes]:
    c = peer.codec
    valid = [
        c.encode(
            "HEARTBEAT",
            dict(type=6, autopilot=8, base_mode=0, custom_mode=0, system_status=4, mavlink_version=3),
        ),
        c.encode(*setpoint_fields(Setpoint(vel_ned_m_s=(1.0, 2.0, 0.0)), 1)),
        c.encode(
            "COMMAND_LONG",
            dict(
                target_system=1,
                target_component=1,
                command=400,
                confirmation=0,
                param1=1,
                param2=0,
                param3=0,
                param4=0,
                param5=0,
                param6=0,
                param7=0,
            ),
        ),
        c.encode(
            "PARAM_REQUEST_READ",
            dict(target_system=1, target_component=1, param_id=b"GUID_TIMEOUT", param_index=-1),
        ),
    ]
    hostile_valid = [
        c.encode(*setpoint_fields(Setpoint(vel_ned_m_s=(math.nan, 0.0, 0.0)), 1)),
        c.encode(*setpoint_fields(Setpoint(vel_ned_m_s=(0.0, math.inf, 0.0)), 1)),
        c.encode(*setpoint_fields(Setpoint(pos=(math.nan, 1.0, -5.0)), 1)),
        c.encode(*setpoint_fields(Setpoint(vel_ned_m_s=(3.0, 0.0, 0.0)), 7)),  # other system
        c.encode(
            "COMMAND_LONG",
            dict(
                target_system=1,
                target_component=1,
                command=400,
                confirmation=0,
                param1=math.nan,
                param2=0,
                param3=0,
                param4=0,
                param5=0,
                param6=0,
                param7=0,
            ),
        ),
        c.encode(
            "COMMAND_LONG",
            dict(
                target_system=1,
                target_component=1,
                command=176,
                confirmation=0,
                param1=math.nan,
                param2=4,
                param3=0,
                param4=0,
                param5=0,
                param6=0,
                param7=0,
            ),
        ),
        c.encode(
            "COMMAND_LONG",
            dict(
                target_system=1,
                target_component=1,
                command=22,
                confirmation=0,
                param1=0,
                param2=0,
                param3=0,
                param4=0,
                param5=0,
                param6=0,
                param7=math.inf,
            ),
        ),
        c.encode(
            "PARAM_SET",
            dict(
                target_system=1,
                target_component=1,
                param_id=b"GUID_TIMEOUT",
                param_value=math.nan,
                param_type=9,
            ),
        ),
        c.encode(
            "PARAM_SET",
            dict(
                target_system=1, target_component=1, param_id=b"\xff\xfeBOGUS", param_value=1.0, param_type=9
            ),
        ),
        c.encode("SET_MODE", dict(target_system=1, base_mode=1, custom_mode=0xFFFFFFFF)),
        c.encode(
            "COMMAND_LONG",
            dict(
                target_system=1,
                target_component=1,
                command=511,
                confirmation=0,
                param1=1e30,
                param2=-5,
                param3=0,
                param4=0,
                param5=0,
                param6=0,
                param7=0,
            ),
        ),
    ]
    out = []
    for _ in range(N_DATAGRAMS):
        kind = rng.random()
        if kind < 0.3:
            out.append(rng.randbytes(rng.randint(1, 300)))
        elif kind < 0.6:
            b = bytearray(rng.choice(valid))
            for _ in range(rng.randint(1, 5)):
                b[rng.randrange(1, len(b))] = rng.randrange(256)  # keep the magic byte
            out.append(bytes(b))
        elif kind < 0.75:
            b = rng.choice(valid)
            out.append(b[: rng.randint(1, len(b) - 1)])
        elif kind < 0.85:
            msgid = rng.randint(20000, 0xFFFFFF)
            payload = rng.randbytes(rng.randint(1, 40))
            header = bytes([0xFD, len(payload), 0, 0, 0, 200, 1]) + struct.pack("<I", msgid)[:3]
            out.append(header + payload + rng.randbytes(2))
        else:
            out.append(rng.choice(hostile_valid))
    return out


def test_hostile_datagrams_then_normal_flight():
    port = free_udp_port()
    stub = StubProcess(
        [
            "--vehicles",
            "1",
            "--gcs",
            f"127.0.0.1:{port}",
            "--speedup",
            str(SPEEDUP),
            "--warmup",
            "3",
            "--seed",
            "11",
        ]
    )
    peer = Peer(port, stub.vehicle_addr(1))
    try:
        peer.wait("HEARTBEAT", lambda m: True, 10)
        datagrams = _storm(random.Random(2024), peer)
        for i in range(0, N_DATAGRAMS, 1000):
            for d in datagrams[i : i + 1000]:
                peer.send(d)
            stamp = 10_000 + i
            peer.send(peer.msg("TIMESYNC", tc1=0, ts1=stamp))
            peer.wait("TIMESYNC", lambda m, s=stamp: m.ts1 == s, 20)
        assert stub.alive()
        # now fly it normally
        peer.command(511, 32, 100_000)
        peer.command(176, 1, 4)
        peer.command(400, 1)
        peer.command(22, 0, 0, 0, 0, 0, 0, 10.0)
        peer.wait("LOCAL_POSITION_NED", lambda m: m.z < -9.5, 60)
        cmd = (1.0, 0.5, 0.0)
        deadline = time.monotonic() + 6.0 / SPEEDUP + 2.0
        last = None
        while time.monotonic() < deadline:
            peer.send(peer.codec.encode(*setpoint_fields(Setpoint(vel_ned_m_s=cmd), 1)))
            # a NaN setpoint in GUIDED, mixed in: must not be obeyed
            peer.send(peer.codec.encode(*setpoint_fields(Setpoint(vel_ned_m_s=(math.nan,) * 3), 1)))
            with contextlib.suppress(AssertionError):
                last = peer.wait("LOCAL_POSITION_NED", lambda m: True, 0.1 / SPEEDUP)
        assert last is not None
        assert (last.vx, last.vy, last.vz) == pytest.approx(cmd, abs=0.05)
    finally:
        code = stub.stop()
        peer.sock.close()
    assert code == 0
    stats = json.loads(next(line for line in stub.lines if line.startswith("STATS "))[6:])
    assert stats["datagrams_in"] >= N_DATAGRAMS
    byte_level = sum(
        stats[k]
        for k in (
            "codec.bad_crc",
            "codec.bad_frame",
            "codec.truncated",
            "codec.unknown_id",
            "codec.decode_errors",
        )
    )
    assert byte_level > 0.6 * N_DATAGRAMS  # random, mutated, truncated, unknown ids
    # in STABILIZE, ArduCopter drops setpoints before looking at them; in GUIDED the NaN ones
    # mixed into the flight were rejected as non-finite
    assert stats["sp_ignored_mode"] > 1500 and stats["sp_nonfinite"] >= 10
    assert stats["wrong_target"] > 500
    assert stats["cmd_bad_params"] > 500 and stats["param_unknown"] > 500
