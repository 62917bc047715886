"""fastpath: byte-identical setpoint/heartbeat encoding and codec-identical hot decoding.

Every check compares with the pymavlink codec (``MavCodec``), the reference: same bytes
out, same messages in, same counters for every kind of invalid input.
"""

from __future__ import annotations

import dataclasses
import math
import random
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs_formation.mavlink import fastpath
from gcs_formation.mavlink.codec import MavCodec, dialect, message_class
from gcs_formation.mavlink.fastpath import (
    FAST_PATH_AVAILABLE,
    FrameTemplate,
    PeerDecoder,
    SetpointEncoder,
    x25_crc,
)
from gcs_formation.mavlink.link import ManualClock, memory_link_pair
from gcs_formation.mavlink.messages import Setpoint, setpoint_fields
from gcs_formation.mavlink.vehicle import VehicleSession

pytestmark = pytest.mark.skipif(not FAST_PATH_AVAILABLE, reason="fastcrc is not installed")

F32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
SP_FIELDS = (
    "time_boot_ms",
    "type_mask",
    "coordinate_frame",
    "x",
    "y",
    "z",
    "vx",
    "vy",
    "vz",
    "afx",
    "afy",
    "afz",
    "yaw",
    "yaw_rate",
)


def _sp_dict(values: tuple, target_system: int, target_component: int) -> dict:
    d = dict(zip(SP_FIELDS, values, strict=True))
    d["target_system"] = target_system
    d["target_component"] = target_component
    return d


# --------------------------------------------------------------------------- encoding


def test_x25_crc_matches_pymavlink():
    data = bytes(range(200))
    ref = dialect.x25crc(data)
    assert x25_crc(data) == ref.crc
    ref.accumulate(bytes([143]))
    assert x25_crc(data, 143) == ref.crc


@settings(max_examples=300, deadline=None)
@given(
    values=st.tuples(
        st.integers(0, 2**32 - 1),
        st.integers(0, 4095),
        st.sampled_from([1, 7, 8, 9, 0]),
        *([st.floats(width=32) | st.sampled_from([1e-45, -0.0, 3.4e38])] * 11),
    ),
    target=st.tuples(st.integers(0, 255), st.integers(0, 255)),
    src=st.tuples(st.integers(1, 255), st.integers(0, 255)),
    seq=st.integers(0, 255),
)
def test_setpoint_encoder_is_byte_identical(values, target, src, seq):
    fast_codec, ref_codec = MavCodec(*src), MavCodec(*src)
    fast_codec.seq = ref_codec.seq = seq
    enc = SetpointEncoder(fast_codec, *target)
    for _ in range(2):  # the second frame checks the sequence advance
        got = enc.encode(*values)
        want = ref_codec.encode("SET_POSITION_TARGET_LOCAL_NED", _sp_dict(values, *target))
        assert got == want
    assert fast_codec.seq == ref_codec.seq
    assert dataclasses.asdict(fast_codec.stats) == dataclasses.asdict(ref_codec.stats)


def test_setpoint_encoder_wraps_sequence_and_shares_it_with_the_codec():
    codec, ref = MavCodec(255, 190), MavCodec(255, 190)
    enc = SetpointEncoder(codec, 3, 1)
    values = (123, 3527, 1, 0.0, 0.0, 0.0, 1.5, -2.0, 0.25, 0.0, 0.0, 0.0, 0.0, 0.0)
    hb = {
        "type": 6,
        "autopilot": 8,
        "base_mode": 0,
        "custom_mode": 0,
        "system_status": 4,
        "mavlink_version": 3,
    }
    for k in range(600):
        if k % 7 == 0:  # other traffic through the codec itself, same sequence
            assert codec.encode("HEARTBEAT", hb) == ref.encode("HEARTBEAT", hb)
        assert enc.encode(*values) == ref.encode("SET_POSITION_TARGET_LOCAL_NED", _sp_dict(values, 3, 1))
    assert codec.seq == ref.seq


