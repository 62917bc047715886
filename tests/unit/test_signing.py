"""MAVLink 2 signing: key loading, secrecy, interop with pymavlink, timestamps, the stub.

pymavlink is the reference implementation: our signed frames must pass its own
``check_signature`` and be byte-identical to its ``sign_packet`` for the same timestamp,
and its signed frames must pass ours. Nothing here touches the network except the stub
CLI test, which binds an ephemeral port on 127.0.0.1 and sends nothing.
"""

from __future__ import annotations

import hashlib
import itertools
import pickle
import struct

import pytest
from click.testing import CliRunner
from helpers import MISSIONS
from pydantic import ValidationError

from gcs_formation.cli import cli
from gcs_formation.errors import FormationError
from gcs_formation.geodesy import GeoPoint
from gcs_formation.mavlink.codec import MavCodec, dialect, message_class
from gcs_formation.mavlink.fastpath import FrameTemplate, PeerDecoder, SetpointEncoder
from gcs_formation.mavlink.signing import (
    NEW_STREAM_MAX_AGE,
    SIGNING_EPOCH_UNIX_S,
    FrameSigner,
    SignatureVerifier,
    SigningClock,
    SigningKey,
    SigningKeyError,
    SigningSetup,
    frame_timestamp,
    load_signing_key,
    parse_signing_key,
    signing_timestamp,
)
from gcs_formation.mission.schema import FlightConfig, SigningConfig
from sitl_stub.__main__ import build_parser
from sitl_stub.client import GcsClient
from sitl_stub.fleet import Fleet
from sitl_stub.options import fleet_from_args
from sitl_stub.vehicle_core import VehicleSpec

