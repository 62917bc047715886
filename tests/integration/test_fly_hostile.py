"""Hostile and broken input: 100,000 random and mutated datagrams at ``fly``'s sockets.

The issue: "During a flight, 100,000 random and mutated datagrams sent at the
orchestrator's sockets: it keeps flying the formation and counts them."

The README quick start (the DES diamond, B-T2, the mission's speed-up) is flown as a user
types it. Its four GCS sockets (127.0.0.1, one per vehicle; ``ports`` of the
``simulator_started`` event) get a seeded set of datagrams from four sockets of ours:
random bytes (0..300 long), mutated copies of real vehicle frames built with pymavlink
(bit flips, truncations, wrong length fields, a valid STX then garbage, the signed flag
set under a stale CRC, wrong CRCs), valid frames from system ids not expected on that
socket (some signed, some MAVLink 1, some a vehicle's id on another vehicle's socket),
and datagrams mixing them. The flood is spread over mission time 40-70 s (paced by the
flight's own clock, which a loaded machine slows; no faster than 8 wall seconds), so it
runs inside the B-T2 band (error <= 0.04 m from 48 s), which must hold.

What is counted, exactly (gcs_formation/mavlink/router.py, codec.py ``CodecStats``): one
codec per (socket, sender address); ``counters.invalid_datagrams`` is the sum of their
``CodecStats.invalid`` = bad_crc + bad_frame + garbage_bytes_runs + truncated + unknown_id
+ decode_errors + bad_signature. Those count invalid *inputs*, not datagrams: a datagram
of garbage, a bad frame and a truncated tail counts 3; an empty datagram counts nothing
(no byte to judge); a valid frame counts nothing there. Valid frames whose system id is
not expected on the socket count once each in ``counters.unexpected_systems``
(``linkI:sysS``), and are never obeyed.

Left out on purpose: exact-valid frames (right CRC) from the system id expected on the
socket they are sent to. The router drops those from any address but the vehicle's
own (counted in ``foreign_address_frames``) and moves a vehicle only after its own
address has been silent (``FleetRouter.move_after_s``): that is tested on its own below
(the spoofing tests), so the flood keeps to parsing faults and foreign system ids, whose
counts it can then assert exactly. Every candidate datagram is decoded beforehand by a fresh
pymavlink parser (independent of our decoder) and drawn again if it holds such a frame.
"""

from __future__ import annotations

import json
import random
import socket
import subprocess
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from flyproc import end_fly, first_event, last_csv_time_s, read_events, start_quick_start, wait_for
from helpers import MISSIONS, ROOT
from pymavlink.dialects.v10 import ardupilotmega as v1
from pymavlink.dialects.v20 import ardupilotmega as v2

from gcs_formation.mavlink.codec import MavCodec
from gcs_formation.mavlink.fastpath import PeerDecoder, x25_crc
from gcs_formation.mavlink.vehicle import GCS_COMPONENT_ID, GCS_SYSTEM_ID
from gcs_formation.mission.loader import load_mission

pytestmark = [pytest.mark.network, pytest.mark.slow]

N_DATAGRAMS = 100_000
SEED = 20_240_601
FLOOD_FROM_MISSION_S = 40.0  # start of the flood, mission time [s]
FLOOD_MISSION_S = 30.0  # its length [s, mission time]: paced by the flight's own clock
FLOOD_WALL_S = 8.0  # and no faster than this [s, wall] (the receive buffers)
N_SENDERS = 4
BAND_FROM_S, BAND_M = 48.0, 0.04  # B-T2: <= 0.02 m from 40 s, widened 2x and +20 % (test_fly_missions)


# --------------------------------------------------------------------------- process helpers
# (as in test_fly_kill9.py; test modules do not import each other)


# --------------------------------------------------------------------------- frames


