"""Fast path for the hot MAVLink traffic of a formation flight, byte-exact with pymavlink.

At 20 Hz setpoints and ~40 telemetry messages per vehicle-second, pymavlink's generic
parser (~7.5 us per frame: a bytearray buffer, a message object, a header object) and
encoder (a message object and a field dict per setpoint) dominate the orchestrator's
loop. This module handles the few message types that make up almost all of that traffic
with ``struct`` and the compiled X.25 CRC, and leaves every other byte to the peer's
:class:`~gcs_formation.mavlink.codec.MavCodec`:

* :class:`PeerDecoder` walks a UDP datagram frame by frame. A MAVLink 2 frame with no
  incompatibility flags whose message id is HEARTBEAT, LOCAL_POSITION_NED or
  GLOBAL_POSITION_INT is CRC-checked (CRC extra included) and unpacked here into a
  :data:`FastFrame`; anything else at a frame boundary (another message, a signed
  frame, unknown flags) is handed to the codec as that one frame, and anything that is
  not a whole MAVLink 2 frame (garbage, MAVLink 1, a truncated tail) is handed to the
  codec with the rest of the datagram. pymavlink's parser cuts a datagram at exactly the
  same boundaries (the header's length, plus 13 bytes when signed) and starts afresh at
  each one, so decoded messages, their order and every :class:`CodecStats` counter
  (bad CRC, truncated, garbage runs, bad frames, unknown ids) are exactly those of
  ``codec.decode(datagram)``; frames with a bad CRC are counted and skipped, never
  raised. Stream links (TCP, serial: ``codec.datagram_mode`` False) go to the codec
  untouched, since a frame may span reads there, and so does everything from a peer whose
  codec holds a signing key (pymavlink then verifies signatures and refuses unsigned
  frames; without a key it accepts signed frames unverified, and so does the fast path,
  by handing them to it).
* :class:`SetpointEncoder` packs SET_POSITION_TARGET_LOCAL_NED for one target into a
  preallocated frame with the codec's own sequence number, system and component ids and
  CRC; it yields exactly the bytes of ``codec.encode`` (golden-tested), and defers to it
  for what it does not reproduce (a zero last payload byte that MAVLink 2 would
  truncate). When the codec signs (:meth:`MavCodec.enable_signing`) it packs the frame
  with the signed flag and appends the codec signer's signature: the bytes of pymavlink's
  ``sign_packet`` for the same timestamp (golden-tested); the unsigned path is unchanged.
* :class:`FrameTemplate` repeats one constant message (the GCS HEARTBEAT) encoded once by
  pymavlink, patching only the sequence number and the CRC per send (signed, 1 Hz: it
  defers to the codec).

Field layouts and CRC extras are read from pymavlink's generated classes, not copied.
The CRC is pymavlink's own ``fastcrc`` function: without that package
(:func:`~gcs_formation.mavlink.codec.fast_crc_active` is False, and ``fly`` warns)
:data:`FAST_PATH_AVAILABLE` is False and every class here defers to the codec.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from typing import Any, cast

from gcs_formation.autopilots.mavlink_ids import (
    MSG_GLOBAL_POSITION_INT,
    MSG_HEARTBEAT,
    MSG_LOCAL_POSITION_NED,
    MSG_SET_POSITION_TARGET_LOCAL_NED,
)
from gcs_formation.mavlink.codec import MavCodec, dialect, fast_crc_active, message_class

# pymavlink's own handle on fastcrc's CRC-16/MCRF4XX (None without fastcrc), so that the
# fast path is on exactly when codec.fast_crc_active() says so: one check, one warning (fly)
_mcrf4xx = getattr(dialect, "mcrf4xx", None)

__all__ = [
    "FAST_PATH_AVAILABLE",
    "HOT_MESSAGE_IDS",
    "MSG_GLOBAL_POSITION_INT",
    "MSG_HEARTBEAT",
    "MSG_LOCAL_POSITION_NED",
    "MSG_SET_POSITION_TARGET_LOCAL_NED",
    "FastFrame",
    "FrameTemplate",
    "PeerDecoder",
    "SetpointEncoder",
    "x25_crc",
]

_STX_V2 = 0xFD
_HEADER_LEN = dialect.HEADER_LEN_V2  # 10
_MIN_FRAME = _HEADER_LEN + 2  # header + CRC, empty payload
_IFLAG_SIGNED = dialect.MAVLINK_IFLAG_SIGNED
_SIGNATURE_LEN = dialect.MAVLINK_SIGNATURE_BLOCK_LEN

_HEADER = struct.Struct("<BBBBBBBHB")  # stx, len, incompat, compat, seq, sysid, compid, msgid
_ZEROS = tuple(bytes(k) for k in range(256))

FAST_PATH_AVAILABLE: bool = fast_crc_active() and float(dialect.WIRE_PROTOCOL_VERSION) == 2.0

# A hot frame as decoded here: (msg_id, src_system, src_component, fields, start, end).
# ``fields`` is the payload in *wire* order (pymavlink's ``ordered_fieldnames``), and
# data[start:end] is the whole frame (what a tlog records).
FastFrame = tuple[int, int, int, tuple[Any, ...], int, int]


def _wire_spec(name: str) -> tuple[bytes, struct.Struct, int]:
    """(CRC extra as one byte, payload unpacker, payload size) of message ``name``."""
    cls = message_class(name)
    if any(n != 1 for n in cls.lengths):
        raise ValueError(f"{name} has array fields; the fast path only unpacks scalars")
    unpacker = struct.Struct(cls.unpacker.format)
    return bytes([cls.crc_extra]), unpacker, unpacker.size


HOT_MESSAGE_IDS: dict[int, tuple[bytes, struct.Struct, int]] = {
    MSG_HEARTBEAT: _wire_spec("HEARTBEAT"),
    MSG_LOCAL_POSITION_NED: _wire_spec("LOCAL_POSITION_NED"),
    MSG_GLOBAL_POSITION_INT: _wire_spec("GLOBAL_POSITION_INT"),
}
# The wire orders the session and the encoder rely on; a dialect that differs must fail
# loudly at import, not mis-assign fields.
for _name, _order in {
    "HEARTBEAT": ["custom_mode", "type", "autopilot", "base_mode", "system_status", "mavlink_version"],
    "LOCAL_POSITION_NED": ["time_boot_ms", "x", "y", "z", "vx", "vy", "vz"],
    "GLOBAL_POSITION_INT": ["time_boot_ms", "lat", "lon", "alt", "relative_alt", "vx", "vy", "vz", "hdg"],
    "SET_POSITION_TARGET_LOCAL_NED": [
        "time_boot_ms",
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
        "type_mask",
        "target_system",
        "target_component",
        "coordinate_frame",
    ],
}.items():
    if message_class(_name).ordered_fieldnames != _order:  # pragma: no cover - dialect change
        raise ImportError(f"pymavlink's {_name} wire order is {message_class(_name).ordered_fieldnames}")


def x25_crc(data: bytes, crc_extra: int | None = None) -> int:
    """MAVLink's CRC-16/MCRF4XX of ``data`` (then of the CRC-extra byte, if given)."""
    if _mcrf4xx is None:
        crc = dialect.x25crc(bytes(data))
        if crc_extra is not None:
            crc.accumulate(bytes([crc_extra]))
        return int(crc.crc)
    crc = _mcrf4xx(data, 0xFFFF)
    return crc if crc_extra is None else _mcrf4xx(bytes([crc_extra]), crc)


