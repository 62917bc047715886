"""messages: Setpoint <-> fields, golden-tested against exact MAVLink 2 bytes.

The golden frames are checked twice: against fixed hex, and against a frame assembled here
from the MAVLink spec (header layout, fields sorted by size, CRC-16/MCRF4XX with CRC_EXTRA)
without pymavlink's message classes.
"""

from __future__ import annotations

import math
import struct

import fastcrc
import pytest

from gcs_formation.mavlink.codec import MavCodec
from gcs_formation.mavlink.messages import (
    MASK_POSITION_ONLY,
    MASK_VELOCITY_ONLY,
    MASK_VELOCITY_YAW,
    MASK_VELOCITY_YAW_RATE,
    CommandAck,
    GlobalPosition,
    Heartbeat,
    LocalPosition,
    Setpoint,
    setpoint_fields,
    setpoint_from_fields,
    telemetry_from_msg,
    type_mask_for,
)

GOLDEN_VEL_3527 = (
    "fd35000000ffbe540000d20400000000000000000000000000000000803f000000c00000003f00000000"
    "00000000000000000000000000000000c70d010101c98a"
)
GOLDEN_GLOBAL_3576 = (
    "fd35000000ffbe560000000000004b52401c42f41705000020410000000000000000000000000000000000"
    "000000000000000000000000000000f80d020106addd"
)
GOLDEN_HEARTBEAT = "fd090000000101000000040000000203590303a6c7"


def _frame(seq: int, sysid: int, compid: int, msgid: int, payload: bytes, crc_extra: int) -> bytes:
    """A MAVLink 2 frame from the spec: trailing zero bytes of the payload are truncated."""
    payload = payload.rstrip(b"\0") or b"\0"
    header = struct.pack("<BBBBBBB", 0xFD, len(payload), 0, 0, seq, sysid, compid)
    header += struct.pack("<I", msgid)[:3]
    crc = fastcrc.crc16.mcrf4xx(header[1:] + payload + bytes([crc_extra]), 0xFFFF)
    return header + payload + struct.pack("<H", crc)


@pytest.mark.parametrize(
    ("sp", "mask"),
    [
        (Setpoint(vel_ned_m_s=(1, 2, 3)), 3527),
        (Setpoint(vel_ned_m_s=(1, 2, 3), yaw_rad=0.5), 2503),
        (Setpoint(vel_ned_m_s=(1, 2, 3), yaw_rate_rad_s=0.5), 1479),
        (Setpoint(pos=(1, 2, -3)), 3576),
        (Setpoint(vel_ned_m_s=(1, 2, 3), accel_ff_ned_m_s2=(0, 0, 0)), 3079),
    ],
)
def test_type_masks_match_laws_md(sp, mask):
    assert type_mask_for(sp) == mask
    assert (MASK_VELOCITY_ONLY, MASK_VELOCITY_YAW, MASK_VELOCITY_YAW_RATE, MASK_POSITION_ONLY) == (
        3527,
        2503,
        1479,
        3576,
    )


def test_velocity_setpoint_golden_bytes():
    name, fields = setpoint_fields(Setpoint(vel_ned_m_s=(1.0, -2.0, 0.5)), 1, 1, 1234)
    assert name == "SET_POSITION_TARGET_LOCAL_NED"
    frame = MavCodec(255, 190).encode(name, fields)
    assert frame.hex() == GOLDEN_VEL_3527
    # fields in wire order: time_boot_ms, x y z vx vy vz afx afy afz yaw yaw_rate, type_mask,
    # target_system, target_component, coordinate_frame; CRC_EXTRA of #84 is 143
    payload = struct.pack("<I11fHBBB", 1234, 0, 0, 0, 1.0, -2.0, 0.5, 0, 0, 0, 0, 0, 3527, 1, 1, 1)
    assert frame == _frame(0, 255, 190, 84, payload, 143)


def test_global_setpoint_golden_bytes():
    sp = Setpoint(pos=(47.3977419, 8.5455938, 10.0), frame=6)
    name, fields = setpoint_fields(sp, 2, 1, 0)
    assert name == "SET_POSITION_TARGET_GLOBAL_INT"
    frame = MavCodec(255, 190).encode(name, fields)
    assert frame.hex() == GOLDEN_GLOBAL_3576
    payload = struct.pack("<Iii9fHBBB", 0, 473977419, 85455938, 10.0, 0, 0, 0, 0, 0, 0, 0, 0, 3576, 2, 1, 6)
    assert frame == _frame(0, 255, 190, 86, payload, 5)