def _templates(sysid: int, rng: random.Random) -> list[bytes]:
    """Real frames vehicle ``sysid`` sends (ArduCopter-like), packed by pymavlink."""
    mav = v2.MAVLink(None, srcSystem=sysid, srcComponent=1)
    mav.seq = rng.randrange(256)
    msgs = [
        v2.MAVLink_heartbeat_message(2, 3, 217, 4, 4, 3),
        v2.MAVLink_local_position_ned_message(123_456, -95.0, 3.5, -10.0, 0.1, 1.0, 0.0),
        v2.MAVLink_global_position_int_message(
            123_456, -353_632_610, 1_491_652_300, 594_000, 10_000, 10, 100, 0, 9_000
        ),
        v2.MAVLink_sys_status_message(0x3FFFFF, 0x3FFFFF, 0x3FFFFF, 200, 12_600, -1, 90, 0, 0, 0, 0, 0, 0),
        v2.MAVLink_attitude_message(123_456, 0.01, -0.02, 1.57, 0.0, 0.0, 0.0),
        v2.MAVLink_command_ack_message(176, 0),
        v2.MAVLink_statustext_message(6, b"PreArm: hostile test template"),
        v2.MAVLink_param_value_message(b"GUID_TIMEOUT", 3.0, 9, 600, 17),
        v2.MAVLink_home_position_message(
            -353_632_610, 1_491_652_300, 584_000, 0, 0, 0, [1.0, 0.0, 0.0, 0.0], 0, 0, 0
        ),
        v2.MAVLink_vfr_hud_message(1.0, 1.0, 90, 50, 10.0, 0.0),
        v2.MAVLink_extended_sys_state_message(0, 2),
    ]
    return [bytes(m.pack(mav)) for m in msgs]