class PeerDecoder:
    """Datagram decoder for one peer: hot frames here, every other byte through ``codec``.

    Args:
        codec: the peer's codec; its :attr:`~MavCodec.stats` count fast frames too.
    """

    __slots__ = ("codec", "enabled")

    def __init__(self, codec: MavCodec) -> None:
        self.codec = codec
        self.enabled = FAST_PATH_AVAILABLE

    def decode(self, data: bytes) -> list[Any]:
        """Every valid message of ``data`` in order: a :data:`FastFrame` tuple for the hot
        messages, a pymavlink message for the others; invalid input counted, never raised."""
        codec = self.codec
        if not (self.enabled and codec.datagram_mode) or codec._mav.signing.secret_key is not None:
            # stream links keep partial frames; with a signing key the codec decides which
            # frames (signed or not) are acceptable
            return codec.decode(data)
        # enabled implies FAST_PATH_AVAILABLE, hence fastcrc: _mcrf4xx is not None here
        crc16 = cast("Callable[..., int]", _mcrf4xx)
        hot = HOT_MESSAGE_IDS
        header = _HEADER.unpack_from
        out: list[Any] = []
        n = len(data)
        off = 0
        good = 0
        used = 0  # bytes handled here (the codec counts what it is given)
        bad_crc = 0
        while n - off >= _MIN_FRAME:
            stx, mlen, flags, _, _, sysid, compid, msg_id, msg_id_high = header(data, off)
            if stx != _STX_V2:
                break
            end = off + _MIN_FRAME + mlen
            if flags & _IFLAG_SIGNED:
                end += _SIGNATURE_LEN
            if end > n:
                break  # truncated: the codec counts it
            spec = None if flags or msg_id_high else hot.get(msg_id)
            if spec is None:
                # another message, a signed frame (the codec knows the signing setup) or
                # unknown incompatibility flags (the codec rejects them): that one frame.
                out += codec.decode(data[off:end])
                off = end
                continue
            extra, unpacker, size = spec
            used += end - off
            if (
                crc16(extra, crc16(data[off + 1 : end - 2])) != data[end - 2] | data[end - 1] << 8
                and not dialect.MAVLINK_IGNORE_CRC
            ):
                bad_crc += 1
                off = end
                continue
            if mlen >= size:
                fields = unpacker.unpack_from(data, off + _HEADER_LEN)
            else:  # MAVLink 2 strips trailing zero bytes of the payload: put them back
                fields = unpacker.unpack(data[off + _HEADER_LEN : end - 2] + _ZEROS[size - mlen])
            out.append((msg_id, sysid, compid, fields, off, end))
            good += 1
            off = end
        if off < n:
            # not a whole MAVLink 2 frame here: garbage, MAVLink 1 or a truncated tail
            out += codec.decode(data[off:] if off else data)
        if used:
            stats = codec.stats
            stats.frames_received += good
            stats.bytes_received += used
            if bad_crc:
                stats.bad_crc += bad_crc
        return out