def test_heartbeat_golden_bytes():
    from gcs_formation.mavlink.codec import message_class

    frame = MavCodec(1, 1).pack(message_class("HEARTBEAT")(2, 3, 89, 4, 3, 3))
    assert frame.hex() == GOLDEN_HEARTBEAT
    assert frame == _frame(0, 1, 1, 0, struct.pack("<IBBBBB", 4, 2, 3, 89, 3, 3), 50)


def test_sequence_numbers_are_per_codec():
    a, b = MavCodec(1, 1), MavCodec(2, 1)
    name, fields = setpoint_fields(Setpoint(vel_ned_m_s=(0, 0, 0)), 1)
    seqs = [a.encode(name, fields)[4] for _ in range(3)]
    assert seqs == [0, 1, 2]
    assert b.encode(name, fields)[4] == 0
    a.seq = 255
    assert a.encode(name, fields)[4] == 255 and a.seq == 0


@pytest.mark.parametrize(
    "sp",
    [
        Setpoint(vel_ned_m_s=(1.5, -0.25, 0.75)),
        Setpoint(vel_ned_m_s=(1.0, 0.0, 0.0), yaw_rad=1.25),
        Setpoint(vel_ned_m_s=(1.0, 0.0, 0.0), yaw_rate_rad_s=-0.5),
        Setpoint(pos=(10.0, -5.0, -20.0)),
        Setpoint(vel_ned_m_s=(1.0, 2.0, 0.0), accel_ff_ned_m_s2=(0.5, -0.5, 0.0), frame=8),
        Setpoint(pos=(-35.3632621, 149.1652374, 30.0), frame=5),
    ],
)
def test_setpoint_roundtrip_through_the_wire(sp):
    name, fields = setpoint_fields(sp, 3, 1, 42)
    codec = MavCodec(255, 190)
    (msg,) = MavCodec(3, 1).decode(codec.encode(name, fields))
    back = setpoint_from_fields(msg)
    assert back.frame == sp.frame
    for a, b in ((back.vel_ned_m_s, sp.vel_ned_m_s), (back.accel_ff_ned_m_s2, sp.accel_ff_ned_m_s2)):
        assert (a is None) == (b is None)
        if a is not None:
            assert a == pytest.approx(b, abs=1e-6)
    if sp.pos is not None:
        assert back.pos == pytest.approx(sp.pos, abs=1e-6)
    assert back.yaw_rad == (None if sp.yaw_rad is None else pytest.approx(sp.yaw_rad))
    assert back.yaw_rate_rad_s == (None if sp.yaw_rate_rad_s is None else pytest.approx(sp.yaw_rate_rad_s))


def test_partial_mask_keeps_masked_axes_as_nan():
    fields = {
        "type_mask": 3527 | 32,
        "coordinate_frame": 1,
        "x": 0,
        "y": 0,
        "z": 0,
        "vx": 1.0,
        "vy": 2.0,
        "vz": 3.0,
        "afx": 0,
        "afy": 0,
        "afz": 0,
        "yaw": 0,
        "yaw_rate": 0,
    }
    sp = setpoint_from_fields(fields)
    assert sp.vel_ned_m_s[:2] == (1.0, 2.0) and math.isnan(sp.vel_ned_m_s[2])


def test_telemetry_translation():
    from gcs_formation.mavlink.codec import message_class

    enc = MavCodec(7, 1)
    dec = MavCodec(255, 190)
    frames = b"".join(
        [
            enc.pack(message_class("HEARTBEAT")(2, 12, 157, 6 << 16, 4, 3)),
            enc.pack(message_class("LOCAL_POSITION_NED")(1500, 1.0, -2.0, -10.0, 0.5, 0.0, -0.1)),
            enc.pack(
                message_class("GLOBAL_POSITION_INT")(
                    2000, 473977419, 85455938, 498400, 10000, 150, -20, 5, 9000
                )
            ),
            enc.pack(message_class("COMMAND_ACK")(400, 1)),
        ]
    )
    hb, lp, gp, ack = [telemetry_from_msg(m) for m in dec.decode(frames)]
    assert isinstance(hb, Heartbeat) and hb.armed and hb.autopilot == 12 and hb.system_id == 7
    assert isinstance(lp, LocalPosition) and lp.pos_ned_m == (1.0, -2.0, -10.0)
    assert lp.time_boot_s == 1.5
    assert isinstance(gp, GlobalPosition)
    assert gp.lat_deg == pytest.approx(47.3977419) and gp.alt_amsl_m == pytest.approx(498.4)
    assert gp.alt_rel_home_m == pytest.approx(10.0)
    assert gp.vel_ned_m_s == pytest.approx((1.5, -0.2, 0.05))
    assert gp.heading_rad == pytest.approx(math.pi / 2)
    assert ack == CommandAck(7, 400, 1)