def _gcs_frames(rng: random.Random) -> list[bytes]:
    """Frames a GCS sends (system 255): setpoints, commands."""
    mav = v2.MAVLink(None, srcSystem=GCS_SYSTEM_ID, srcComponent=GCS_COMPONENT_ID)
    return [
        bytes(
            v2.MAVLink_set_position_target_local_ned_message(
                1000, 2, 1, 1, 3527, 0, 0, 0, 1.0, 0.5, 0.0, 0, 0, 0, 0, 0
            ).pack(mav)
        ),
        bytes(v2.MAVLink_command_long_message(2, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(mav)),
    ]


def _recrc(frame: bytearray) -> bytearray:
    """Recompute a MAVLink 2 frame's CRC (header after STX, payload, the message's CRC extra)."""
    msg_id = frame[7] | frame[8] << 8 | frame[9] << 16
    plen = frame[1]
    crc = x25_crc(bytes(frame[1 : 10 + plen]), v2.mavlink_map[msg_id].crc_extra)
    frame[10 + plen] = crc & 0xFF
    frame[11 + plen] = crc >> 8
    return frame


def _foreign_frame(rng: random.Random, sysid: int) -> bytes:
    """A valid frame from ``sysid``: MAVLink 2, 2 signed (bogus signature, valid CRC) or 1."""
    kind = rng.random()
    if kind < 0.15:  # MAVLink 1, packed by pymavlink's v1 dialect
        mav1 = v1.MAVLink(None, srcSystem=sysid, srcComponent=rng.choice((1, 190)))
        return bytes(v1.MAVLink_heartbeat_message(2, 3, 217, 4, 4, 3).pack(mav1))
    frame = bytearray(rng.choice(_templates(sysid, rng)))
    if kind < 0.3:
        # signed flag, valid CRC and 13 bytes of "signature": without a key it is taken
        # unverified (as pymavlink does), so it must land in unexpected_systems
        frame[2] |= v2.MAVLINK_IFLAG_SIGNED
        frame = _recrc(frame) + bytearray(rng.randbytes(13))
    return bytes(frame)


def _mutate(rng: random.Random, frame: bytes) -> tuple[str, bytes]:
    """A broken copy of a valid frame and the name of the mutation."""
    b = bytearray(frame)
    kind = rng.choice(("bitflip", "bitflip", "truncate", "wrong_len", "wrong_crc", "signed_flag"))
    if kind == "bitflip":
        for _ in range(rng.randint(1, 8)):
            b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
    elif kind == "truncate":
        b = b[: rng.randrange(1, len(b))]
    elif kind == "wrong_len":
        b[1] = (b[1] + rng.randint(1, 255)) % 256
    elif kind == "wrong_crc":
        b[-2] ^= rng.randint(1, 255)
        b[-1] = rng.randrange(256)
    elif kind == "signed_flag":  # flag under the CRC: stale CRC, maybe a signature after it
        b[2] |= v2.MAVLINK_IFLAG_SIGNED
        if rng.random() < 0.5:
            b += rng.randbytes(13)
    return kind, bytes(b)


def reference_decode(data: bytes) -> list[Any]:
    """Valid messages in ``data`` by a fresh pymavlink parser (not our decoder)."""
    mav = v2.MAVLink(None)
    mav.robust_parsing = True
    try:
        msgs = mav.parse_buffer(data) or []
    except Exception:  # pymavlink may raise on pathological input: nothing valid then
        return []
    return [m for m in msgs if type(m).__name__ not in ("MAVLink_bad_data", "MAVLink_unknown")]


@dataclass
class Flood:
    """The datagrams (target socket index, sender index, bytes) and what they hold."""

    datagrams: list[tuple[int, int, bytes]] = field(default_factory=list)
    kinds: Counter[str] = field(default_factory=Counter)
    invalid: int = 0  # non-empty datagrams with no valid frame
    empty: int = 0
    foreign_frames: int = 0  # valid frames from a system id not expected on their socket
    drawn_again: Counter[str] = field(default_factory=Counter)  # by kind: candidates holding a
    # valid frame from the expected system id (e.g. a bit flipped twice: the real frame again)
    expected_counted: int = 0  # CodecStats.invalid of the same datagrams through our decoder


def make_flood(sysids: list[int], n: int = N_DATAGRAMS, seed: int = SEED) -> Flood:
    """``n`` hostile datagrams for sockets ``0..len(sysids)-1`` (socket i expects ``sysids[i]``)."""
    rng = random.Random(seed)
    templates = {s: _templates(s, rng) for s in sysids}
    gcs = _gcs_frames(rng)
    flood = Flood()
    # our decoder, one per (socket, sender) as in the router: the exact expected count
    replica = {
        (i, k): PeerDecoder(MavCodec(GCS_SYSTEM_ID, GCS_COMPONENT_ID, datagram_mode=True))
        for i in range(len(sysids))
        for k in range(N_SENDERS)
    }
    foreign_ids = [s for s in range(1, 255) if s not in sysids]
    while len(flood.datagrams) < n:
        link = rng.randrange(len(sysids))
        own = sysids[link]
        r = rng.random()
        if r < 0.20:
            kind, data = "random", rng.randbytes(rng.randint(0, 300))
        elif r < 0.30:
            kind = "stx_garbage"
            data = bytes([rng.choice((0xFD, 0xFE))]) + rng.randbytes(rng.randint(0, 299))
        elif r < 0.80:
            kind, data = _mutate(rng, rng.choice(templates[own] + gcs))
        elif r < 0.93:
            kind = "foreign_valid"
            # another vehicle's id on this socket, or an id nobody flies
            others = [s for s in sysids if s != own]
            sysid = rng.choice(others) if rng.random() < 0.3 else rng.choice(foreign_ids)
            data = _foreign_frame(rng, sysid)
        else:
            kind = "mixed"
            parts = [
                _foreign_frame(rng, rng.choice(foreign_ids)),
                _mutate(rng, rng.choice(templates[own]))[1],
                rng.randbytes(rng.randint(1, 30)),
            ]
            rng.shuffle(parts)
            data = b"".join(parts)
        valid = reference_decode(data)
        if any(m.get_srcSystem() == own for m in valid):
            flood.drawn_again[kind] += 1
            continue
        sender = len(flood.datagrams) % N_SENDERS
        flood.datagrams.append((link, sender, data))
        flood.kinds[kind] += 1
        flood.foreign_frames += len(valid)
        if not data:
            flood.empty += 1
        elif not valid:
            flood.invalid += 1
        dec = replica[(link, sender)]
        before = dec.codec.stats.invalid
        dec.decode(data)
        flood.expected_counted += dec.codec.stats.invalid - before
    return flood


# --------------------------------------------------------------------------- flight


def udp_drops(ports: list[int]) -> int:
    """Datagrams the kernel dropped at these 127.0.0.1 UDP ports (full receive buffers)."""
    want = {f"0100007F:{p:04X}" for p in ports}
    drops = 0
    for line in Path("/proc/net/udp").read_text().splitlines()[1:]:
        cols = line.split()
        if cols[1] in want:
            drops += int(cols[-1])
    return drops


def send_flood(flood: Flood, ports: list[int], csv_path: Path, proc: subprocess.Popen[bytes]) -> float:
    """Send the flood from our sockets spread evenly over mission time
    ``FLOOD_FROM_MISSION_S`` + ``FLOOD_MISSION_S`` (read from ``csv_path``, the flight's
    clock) and over at least ``FLOOD_WALL_S``; returns the wall time taken [s]."""
    senders = []
    for _ in range(N_SENDERS):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        senders.append(s)
    batch = 200
    n = len(flood.datagrams)
    start = time.monotonic()
    try:
        for k in range(0, n, batch):
            # the batch is due at its share of the flood, in mission time and in wall time
            due_mission_s = FLOOD_FROM_MISSION_S + k / n * FLOOD_MISSION_S
            wait_for(
                f"mission time {due_mission_s:.1f} s",
                lambda due_s=due_mission_s: last_csv_time_s(csv_path) >= due_s,
                60.0,
                proc,
            )
            lag = start + k / n * FLOOD_WALL_S - time.monotonic()
            if lag > 0:
                time.sleep(lag)
            for link, sender, data in flood.datagrams[k : k + batch]:
                senders[sender].sendto(data, ("127.0.0.1", ports[link]))
    finally:
        for s in senders:
            s.close()
    return time.monotonic() - start


def test_fly_keeps_the_formation_under_100k_hostile_datagrams_and_counts_them(tmp_path: Path) -> None:
    mission = load_mission(MISSIONS / "diamond.yaml")
    sysids = [v.mavlink_system_id for v in mission.vehicles]
    n = len(sysids)
    t0 = time.monotonic()
    flood = make_flood(sysids)
    made_s = time.monotonic() - t0
    assert len(flood.datagrams) == N_DATAGRAMS
    assert flood.invalid > 0.8 * N_DATAGRAMS and flood.foreign_frames > 10_000

    proc, out = start_quick_start(tmp_path, ROOT)
    sim: dict[str, Any] | None = None
    try:
        events_path, csv_path = out / "events.jsonl", out / "timeseries.csv"
        sim = wait_for("simulator_started", lambda: first_event(events_path, "simulator_started"), 20.0, proc)
        ports = [int(p) for p in sim["ports"]]
        assert len(ports) == n
        wait_for(
            "formation_start",
            lambda: any(e["event"] == "formation_start" for e in read_events(events_path)),
            60.0,
            proc,
        )
        wait_for(
            f"mission time {FLOOD_FROM_MISSION_S:g} s",
            lambda: last_csv_time_s(csv_path) >= FLOOD_FROM_MISSION_S,
            30.0,
            proc,
        )
        drops_before = udp_drops(ports)
        sent_s = send_flood(flood, ports, csv_path, proc)
        drops = udp_drops(ports) - drops_before  # read while fly still holds the sockets
        flood_end_mission_s = last_csv_time_s(csv_path)
        assert proc.wait(timeout=max(1.0, 85.0 - (time.monotonic() - t0))) == 0, (
            tmp_path / "fly.log"
        ).read_text()[-3000:]
    finally:
        end_fly(proc, out, sim)  # fly stops its stub; this only acts if fly did not get to

    metrics = json.loads((out / "metrics.json").read_text())
    c = metrics["counters"]
    assert metrics["ok"] is True, metrics["error"]
    assert c["fail_silent"] is False and c["failsafe_rungs"] == {}
    # the kernel delivered every datagram (else the counts below are short by its drops)
    assert drops == 0, f"{drops} datagrams dropped by full receive buffers"
    # counted: every invalid datagram at least once, and exactly what our decoder counts
    assert c["invalid_datagrams"] >= flood.invalid
    assert c["invalid_datagrams"] == flood.expected_counted
    # every valid frame from an unexpected system id, once, and never obeyed
    assert sum(c["unexpected_systems"].values()) == flood.foreign_frames
    assert all(k.startswith("link") for k in c["unexpected_systems"])
    # ... nor did it take our setpoints elsewhere: the stub applied every one we sent
    stats = next(
        json.loads(ln[len("STATS ") :])
        for ln in (out / "stub.log").read_text().splitlines()
        if ln.startswith("STATS ")
    )
    sent = sum(c["setpoints_sent"].values())
    assert stats["sp_applied"] + stats["sp_ignored_mode"] == sent, (stats, sent)
    # B-T2 still holds, through the flood
    table = np.loadtxt(out / "timeseries.csv", delimiter=",", skiprows=1)
    rows = table.reshape(-1, n, table.shape[1])
    t, err = rows[:, 0, 0], rows[:, 1:, 11]
    assert t[-1] >= mission.timing.duration_s - 0.1
    band = float(err[t >= BAND_FROM_S].max())
    under_attack = float(err[(t >= BAND_FROM_S) & (t <= flood_end_mission_s)].max())
    assert band <= BAND_M, band
    assert flood_end_mission_s > BAND_FROM_S + 20.0  # the flood really ran inside the band
    unexpected = sum(c["unexpected_systems"].values())
    print(
        f"\n{N_DATAGRAMS} datagrams ({dict(flood.kinds)}; drawn again: {dict(flood.drawn_again)}) made in "
        f"{made_s:.1f} s, sent in {sent_s:.2f} s wall from mission {FLOOD_FROM_MISSION_S:g} s to "
        f"{flood_end_mission_s:.1f} s; invalid datagrams {flood.invalid}, empty {flood.empty}, "
        f"foreign frames {flood.foreign_frames}; counted invalid_datagrams {c['invalid_datagrams']} "
        f"(expected {flood.expected_counted}), unexpected_systems {unexpected}; kernel drops {drops}; "
        f"late_stream_ticks {c['late_stream_ticks']}; B-T2 max error from 48 s {band:.4f} m (under "
        f"the flood {under_attack:.4f} m); simulator held time {metrics['simulation_clock']}; "
        f"fly wall {metrics['wall_time_s']:.1f} s, "
        f"test {time.monotonic() - t0:.1f} s"
    )


def test_flood_is_deterministic_and_has_no_frame_from_an_expected_vehicle() -> None:
    a, b = make_flood([1, 2, 3, 4], n=2000), make_flood([1, 2, 3, 4], n=2000)
    assert a.datagrams == b.datagrams
    for link, _, data in a.datagrams:
        assert all(m.get_srcSystem() != link + 1 for m in reference_decode(data))


# --------------------------------------------------------------------------- spoofing
# The safety property the flood leaves out (module docstring): a valid frame from an
# expected system id but another source address must not take the vehicle. The router
# answers a vehicle at a new address only after its current one has been silent for
# FleetRouter.move_after_s; until then such frames are dropped and counted (this also
# covers a signed frame replayed from another address: its signature is valid there).


def _router_with_vehicle(signing: bool) -> tuple[Any, Any, socket.socket, socket.socket, MavCodec]:
    """A router expecting system 1 on one UDP link, a vehicle socket it has heard, and an
    attacker socket; returns (router, session, vehicle socket, attacker socket, vehicle codec)."""
    from gcs_formation.mavlink.link import UdpLink
    from gcs_formation.mavlink.router import FleetRouter
    from gcs_formation.mavlink.signing import SigningKey, SigningSetup
    from gcs_formation.orchestrator.fly import _SigningRouter

    key = SigningKey(bytes(range(32)))
    router = _SigningRouter(SigningSetup(key)) if signing else FleetRouter()
    link = UdpLink(("127.0.0.1", 0))
    index = router.add_link(link)
    router.expect(index, 1)
    vehicle, attacker = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2))
    for s in (vehicle, attacker):
        s.bind(("127.0.0.1", 0))
    codec = MavCodec(1, 1)
    if signing:
        SigningSetup(key).apply(codec)
    vehicle.sendto(codec.encode("HEARTBEAT", _HB), link.local_addr)
    _poll_until(router, lambda: (index, 1) in router.vehicles)
    return router, router.vehicles[(index, 1)], vehicle, attacker, codec