RAW = bytes(range(0x80, 0xA0))  # 32 bytes, not text
HEX = "c0ffee00" * 8
PASSPHRASE = "correct horse battery staple"
HB = {"type": 6, "autopilot": 8, "base_mode": 0, "custom_mode": 0, "system_status": 4, "mavlink_version": 3}
T_WALL = 1_760_000_000.0  # a fixed wall time [s since the Unix epoch]
SP_NAMES = (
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


def secrets_of(key: SigningKey) -> list[str]:
    """Every spelling of the key material that must never show up in text."""
    raw = key.secret_bytes()
    return [raw.hex(), raw.hex().upper(), repr(raw), raw.decode("latin-1"), PASSPHRASE, HEX]


def assert_no_secret(text: str, key: SigningKey) -> None:
    for s in secrets_of(key):
        assert s not in text, "key material leaked"


def fixed_clock() -> SigningClock:
    return SigningClock(wall=lambda: T_WALL)


def sp_fields(values: tuple, target: int = 3) -> dict:
    d = dict(zip(SP_NAMES, values, strict=True))
    d.update(target_system=target, target_component=1)
    return d


def pymavlink_signer(key: bytes, timestamp: int, link_id: int = 0, src=(255, 190)) -> dialect.MAVLink:
    """A stock pymavlink MAVLink object set up as ``mavutil.setup_signing`` does."""
    mav = dialect.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.link_id = link_id
    mav.signing.timestamp = timestamp
    return mav


def pymavlink_receiver(key: bytes) -> dialect.MAVLink:
    mav = dialect.MAVLink(None)
    mav.signing.secret_key = key
    mav.robust_parsing = True
    return mav


# ------------------------------------------------------------------------------ keys


def test_key_file_formats(tmp_path):
    raw = tmp_path / "raw.key"
    raw.write_bytes(RAW)
    assert load_signing_key(file=raw).secret_bytes() == RAW
    hexf = tmp_path / "hex.key"
    hexf.write_text(f"  {HEX}\n")
    assert load_signing_key(file=hexf).secret_bytes() == bytes.fromhex(HEX)
    hexf.write_text(HEX.upper())
    assert load_signing_key(file=hexf).secret_bytes() == bytes.fromhex(HEX)
    phrase = tmp_path / "pass.txt"
    phrase.write_text(PASSPHRASE + "\n")
    # MAVProxy / ArduPilot "signing setup PASSPHRASE": key = SHA-256(passphrase)
    assert load_signing_key(file=phrase).secret_bytes() == hashlib.sha256(PASSPHRASE.encode()).digest()
    assert load_signing_key(file=str(phrase)) == SigningKey.from_passphrase(PASSPHRASE)


def test_key_env_formats(monkeypatch):
    monkeypatch.setenv("SIGNING_TEST_KEY", HEX)
    assert load_signing_key(env="SIGNING_TEST_KEY").secret_bytes() == bytes.fromhex(HEX)
    monkeypatch.setenv("SIGNING_TEST_KEY", PASSPHRASE)
    want = hashlib.sha256(PASSPHRASE.encode()).digest()
    assert load_signing_key(env="SIGNING_TEST_KEY").secret_bytes() == want


@pytest.mark.parametrize(
    ("content", "expect"),
    [
        (b"", "empty"),
        (b"  \n\n", "empty"),
        (b"tiny7\n", "too short"),
        (RAW[:16], "16 bytes that are not text"),
        (RAW + b"\n", "33 bytes that are not text"),
        (HEX[:63].encode(), "63 hex digits"),
        ((HEX + "00").encode(), "66 hex digits"),
        (f"{PASSPHRASE}\n{PASSPHRASE}\n".encode(), "one line"),
    ],
)
def test_bad_key_content_is_a_clear_error_without_key_material(tmp_path, content, expect):
    path = tmp_path / "bad.key"
    path.write_bytes(content)
    with pytest.raises(SigningKeyError) as err:
        load_signing_key(file=path)
    msg = str(err.value)
    assert expect in msg and str(path) in msg
    text = content.decode("latin-1").strip()
    if text:
        assert text not in msg and content.hex() not in msg
    assert isinstance(err.value, FormationError)


def test_missing_sources_are_clear_errors(tmp_path, monkeypatch):
    with pytest.raises(SigningKeyError, match="does not exist"):
        load_signing_key(file=tmp_path / "nope.key")
    with pytest.raises(SigningKeyError, match="is a directory"):
        load_signing_key(file=tmp_path)
    monkeypatch.delenv("SIGNING_TEST_UNSET", raising=False)
    with pytest.raises(SigningKeyError, match="SIGNING_TEST_UNSET is not set"):
        load_signing_key(env="SIGNING_TEST_UNSET")
    monkeypatch.setenv("SIGNING_TEST_EMPTY", "")
    with pytest.raises(SigningKeyError, match="SIGNING_TEST_EMPTY is empty"):
        load_signing_key(env="SIGNING_TEST_EMPTY")
    with pytest.raises(SigningKeyError, match="exactly one"):
        load_signing_key()
    with pytest.raises(SigningKeyError, match="exactly one"):
        load_signing_key(file="a", env="B")
    with pytest.raises(SigningKeyError, match="expected 32 bytes, got 31"):
        SigningKey(RAW[:31])


def test_key_never_shows_itself():
    keys = (
        SigningKey(RAW, "test"),
        SigningKey.from_passphrase(PASSPHRASE),
        parse_signing_key(HEX.encode(), "x"),
    )
    for key in keys:
        texts = [
            repr(key),
            str(key),
            f"{key}",
            f"{key!r}",
            repr([key]),
            repr({"k": key}),
            repr(SigningSetup(key)),
            SigningSetup(key).describe(),
            repr(FrameSigner(key)),
        ]
        for t in texts:
            assert_no_secret(t, key)
        assert key.fingerprint in repr(key) and len(key.fingerprint) == 8
        assert key.fingerprint not in key.secret_bytes().hex()
        with pytest.raises(TypeError):
            pickle.dumps(key)
    assert SigningKey(RAW) == SigningKey(RAW) and SigningKey(RAW) != SigningKey(bytes(32))


# ------------------------------------------------------------------------------ timestamps


def test_timestamp_units_and_epoch():
    assert signing_timestamp(SIGNING_EPOCH_UNIX_S) == 0  # 2015-01-01 00:00:00 UTC
    assert signing_timestamp(SIGNING_EPOCH_UNIX_S + 1.5) == 150_000  # 10 us units
    assert signing_timestamp(0.0) == 0  # never negative
    # what mavutil.setup_signing starts from for the same time
    assert signing_timestamp(T_WALL) == int((T_WALL - 1420070400) * 100 * 1000)


def test_clock_is_strictly_increasing_and_follows_the_wall():
    wall = [T_WALL]
    clock = SigningClock(wall=lambda: wall[0])
    a, b = clock.next(), clock.next()
    assert a == signing_timestamp(T_WALL) and b == a + 1  # same wall time: +1 per frame
    wall[0] += 2.0
    c = clock.next()
    assert c == signing_timestamp(T_WALL + 2.0)  # follows the wall clock
    wall[0] -= 3600.0  # the wall clock steps back an hour: still increasing
    seq = [clock.next() for _ in range(1000)]
    assert seq[0] == c + 1 and all(y == x + 1 for x, y in itertools.pairwise(seq))
    clock.observe(seq[-1] + 10_000)  # a genuine newer frame: we never sign older than it
    assert clock.next() == seq[-1] + 10_001
    clock.observe(5)  # older: ignored
    assert clock.next() == seq[-1] + 10_002


def test_codecs_sharing_a_clock_interleave_increasing_timestamps():
    key = SigningKey(RAW)
    setup = SigningSetup(key, clock=fixed_clock())
    codecs = [MavCodec(255, 190) for _ in range(3)]
    for c in codecs:
        setup.apply(c)
    encoders = [SetpointEncoder(c, k + 1, 1) for k, c in enumerate(codecs)]
    values = (1, 3527, 1, 0.0, 0.0, 0.0, 1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    stamps = []
    for k in range(30):
        frame = codecs[0].encode("HEARTBEAT", HB) if k % 3 == 0 else encoders[k % 3].encode(*values)
        stamps.append(frame_timestamp(frame))
    assert stamps == sorted(set(stamps))


# ------------------------------------------------------------------------------ interop


@pytest.mark.parametrize("link_id", [0, 7])
def test_fast_path_signed_setpoint_is_pymavlinks_sign_packet(link_id):
    key = SigningKey(RAW)
    codec = MavCodec(255, 190)
    codec.enable_signing(key, link_id=link_id, clock=fixed_clock())
    enc = SetpointEncoder(codec, 3, 1)
    ref = pymavlink_signer(RAW, signing_timestamp(T_WALL), link_id)
    cls = message_class("SET_POSITION_TARGET_LOCAL_NED")
    for k in range(300):
        values = (
            k * 50,
            3527 if k % 2 else 3015,
            1 if k % 3 else 8,
            0.5 * k,
            -1.0,
            -10.0,
            1.0 + k,
            -2.0,
            0.25,
            0.01 * k,
            0.0,
            -0.02,
            0.1 * k,
            0.0,
        )
        got = enc.encode(*values)
        want = cls(**sp_fields(values)).pack(ref)  # pymavlink: _pack + sign_packet
        ref.seq = (ref.seq + 1) % 256
        assert got == want, k
    assert got[2] == dialect.MAVLINK_IFLAG_SIGNED and len(got) == 12 + 53 + 13
    assert codec.seq == ref.seq and codec.stats.frames_sent == 300
    assert codec.stats.bytes_sent == 300 * len(got)


def test_fast_path_defers_what_it_does_not_reproduce_and_still_signs():
    key = SigningKey(RAW)
    codec = MavCodec(255, 190)
    codec.enable_signing(key, clock=fixed_clock())
    ref = pymavlink_signer(RAW, signing_timestamp(T_WALL))
    values = (1, 3527, 0, 0.0, 0.0, 0.0, 1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # frame 0: truncated
    got = SetpointEncoder(codec, 3, 1).encode(*values)
    assert got == message_class("SET_POSITION_TARGET_LOCAL_NED")(**sp_fields(values)).pack(ref)
    hb = {
        "type": 6,
        "autopilot": 8,
        "base_mode": 0,
        "custom_mode": 0,
        "system_status": 4,
        "mavlink_version": 3,
    }
    ref.seq += 1
    assert FrameTemplate(codec, "HEARTBEAT", hb).encode() == message_class("HEARTBEAT")(**hb).pack(ref)


def test_our_signed_frames_pass_pymavlinks_check_signature():
    key = SigningKey.from_passphrase(PASSPHRASE)
    codec = MavCodec(255, 190)
    codec.enable_signing(key)  # real wall clock, like a flight
    frames = [
        SetpointEncoder(codec, 2, 1).encode(7, 3527, 1, 0, 0, 0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.1),
        codec.encode(
            "COMMAND_LONG",
            {
                "target_system": 2,
                "target_component": 1,
                "command": 400,
                "confirmation": 0,
                "param1": 1.0,
                "param2": 0.0,
                "param3": 0.0,
                "param4": 0.0,
                "param5": 0.0,
                "param6": 0.0,
                "param7": 0.0,
            },
        ),
        FrameTemplate(
            codec,
            "HEARTBEAT",
            {
                "type": 6,
                "autopilot": 8,
                "base_mode": 0,
                "custom_mode": 0,
                "system_status": 4,
                "mavlink_version": 3,
            },
        ).encode(),
    ]
    checker = pymavlink_receiver(key.secret_bytes())
    for f in frames:  # the third-party verifier, called directly
        assert checker.check_signature(bytearray(f), 255, 190)
    rx = pymavlink_receiver(key.secret_bytes())
    msgs = rx.parse_buffer(b"".join(frames))
    assert [m.get_type() for m in msgs] == ["SET_POSITION_TARGET_LOCAL_NED", "COMMAND_LONG", "HEARTBEAT"]
    assert all(m.get_signed() for m in msgs) and rx.signing.goodsig_count == 3
    wrong = pymavlink_receiver(bytes(32))
    assert [m.get_type() for m in wrong.parse_buffer(frames[1])] == ["BAD_DATA"]


def test_pymavlink_signed_frames_pass_ours():
    key = SigningKey(RAW)
    clock = SigningClock()
    mav = pymavlink_signer(RAW, clock.current(), link_id=3, src=(1, 1))
    lpn = message_class("LOCAL_POSITION_NED")(10, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3)
    frames = [bytes(lpn.pack(mav)) for _ in range(3)]
    verifier = SignatureVerifier(key, clock)
    assert [verifier.check(f) for f in frames] == [None, None, None]
    assert verifier.stats.good == 3 and verifier.streams[(3, 1, 1)] == frame_timestamp(frames[-1])
    codec = MavCodec(255, 190)
    codec.enable_signing(key)
    more = [bytes(lpn.pack(mav)) for _ in range(2)]
    out = PeerDecoder(codec).decode(b"".join(more))  # the router's decoder defers to the codec
    assert [m.get_type() for m in out] == ["LOCAL_POSITION_NED"] * 2
    assert codec.stats.frames_received == 2 and codec.verifier is not None
    assert codec.verifier.stats.good == 2 and codec.stats.bad_signature == 0


def test_verifier_refuses_unsigned_wrong_key_replayed_and_stale_frames():
    key = SigningKey(RAW)
    rejected: list[tuple[str, int]] = []
    codec = MavCodec(1, 1)
    clock = SigningClock()
    codec.enable_signing(key, clock=clock, on_reject=lambda r, m: rejected.append((r, m)))
    hb = message_class("HEARTBEAT")(6, 8, 0, 0, 4, 3)
    now = clock.current()
    unsigned = bytes(hb.pack(dialect.MAVLink(None, 255, 190)))
    wrong = bytes(hb.pack(pymavlink_signer(bytes(range(32)), now, src=(255, 190))))
    good_mav = pymavlink_signer(RAW, now, src=(255, 190))
    good = bytes(hb.pack(good_mav))
    stale = bytes(hb.pack(pymavlink_signer(RAW, now - NEW_STREAM_MAX_AGE - 100_000, src=(254, 190))))
    altered = bytearray(good)
    altered[-1] ^= 1
    assert codec.decode(unsigned) == [] and codec.decode(wrong) == [] and codec.decode(bytes(altered)) == []
    assert len(codec.decode(good)) == 1
    assert codec.decode(good) == []  # the same frame again: a replay
    assert codec.decode(stale) == []  # a new stream more than a minute old: a recording
    assert rejected == [
        ("unsigned", 0),
        ("bad_signature", 0),
        ("bad_signature", 0),
        ("replay", 0),
        ("replay", 0),
    ]
    s = codec.verifier.stats  # type: ignore[union-attr]
    assert (s.good, s.rejected_unsigned, s.rejected_bad_signature, s.rejected_replay) == (1, 1, 2, 2)
    assert codec.stats.bad_signature == 5 and codec.stats.frames_received == 1
    assert codec.stats.invalid == 5


def test_a_forged_future_timestamp_does_not_lock_out_the_genuine_stream():
    # pymavlink's own check records the timestamp before it checks the signature; ours must not
    key = SigningKey(RAW)
    codec = MavCodec(1, 1)
    codec.enable_signing(key)
    now = SigningClock().current()
    hb = message_class("HEARTBEAT")(6, 8, 0, 0, 4, 3)
    forged = bytes(hb.pack(pymavlink_signer(bytes(32), now + 10**9, src=(255, 190))))
    genuine = pymavlink_signer(RAW, now, src=(255, 190))
    assert codec.decode(forged) == []
    assert len(codec.decode(bytes(hb.pack(genuine)))) == 1
    assert len(codec.decode(bytes(hb.pack(genuine)))) == 1


def test_unsigned_input_passes_when_not_required_but_bad_signatures_never_do():
    key = SigningKey(RAW)
    codec = MavCodec(1, 1)
    codec.enable_signing(key, require_signed=False)
    hb = message_class("HEARTBEAT")(6, 8, 0, 0, 4, 3)
    assert len(codec.decode(bytes(hb.pack(dialect.MAVLink(None, 255, 190))))) == 1
    assert codec.decode(bytes(hb.pack(pymavlink_signer(bytes(32), 10**12)))) == []
    s = codec.verifier.stats  # type: ignore[union-attr]
    assert (s.unsigned_accepted, s.rejected_bad_signature) == (1, 1)


def test_signing_off_is_the_plain_fast_path_again():
    codec, ref = MavCodec(255, 190), MavCodec(255, 190)
    codec.enable_signing(SigningKey(RAW))
    codec.disable_signing()
    values = (1, 3527, 1, 0.0, 0.0, 0.0, 1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    got = SetpointEncoder(codec, 3, 1).encode(*values)
    assert got == ref.encode("SET_POSITION_TARGET_LOCAL_NED", sp_fields(values)) and got[2] == 0
    assert not codec.signing and codec.signer is None


def test_frame_signer_matches_pymavlink_for_a_given_timestamp():
    key = SigningKey(RAW)
    mav = pymavlink_signer(RAW, 123_456_789_012, link_id=9)
    msg = message_class("COMMAND_LONG")(2, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    want = bytes(msg.pack(mav))
    unsigned_part = want[:-13]
    assert FrameSigner(key, 9).sign(unsigned_part, 123_456_789_012) == want
    link, low, high = struct.unpack("<BIH", want[-13:-6])
    assert (link, low | high << 32) == (9, 123_456_789_012)


# ------------------------------------------------------------------------------ schema, CLIs


def test_signing_config_needs_exactly_one_source():
    assert FlightConfig().signing is None
    assert SigningConfig(key_env="MAVLINK_KEY").link_id == 0
    assert SigningConfig(key_file="keys/fleet.key", link_id=3).key_file == "keys/fleet.key"
    for bad in (
        {},
        {"key_env": "A", "key_file": "b"},
        {"key_env": "1BAD"},
        {"key_env": "A", "link_id": 256},
        {"key_env": "A", "key": "00" * 32},
    ):
        with pytest.raises(ValidationError):
            SigningConfig(**bad)


def test_fly_cli_refuses_a_bad_key_as_bad_input_without_showing_it(tmp_path, monkeypatch):
    monkeypatch.setenv("SIGNING_TEST_SHORT", "abc")
    runner = CliRunner()
    res = runner.invoke(
        cli,
        [
            "fly",
            str(MISSIONS / "diamond.yaml"),
            "--quiet",
            "--out",
            str(tmp_path),
            "--signing-key-env",
            "SIGNING_TEST_SHORT",
        ],
    )
    assert res.exit_code == 2 and "too short" in res.output and "abc" not in res.output
    res = runner.invoke(
        cli,
        [
            "fly",
            str(MISSIONS / "diamond.yaml"),
            "--quiet",
            "--out",
            str(tmp_path),
            "--signing-key-env",
            "A",
            "--signing-key-file",
            "b",
        ],
    )
    assert res.exit_code == 2 and "not both" in res.output
    res = runner.invoke(
        cli,
        [
            "fly",
            str(MISSIONS / "diamond.yaml"),
            "--quiet",
            "--out",
            str(tmp_path),
            "--signing-key-file",
            str(tmp_path / "missing.key"),
        ],
    )
    assert res.exit_code == 2 and "does not exist" in res.output


def test_stub_cli_signing_options(monkeypatch):
    monkeypatch.setenv("SIGNING_TEST_KEY", PASSPHRASE)
    args = build_parser().parse_args(
        [
            "--vehicles",
            "2",
            "--vehicle-port",
            "0",
            "--signing-key-env",
            "SIGNING_TEST_KEY",
            "--require-signing",
        ]
    )
    fleet = fleet_from_args(args)
    try:
        assert fleet.signing is not None and fleet.signing.require_signed
        assert all(v.codec.signing for v in fleet.vehicles)
        assert_no_secret(fleet.signing.describe(), fleet.signing.key)
    finally:
        fleet.close()
    with pytest.raises(FormationError, match="needs --signing-key-file"):
        fleet_from_args(build_parser().parse_args(["--vehicles", "1", "--require-signing"]))
    with pytest.raises(SystemExit):  # argparse: the two key sources exclude each other
        build_parser().parse_args(["--vehicles", "1", "--signing-key-env", "A", "--signing-key-file", "b"])


# ------------------------------------------------------------------------------ the stub


def signed_fleet(require: bool = True):
    key = SigningKey.from_passphrase(PASSPHRASE)
    spec = VehicleSpec(1, GeoPoint(47.0, 8.0, 400.0), None, {}, 1.0)
    fleet = Fleet(
        "ardupilot", [spec], transport="memory", seed=1, signing=SigningSetup(key, require_signed=require)
    )
    gcs = GcsClient(fleet.client_link(1), 1)
    SigningSetup(key, link_id=1).apply(gcs.codec)  # the real GCS: same key
    intruder = MavCodec(255, 190)  # spoofs the GCS's ids, has no key
    return fleet, gcs, intruder, key


def command_frame(codec: MavCodec, command: int, *params: float) -> bytes:
    p = [*params, *([0.0] * (7 - len(params)))]
    return codec.encode(
        "COMMAND_LONG",
        {
            "target_system": 1,
            "target_component": 1,
            "command": command,
            "confirmation": 0,
            **{f"param{i + 1}": p[i] for i in range(7)},
        },
    )


def test_stub_requiring_signatures_obeys_only_the_key_holder():
    fleet, gcs, intruder, _ = signed_fleet()
    link = fleet.client_link(1)
    v = fleet.vehicle(1)
    fleet.advance(1.5)
    # the intruder: GUIDED, arm, then a flood of setpoints, all unsigned
    link.send(command_frame(intruder, 176, 1, 4))
    link.send(command_frame(intruder, 400, 1, 21196))
    for _ in range(10):
        link.send(
            intruder.encode(
                "SET_POSITION_TARGET_LOCAL_NED",
                sp_fields((0, 3527, 1, 0.0, 0.0, 0.0, 5.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0), target=1),
            )
        )
    link.send(intruder.encode("HEARTBEAT", HB))
    fleet.advance(0.5)
    assert not v.armed and v.mode == 0 and v.gcs_seen_at is None
    assert v.counters.rejected_unsigned == 13 and v.counters.sp_applied == 0
    assert v.codec.stats.bad_signature == 13 and v.counters.handled == 0
    # the key holder is obeyed
    gcs.command(176, 1, 4)
    fleet.advance(1.5)
    assert v.mode == 4
    msgs = gcs.drain()
    assert gcs.acks(176) == [0]  # only ours was answered
    # one text at once, then one summary a second later (heartbeats are not reported)
    assert gcs.texts() == [
        "Signing: refused unsigned COMMAND_LONG",
        "Signing: refused unsigned SET_POSITION_TARGET_LOCAL_NED (+10)",
    ]
    assert all(m.get_signed() for m in msgs)  # the stub signs its telemetry
    assert gcs.codec.stats.bad_signature == 0


def test_stub_refuses_wrong_key_and_replays_and_rate_limits_its_texts():
    fleet, gcs, _, key = signed_fleet()
    link = fleet.client_link(1)
    v = fleet.vehicle(1)
    fleet.advance(1.5)
    other = MavCodec(255, 190)
    other.enable_signing(SigningKey(bytes(32)))
    for _ in range(3):
        link.send(command_frame(other, 400, 1, 21196))  # wrong key: a forged arm
        fleet.advance(0.4)
    recorded = command_frame(gcs.codec, 511, 33, 100_000)  # genuine: a harmless interval request
    link.send(recorded)
    fleet.advance(0.1)
    link.send(recorded)  # captured and sent again
    fleet.advance(1.1)
    assert not v.armed
    c = v.counters
    assert (c.rejected_bad_signature, c.rejected_replay, c.rejected_unsigned) == (3, 1, 0)
    gcs.drain()
    assert gcs.acks(511) == [0] and gcs.acks(400) == []
    texts = gcs.texts()
    # forged commands at 1.5, 1.9, 2.3 s and a replay at 2.8 s: texts at 1.5, 2.5 and 3.5 s,
    # never more than one per second
    assert texts == [
        "Signing: refused bad-signature COMMAND_LONG",
        "Signing: refused bad-signature COMMAND_LONG (+1)",
        "Signing: refused replayed COMMAND_LONG",
    ]
    assert_no_secret(" ".join(texts), key)


def test_stub_with_a_key_but_not_requiring_accepts_unsigned():
    fleet, _, intruder, _ = signed_fleet(require=False)
    fleet.advance(1.5)
    fleet.client_link(1).send(command_frame(intruder, 176, 1, 4))
    fleet.advance(0.5)
    assert fleet.vehicle(1).mode == 4 and fleet.vehicle(1).counters.rejected_unsigned == 0