class SetpointEncoder:
    """SET_POSITION_TARGET_LOCAL_NED frames to one target, through ``codec``'s sequence.

    The frame is packed into a preallocated buffer: header (with the codec's next sequence
    number and source ids), payload in wire order, CRC over both plus the CRC extra.
    """

    __slots__ = (
        "_buf",
        "_crc_view",
        "_pack",
        "_sbuf",
        "_scrc_view",
        "codec",
        "enabled",
        "target_component",
        "target_system",
    )

    _FORMAT = "<BBBBBBBHB" + message_class("SET_POSITION_TARGET_LOCAL_NED").unpacker.format[1:] + "B"
    _PAYLOAD_LEN = message_class("SET_POSITION_TARGET_LOCAL_NED").unpacker.size  # 53
    _CRC_EXTRA = message_class("SET_POSITION_TARGET_LOCAL_NED").crc_extra
    _FRAME_LEN = _MIN_FRAME + _PAYLOAD_LEN
    _STRUCT = struct.Struct(_FORMAT)

    def __init__(self, codec: MavCodec, target_system: int, target_component: int = 1) -> None:
        self.codec = codec
        self.target_system = int(target_system)
        self.target_component = int(target_component)
        self.enabled = FAST_PATH_AVAILABLE
        self._pack = self._STRUCT.pack_into
        self._buf = bytearray(self._FRAME_LEN)
        # header and payload without the STX, then the CRC-extra byte where the CRC goes
        self._crc_view = memoryview(self._buf)[1 : self._FRAME_LEN - 1]
        # the signed frame's buffer (flag 0x01 in the header), made on first use
        self._sbuf: bytearray | None = None
        self._scrc_view: memoryview | None = None

    def encode(
        self,
        time_boot_ms: int,
        type_mask: int,
        coordinate_frame: int,
        x: float,
        y: float,
        z: float,
        vx: float,
        vy: float,
        vz: float,
        afx: float,
        afy: float,
        afz: float,
        yaw: float,
        yaw_rate: float,
    ) -> bytes:
        """One frame; advances the codec's sequence number. Values as in the MAVLink XML
        (floats are packed as float32, so the caller's doubles are rounded as pymavlink does)."""
        codec = self.codec
        mav = codec._mav
        signer = None
        if not self.enabled or coordinate_frame == 0 or mav.signing.sign_outgoing:
            # MAVLink 2 would strip the zero last byte, or the frame needs a signature:
            # ours when the codec has a signer (pymavlink's _pack + sign_packet byte for
            # byte), else pymavlink's (set up by hand)
            if self.enabled and coordinate_frame != 0 and codec.signer is not None:
                signer = codec.signer
            else:
                return codec.encode(
                    "SET_POSITION_TARGET_LOCAL_NED",
                    {
                        "time_boot_ms": time_boot_ms,
                        "target_system": self.target_system,
                        "target_component": self.target_component,
                        "coordinate_frame": coordinate_frame,
                        "type_mask": type_mask,
                        "x": x,
                        "y": y,
                        "z": z,
                        "vx": vx,
                        "vy": vy,
                        "vz": vz,
                        "afx": afx,
                        "afy": afy,
                        "afz": afz,
                        "yaw": yaw,
                        "yaw_rate": yaw_rate,
                    },
                )
        crc_view: memoryview | None
        if signer is None:
            buf, crc_view, flags = self._buf, self._crc_view, 0
        else:
            if self._sbuf is None:
                self._sbuf = bytearray(self._FRAME_LEN)
                self._scrc_view = memoryview(self._sbuf)[1 : self._FRAME_LEN - 1]
            buf, crc_view, flags = self._sbuf, self._scrc_view, _IFLAG_SIGNED  # flag is under the CRC
        seq = mav.seq
        self._pack(
            buf,
            0,
            _STX_V2,
            self._PAYLOAD_LEN,
            flags,
            0,
            seq,
            mav.srcSystem,
            mav.srcComponent,
            MSG_SET_POSITION_TARGET_LOCAL_NED,
            0,
            time_boot_ms,
            x,
            y,
            z,
            vx,
            vy,
            vz,
            afx,
            afy,
            afz,
            yaw,
            yaw_rate,
            type_mask,
            self.target_system,
            self.target_component,
            coordinate_frame,
            self._CRC_EXTRA,
        )
        crc = _mcrf4xx(crc_view, 0xFFFF)  # type: ignore[misc]  # not None: the fast path needs fastcrc
        buf[-2] = crc & 0xFF
        buf[-1] = crc >> 8
        frame = bytes(buf) if signer is None else signer.sign(buf)
        mav.seq = (seq + 1) % 256
        stats = codec.stats
        stats.frames_sent += 1
        stats.bytes_sent += len(frame)
        return frame


