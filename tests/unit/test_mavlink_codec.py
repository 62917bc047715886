"""codec: MAVLink 2 encode/decode, counted (never raised) invalid input, fast CRC check."""

from __future__ import annotations

import random

from hypothesis import given, settings
from hypothesis import strategies as st

from gcs_formation.mavlink.codec import MavCodec, fast_crc_active, message_class


def _hb(codec: MavCodec) -> bytes:
    return codec.pack(message_class("HEARTBEAT")(6, 8, 0, 0, 4, 3))


def test_fast_crc_is_active():
    # pymavlink depends on fastcrc; without it encode/decode are several times slower
    assert fast_crc_active()


def test_several_frames_in_one_datagram():
    enc, dec = MavCodec(255, 190), MavCodec(1, 1)
    msgs = dec.decode(_hb(enc) + _hb(enc) + _hb(enc))
    assert [m.get_header().seq for m in msgs] == [0, 1, 2]
    assert dec.stats.frames_received == 3 and dec.stats.invalid == 0


def test_bad_crc_counted_and_skipped():
    enc, dec = MavCodec(255, 190), MavCodec(1, 1)
    bad = bytearray(_hb(enc))
    bad[-1] ^= 0xFF
    assert dec.decode(bytes(bad)) == []
    assert dec.stats.bad_crc == 1
    assert len(dec.decode(_hb(enc))) == 1  # the next datagram is unaffected


def test_truncated_frame_does_not_swallow_the_next_datagram():
    enc, dec = MavCodec(255, 190), MavCodec(1, 1)
    frame = _hb(enc)
    assert dec.decode(frame[:7]) == []
    assert dec.stats.truncated == 1
    assert len(dec.decode(_hb(enc))) == 1


def test_stream_mode_keeps_partial_frames():
    enc, dec = MavCodec(255, 190), MavCodec(1, 1, datagram_mode=False)
    data = _hb(enc) + _hb(enc)
    out = []
    for i in range(0, len(data), 5):
        out += dec.decode(data[i : i + 5])
    assert len(out) == 2 and dec.stats.invalid == 0


def test_garbage_then_frame():
    enc, dec = MavCodec(255, 190), MavCodec(1, 1)
    msgs = dec.decode(b"\x00\x01hello" + _hb(enc))
    assert len(msgs) == 1
    assert dec.stats.garbage_bytes_runs >= 1


def test_unknown_message_id_counted():
    dec = MavCodec(1, 1)
    # a MAVLink 2 frame with message id 0xABCDE that no dialect defines
    frame = bytes([0xFD, 2, 0, 0, 0, 9, 9, 0xDE, 0xBC, 0x0A, 1, 2, 0, 0])
    assert dec.decode(frame) == []
    assert dec.stats.unknown_id == 1


@settings(max_examples=300, deadline=None)
@given(st.binary(min_size=0, max_size=400))
def test_random_bytes_never_raise(data):
    dec = MavCodec(1, 1)
    for m in dec.decode(data):
        assert m.get_type() not in ("BAD_DATA", "UNKNOWN")


def test_mutated_frames_never_raise_and_are_counted():
    rng = random.Random(1)
    enc, dec = MavCodec(255, 190), MavCodec(1, 1)
    good = _hb(enc)
    n_bad = 0
    for _ in range(3000):
        b = bytearray(good)
        for _ in range(rng.randint(1, 4)):
            b[rng.randrange(len(b))] = rng.randrange(256)
        if bytes(b) != good:
            n_bad += 1
        dec.decode(bytes(b))
    # mutated frames are almost all rejected; a mutation of the seq byte alone is still valid
    assert dec.stats.invalid + dec.stats.frames_received >= n_bad * 0.99
    assert dec.stats.invalid > n_bad * 0.8