def test_setpoint_encoder_follows_a_changed_source_id():
    codec, ref = MavCodec(255, 190), MavCodec(255, 190)
    enc = SetpointEncoder(codec, 3, 1)
    values = (1, 3527, 1, 0.0, 0.0, 0.0, 1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    codec.src_system = ref.src_system = 42
    assert enc.encode(*values) == ref.encode("SET_POSITION_TARGET_LOCAL_NED", _sp_dict(values, 3, 1))


def test_setpoint_encoder_defers_to_pymavlink_for_signed_frames():
    key = bytes(range(32))
    codec, ref = MavCodec(255, 190), MavCodec(255, 190)
    for c in (codec, ref):
        c._mav.signing.secret_key = key
        c._mav.signing.sign_outgoing = True
        c._mav.signing.timestamp = 1000
    values = (1, 3527, 1, 0.0, 0.0, 0.0, 1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    got = SetpointEncoder(codec, 3, 1).encode(*values)
    assert got == ref.encode("SET_POSITION_TARGET_LOCAL_NED", _sp_dict(values, 3, 1))
    assert got[2] & dialect.MAVLINK_IFLAG_SIGNED and len(got) == 12 + 53 + 13


def test_setpoint_encoder_raises_like_pymavlink_on_unpackable_values():
    values = (1, 3527, 1, 0.0, 0.0, 0.0, 1e39, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    with pytest.raises((OverflowError, struct.error)):
        MavCodec(255, 190).encode("SET_POSITION_TARGET_LOCAL_NED", _sp_dict(values, 3, 1))
    with pytest.raises((OverflowError, struct.error)):
        SetpointEncoder(MavCodec(255, 190), 3, 1).encode(*values)


@pytest.mark.parametrize(
    "sp",
    [
        Setpoint(vel_ned_m_s=(1.0, -2.0, 0.5)),
        Setpoint(vel_ned_m_s=(0.1, 0.2, 0.3), yaw_rad=math.pi / 2),
        Setpoint(vel_ned_m_s=(0.1, 0.2, 0.3), accel_ff_ned_m_s2=(0.01, -0.02, 0.0), yaw_rate_rad_s=0.1),
        Setpoint(pos=(10.0, -5.0, -20.0)),
        Setpoint(pos=(10.0, -5.0, -20.0), vel_ned_m_s=(1.0, 1.0, 0.0), frame=7),
        Setpoint(vel_ned_m_s=(1.0, 0.0, 0.0), frame=8),
        Setpoint(pos=(-35.36, 149.16, 30.0), frame=6),  # global: SET_POSITION_TARGET_GLOBAL_INT
        Setpoint(vel_ned_m_s=(1.0, 2.0, 3.0), frame=0),
    ],
)
def test_session_send_setpoint_bytes_equal_the_codec(sp):
    clock = ManualClock()
    gcs, veh = memory_link_pair(clock)
    session = VehicleSession(7, gcs, None, MavCodec(255, 190))
    ref = MavCodec(255, 190)
    for k in range(3):
        session.send_setpoint(sp, 1000 * k + 17)
        name, fields = setpoint_fields(sp, 7, 1, 1000 * k + 17)
        assert veh.recv()[0][0] == ref.encode(name, fields)
    assert session.setpoints_sent == 3


def test_numpy_values_encode_like_floats():
    np = pytest.importorskip("numpy")
    v = np.array([0.1, -0.2, 1 / 3])
    clock = ManualClock()
    gcs, veh = memory_link_pair(clock)
    session = VehicleSession(7, gcs, None, MavCodec(255, 190))
    session.send_setpoint(Setpoint(vel_ned_m_s=(v[0], v[1], v[2])), 5)
    name, fields = setpoint_fields(Setpoint(vel_ned_m_s=tuple(float(x) for x in v)), 7, 1, 5)
    assert veh.recv()[0][0] == MavCodec(255, 190).encode(name, fields)


def test_heartbeat_template_is_byte_identical_across_sequence_wrap():
    hb = {
        "type": 6,
        "autopilot": 8,
        "base_mode": 0,
        "custom_mode": 0,
        "system_status": 4,
        "mavlink_version": 3,
    }
    codec, ref = MavCodec(255, 190), MavCodec(255, 190)
    codec.seq = ref.seq = 250
    tpl = FrameTemplate(codec, "HEARTBEAT", hb)
    for k in range(300):
        if k == 100:
            codec.src_system = ref.src_system = 200
        assert tpl.encode() == ref.encode("HEARTBEAT", hb)
    assert dataclasses.asdict(codec.stats) == dataclasses.asdict(ref.stats)


def test_session_heartbeat_equals_codec_heartbeat():
    clock = ManualClock()
    gcs, veh = memory_link_pair(clock)
    session = VehicleSession(7, gcs, None, MavCodec(255, 190))
    ref = MavCodec(255, 190)
    for _ in range(3):
        session.send_heartbeat()
        assert veh.recv()[0][0] == ref.encode(
            "HEARTBEAT",
            {
                "type": 6,
                "autopilot": 8,
                "base_mode": 0,
                "custom_mode": 0,
                "system_status": 4,
                "mavlink_version": 3,
            },
        )


# --------------------------------------------------------------------------- decoding


def _frame(name: str, sysid: int = 1, compid: int = 1, seq: int = 0, **fields) -> bytes:
    codec = MavCodec(sysid, compid)
    codec.seq = seq
    return codec.encode(name, fields)


def _hb(sysid: int = 1, compid: int = 1, custom_mode: int = 4, base_mode: int = 209) -> bytes:
    return _frame(
        "HEARTBEAT",
        sysid,
        compid,
        type=2,
        autopilot=3,
        base_mode=base_mode,
        custom_mode=custom_mode,
        system_status=4,
        mavlink_version=3,
    )


def _lpn(sysid: int = 1, x: float = 1.5, **kw) -> bytes:
    f = {"time_boot_ms": 1234, "x": x, "y": -2.25, "z": -10.0, "vx": 0.5, "vy": 1.0, "vz": -0.1}
    f.update(kw)
    return _frame("LOCAL_POSITION_NED", sysid, **f)


def _gpi(sysid: int = 1, **kw) -> bytes:
    f = {
        "time_boot_ms": 99,
        "lat": -353632610,
        "lon": 1491652300,
        "alt": 584000,
        "relative_alt": 10000,
        "vx": 12,
        "vy": -34,
        "vz": 5,
        "hdg": 9000,
    }
    f.update(kw)
    return _frame("GLOBAL_POSITION_INT", sysid, **f)


def _statustext(sysid: int = 1) -> bytes:
    return _frame("STATUSTEXT", sysid, severity=4, text=b"PreArm: hello")


def _signed(data_frame_name: str = "LOCAL_POSITION_NED", sysid: int = 1) -> bytes:
    codec = MavCodec(sysid, 1)
    codec._mav.signing.secret_key = bytes(32)
    codec._mav.signing.sign_outgoing = True
    codec._mav.signing.timestamp = 5
    return codec.encode(
        data_frame_name, {"time_boot_ms": 1, "x": 1.0, "y": 2.0, "z": 3.0, "vx": 0.0, "vy": 0.0, "vz": 0.0}
    )


def _v1_heartbeat() -> bytes:
    mav = dialect.MAVLink(None, srcSystem=1, srcComponent=1)
    return bytes(message_class("HEARTBEAT")(2, 3, 0, 0, 4, 3).pack(mav, force_mavlink1=True))


def _normalise(items: list) -> list:
    out = []
    for m in items:
        if isinstance(m, tuple):
            msg_id, sysid, compid, fields, _, _ = m
            out.append((msg_id, sysid, compid, repr(tuple(fields))))  # repr: nan == nan
        else:
            out.append(
                (
                    m.get_msgId(),
                    m.get_srcSystem(),
                    m.get_srcComponent(),
                    repr(tuple(getattr(m, f) for f in m.ordered_fieldnames)),
                )
            )
    return out


def _compare(datagrams: list[bytes], codec_factory=lambda: MavCodec(255, 190)) -> PeerDecoder:
    """Decode with the fast decoder and with the codec alone: same messages, same counters."""
    ref, dec = codec_factory(), PeerDecoder(codec_factory())
    for d in datagrams:
        got = dec.decode(d)
        want = ref.decode(d)
        assert _normalise(got) == _normalise(want), d.hex()
        for m in got:
            if isinstance(m, tuple):
                assert m[5] <= len(d)
    assert dataclasses.asdict(dec.codec.stats) == dataclasses.asdict(ref.stats)
    return dec


def test_hot_messages_decode_to_pymavlink_fields_in_wire_order():
    for frame in (_hb(), _lpn(), _gpi(), _gpi(hdg=65535)):
        got = PeerDecoder(MavCodec(255, 190)).decode(frame)
        assert len(got) == 1 and isinstance(got[0], tuple)
        msg_id, sysid, compid, fields, start, end = got[0]
        (ref,) = MavCodec(255, 190).decode(frame)
        assert (msg_id, sysid, compid) == (ref.get_msgId(), 1, 1)
        assert fields == tuple(getattr(ref, f) for f in ref.ordered_fieldnames)
        assert frame[start:end] == bytes(ref.get_msgbuf())


def test_truncated_payloads_are_zero_padded_like_pymavlink():
    # MAVLink 2 strips trailing zero bytes: vz = vy = 0 shortens LOCAL_POSITION_NED
    short = _lpn(vy=0.0, vz=0.0)
    assert short[1] < 28
    allzero = _frame(
        "HEARTBEAT", type=0, autopilot=0, base_mode=0, custom_mode=0, system_status=0, mavlink_version=0
    )
    assert allzero[1] == 1
    _compare([short, allzero, _gpi(hdg=0, vz=0, vy=0, vx=0)])


def test_mixed_datagrams_match_the_codec():
    good = [_hb(), _lpn(2), _gpi(3), _statustext(), _frame("COMMAND_ACK", command=400, result=0)]
    bad_crc = bytearray(_lpn())
    bad_crc[-1] ^= 0x55
    bad_flags = bytearray(_lpn())
    bad_flags[2] = 0x02  # unknown incompatibility flag
    unknown = bytes([0xFD, 2, 0, 0, 0, 9, 9, 0xDE, 0xBC, 0x0A, 1, 2, 0, 0])
    datagrams = [
        b"".join(good),
        bytes(bad_crc) + _hb(),
        bytes(bad_flags) + _gpi(),
        unknown + _lpn(),
        b"\x00\x01garbage" + _lpn() + b"\xfd\x05",
        _lpn() + _lpn()[:20],
        _v1_heartbeat() + _lpn(),
        _lpn() + _v1_heartbeat() + _hb(),
        _signed() + _lpn(),
        b"",
        b"\xfd",
        _lpn()[:11],
        _lpn(x=float("nan")),
    ]
    dec = _compare(datagrams)
    s = dec.codec.stats
    assert s.bad_crc == 1 and s.bad_frame == 1 and s.unknown_id == 1 and s.truncated >= 3
    assert s.garbage_bytes_runs >= 1


def test_bad_crc_is_counted_not_raised_and_the_next_frame_survives():
    frame = bytearray(_gpi())
    frame[12] ^= 0x01
    dec = PeerDecoder(MavCodec(255, 190))
    assert dec.decode(bytes(frame)) == []
    assert dec.codec.stats.bad_crc == 1
    assert len(dec.decode(_gpi())) == 1


def test_signed_frames_are_treated_like_the_codec_with_and_without_a_key():
    _compare([_signed(), _signed() + _hb()])  # no key: pymavlink accepts them unverified

    def keyed() -> MavCodec:
        c = MavCodec(255, 190)
        c._mav.signing.secret_key = bytes(range(32))  # not the key they were signed with
        return c

    dec = _compare([_signed(), _hb(), _lpn()], keyed)  # key: bad signatures and unsigned refused
    assert dec.codec.stats.frames_received == 0


def test_ignore_crc_setting_is_honoured(monkeypatch):
    monkeypatch.setattr(dialect, "MAVLINK_IGNORE_CRC", 1)
    frame = bytearray(_lpn())
    frame[-2] ^= 0xFF
    _compare([bytes(frame)])


def test_stream_mode_codec_is_left_alone():
    data = _hb() + _lpn() + _gpi()
    dec = PeerDecoder(MavCodec(255, 190, datagram_mode=False))
    out = []
    for i in range(0, len(data), 7):
        out += dec.decode(data[i : i + 7])
    assert [m.get_type() for m in out] == ["HEARTBEAT", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"]
    assert dec.codec.stats.invalid == 0


def test_disabled_decoder_is_the_codec():
    dec = PeerDecoder(MavCodec(255, 190))
    dec.enabled = False
    (m,) = dec.decode(_lpn())
    assert m.get_type() == "LOCAL_POSITION_NED"


def test_mutated_frames_match_the_codec():
    rng = random.Random(7)
    base = [_hb(), _lpn(), _gpi(), _statustext(), _signed(), _v1_heartbeat()]
    datagrams = []
    for _ in range(4000):
        parts = [rng.choice(base) for _ in range(rng.randint(1, 3))]
        b = bytearray(b"".join(parts))
        for _ in range(rng.randint(0, 3)):
            b[rng.randrange(len(b))] = rng.randrange(256)
        if rng.random() < 0.2:
            b = b[: rng.randrange(len(b) + 1)]
        datagrams.append(bytes(b))
    dec = _compare(datagrams)
    assert dec.codec.stats.invalid > 1000 and dec.codec.stats.frames_received > 1000


@settings(max_examples=300, deadline=None)
@given(
    st.lists(st.sampled_from(["hb", "lpn", "gpi", "txt", "junk", "cut", "flip"]), max_size=6),
    st.binary(max_size=30),
)
def test_any_datagram_matches_the_codec(parts, junk):
    frames = {"hb": _hb(), "lpn": _lpn(), "gpi": _gpi(), "txt": _statustext()}
    data = b""
    for p in parts:
        if p == "junk":
            data += junk
        elif p == "cut":
            data = data[: len(data) // 2]
        elif p == "flip" and data:
            b = bytearray(data)
            b[len(b) // 3] ^= 0x10
            data = bytes(b)
        elif p in frames:
            data += frames[p]
    _compare([data])


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=300))
def test_random_bytes_match_the_codec(data):
    _compare([data, b"\xfd" + data])


@settings(max_examples=200, deadline=None)
@given(st.tuples(st.integers(0, 2**32 - 1), F32, F32, F32, F32, F32, F32))
def test_local_position_values_roundtrip(values):
    frame = _frame(
        "LOCAL_POSITION_NED",
        4,
        **dict(zip(("time_boot_ms", "x", "y", "z", "vx", "vy", "vz"), values, strict=True)),
    )
    (item,) = PeerDecoder(MavCodec(255, 190)).decode(frame)
    assert item[3] == values


def test_module_reports_its_hot_set():
    assert set(fastpath.HOT_MESSAGE_IDS) == {0, 32, 33}


@settings(max_examples=300, deadline=None)
@given(
    pos=st.none() | st.tuples(F32, F32, F32),
    vel=st.none() | st.tuples(F32, F32, F32),
    acc=st.none() | st.tuples(F32, F32, F32),
    yaw=st.none() | F32,
    yaw_rate=st.none() | F32,
    frame=st.sampled_from([1, 7, 8, 9, 0, 5, 6]),
    t_ms=st.integers(0, 2**40),
)
def test_every_setpoint_shape_encodes_like_setpoint_fields(pos, vel, acc, yaw, yaw_rate, frame, t_ms):
    sp = Setpoint(
        vel_ned_m_s=vel, pos=pos, accel_ff_ned_m_s2=acc, yaw_rad=yaw, yaw_rate_rad_s=yaw_rate, frame=frame
    )
    if sp.is_global and pos is not None and not all(abs(v) < 200 for v in pos[:2]):
        return  # lat/lon * 1e7 must fit int32 for either path
    clock = ManualClock()
    gcs, veh = memory_link_pair(clock)
    session = VehicleSession(9, gcs, None, MavCodec(255, 190))
    session.send_setpoint(sp, t_ms)
    name, fields = setpoint_fields(sp, 9, 1, t_ms)
    assert veh.recv()[0][0] == MavCodec(255, 190).encode(name, fields)


def test_disabled_encoders_are_the_codec():
    # what a machine without fastcrc gets: the same bytes, through pymavlink
    values = (5, 3527, 1, 0.0, 0.0, 0.0, 1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    codec, ref = MavCodec(255, 190), MavCodec(255, 190)
    enc = SetpointEncoder(codec, 3, 1)
    enc.enabled = False
    hb = {
        "type": 6,
        "autopilot": 8,
        "base_mode": 0,
        "custom_mode": 0,
        "system_status": 4,
        "mavlink_version": 3,
    }
    tpl = FrameTemplate(codec, "HEARTBEAT", hb)
    tpl.enabled = False
    assert enc.encode(*values) == ref.encode("SET_POSITION_TARGET_LOCAL_NED", _sp_dict(values, 3, 1))
    assert tpl.encode() == ref.encode("HEARTBEAT", hb)


def test_fast_path_follows_the_codec_fast_crc_check():
    from gcs_formation.mavlink.codec import fast_crc_active

    assert fast_crc_active() == FAST_PATH_AVAILABLE