class FrameTemplate:
    """One constant message (fixed fields) re-sent through ``codec``'s sequence numbers.

    pymavlink encodes it once (again if the codec's source ids change); each
    :meth:`encode` patches the sequence number in and recomputes the CRC, which gives the
    bytes ``codec.encode(name, fields)`` would.
    """

    __slots__ = ("_buf", "_crc_view", "_src", "codec", "enabled", "fields", "name")

    def __init__(self, codec: MavCodec, name: str, fields: dict[str, Any]) -> None:
        self.codec = codec
        self.name = name
        self.fields = dict(fields)
        self._src: tuple[int, int] | None = None
        self._buf = bytearray()
        self._crc_view: memoryview | None = None
        self.enabled = FAST_PATH_AVAILABLE and not codec._mav.signing.sign_outgoing

    def _build(self, src: tuple[int, int]) -> None:
        if self._crc_view is not None:
            self._crc_view.release()
        proto = MavCodec(src[0], src[1])
        frame = bytearray(proto.encode(self.name, self.fields))
        # the CRC-extra byte goes where the CRC sits, so one CRC call covers both
        frame[-2] = message_class(self.name).crc_extra
        self._buf = frame
        self._crc_view = memoryview(frame)[1 : len(frame) - 1]
        self._src = src

    def encode(self) -> bytes:
        """The message as the next frame of the codec; advances its sequence number."""
        codec = self.codec
        mav = codec._mav
        if not self.enabled or mav.signing.sign_outgoing:
            return codec.encode(self.name, self.fields)
        src = (mav.srcSystem, mav.srcComponent)
        if src != self._src:
            self._build(src)
        buf = self._buf
        seq = mav.seq
        buf[4] = seq
        extra = buf[-2]
        crc = _mcrf4xx(self._crc_view, 0xFFFF)  # type: ignore[misc]  # not None when enabled
        buf[-2] = crc & 0xFF
        buf[-1] = crc >> 8
        frame = bytes(buf)
        buf[-2] = extra
        mav.seq = (seq + 1) % 256
        stats = codec.stats
        stats.frames_sent += 1
        stats.bytes_sent += len(frame)
        return frame