_HB = {
    "type": 2,
    "autopilot": 3,
    "base_mode": 217,
    "custom_mode": 4,
    "system_status": 4,
    "mavlink_version": 3,
}  # an armed ArduCopter in GUIDED


def _poll_until(router: Any, done: Any, timeout_s: float = 2.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not done() and time.monotonic() < deadline:
        router.wait(0.05)
        router.poll(time.monotonic())


def test_a_forged_heartbeat_from_another_address_does_not_take_the_vehicle() -> None:
    router, session, vehicle, attacker, _ = _router_with_vehicle(signing=False)
    home = session.addr
    try:
        # any valid HEARTBEAT claiming system 1 (here a GCS-type one, component 190)
        forged = MavCodec(1, 190).encode("HEARTBEAT", {**_HB, "type": 6, "autopilot": 8})
        attacker.sendto(forged, router.links[0].local_addr)
        _poll_until(router, lambda: router.datagrams_received >= 2)
        assert session.addr == home  # the vehicle (heard a moment ago) is still at home
    finally:
        router.close()
        vehicle.close()
        attacker.close()


def test_a_replayed_signed_heartbeat_from_another_address_does_not_take_the_vehicle() -> None:
    router, session, vehicle, attacker, codec = _router_with_vehicle(signing=True)
    home = session.addr
    try:
        captured = codec.encode("HEARTBEAT", _HB)  # what an eavesdropper records on the link
        vehicle.sendto(captured, router.links[0].local_addr)
        _poll_until(router, lambda: router.datagrams_received >= 2)
        attacker.sendto(captured, router.links[0].local_addr)  # the same bytes, another address
        _poll_until(router, lambda: router.datagrams_received >= 3)
        assert session.addr == home
    finally:
        router.close()
        vehicle.close()
        attacker.close()
