"""MAVLink 2 codec: one pymavlink ``MAVLink`` object per peer, encode/decode only.

No ``mavutil`` here (it selects dialects from environment variables at import time and
keeps globals). We import the generated ``ardupilotmega`` v2.0 dialect directly: it is a
superset of ``common`` and so covers both ArduPilot and PX4 traffic.

Each :class:`MavCodec` owns its sequence number and its partial-frame buffer. UDP links
use *datagram mode*: a frame never spans datagrams (ArduPilot and PX4 send whole frames
per datagram), so whatever is left at the end of a datagram is a truncated frame, counted
and dropped, and it cannot swallow the first frame of the next datagram. Stream links
(TCP, serial) use stream mode and keep the partial frame until more bytes arrive.

Decoding never raises: random bytes, bad CRC, truncated frames and unknown message ids are
counted in :class:`CodecStats` and skipped.

Signing (:meth:`MavCodec.enable_signing`, see :mod:`~gcs_formation.mavlink.signing`):
every frame we encode is signed by pymavlink with a timestamp from the shared
:class:`~gcs_formation.mavlink.signing.SigningClock`, and every frame we decode is checked
by our :class:`~gcs_formation.mavlink.signing.SignatureVerifier` (installed in place of
pymavlink's check); refused frames are counted in ``bad_signature``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as dialect

from gcs_formation.mavlink.signing import FrameSigner, SignatureVerifier, SigningClock, SigningKey

__all__ = ["CodecStats", "MavCodec", "dialect", "fast_crc_active", "message_class"]

_BY_NAME: dict[str, type[Any]] = {cls.msgname: cls for cls in dialect.mavlink_map.values()}


def fast_crc_active() -> bool:
    """True when pymavlink computes its X.25 CRC with the compiled ``fastcrc`` package.

    Without it pymavlink falls back to a pure-Python CRC loop, which makes every encode
    and decode several times slower (it matters for the stub's capacity benchmark).
    """
    return getattr(dialect, "mcrf4xx", None) is not None


def message_class(name: str) -> type[Any]:
    """The pymavlink message class for a message name such as ``"HEARTBEAT"``."""
    try:
        return _BY_NAME[name]
    except KeyError:
        raise KeyError(f"unknown MAVLink message {name!r}") from None


@dataclass
class CodecStats:
    """Counters of one codec; every invalid input lands in exactly one bucket."""

    frames_sent: int = 0
    bytes_sent: int = 0
    frames_received: int = 0
    bytes_received: int = 0
    bad_crc: int = 0  # frame-shaped but checksum wrong (includes unknown CRC extra)
    bad_frame: int = 0  # other malformed frames (length, flags, payload)
    garbage_bytes_runs: int = 0  # runs of bytes that do not start a frame
    truncated: int = 0  # datagram ended inside a frame
    unknown_id: int = 0  # valid frame of a message id the dialect does not know
    decode_errors: int = 0  # anything else pymavlink raised
    bad_signature: int = 0  # signing on: unsigned (if required), wrongly signed or replayed

    @property
    def invalid(self) -> int:
        """Total invalid inputs seen."""
        return (
            self.bad_crc
            + self.bad_frame
            + self.garbage_bytes_runs
            + self.truncated
            + self.unknown_id
            + self.decode_errors
            + self.bad_signature
        )


class MavCodec:
    """Encoder/decoder for one peer.

    Args:
        src_system: our MAVLink system id (1..255) written into every frame we encode.
        src_component: our component id (1 = autopilot, 190 = mission planner/GCS).
        datagram_mode: drop partial frames at the end of each :meth:`decode` call (UDP).
    """

    def __init__(self, src_system: int, src_component: int, *, datagram_mode: bool = True) -> None:
        self._mav = dialect.MAVLink(None, srcSystem=src_system, srcComponent=src_component)
        self._mav.robust_parsing = True  # return bad-data objects instead of raising
        self.datagram_mode = datagram_mode
        self.stats = CodecStats()
        #: signs our frames when signing is on (the fast path uses it too), else None
        self.signer: FrameSigner | None = None
        #: checks incoming signatures when signing is on, else None
        self.verifier: SignatureVerifier | None = None

    # ------------------------------------------------------------------ signing
    def enable_signing(
        self,
        key: SigningKey,
        *,
        link_id: int = 0,
        clock: SigningClock | None = None,
        require_signed: bool = True,
        on_reject: Callable[[str, int], None] | None = None,
    ) -> None:
        """Sign every frame we encode; verify every signed frame we decode.

        Args:
            key: the 32-byte secret key.
            link_id: our link id in the signatures (0..255).
            clock: timestamp source; share one between the codecs of a process.
            require_signed: refuse unsigned incoming frames (counted in ``bad_signature``).
            on_reject: ``(reason, msg_id)`` for each refused frame (see
                :class:`~gcs_formation.mavlink.signing.SignatureVerifier`).
        """
        clock = clock if clock is not None else SigningClock()
        self.signer = FrameSigner(key, link_id, clock)
        self.verifier = SignatureVerifier(key, clock, require_signed=require_signed, on_reject=on_reject)
        sig = self._mav.signing
        sig.secret_key = key.secret_bytes()
        sig.link_id = self.signer.link_id
        sig.sign_outgoing = True
        sig.timestamp = clock.current()
        self.verifier.attach(self._mav)

    def disable_signing(self) -> None:
        """Back to unsigned frames, and signed input accepted unverified."""
        self.signer = self.verifier = None
        sig = self._mav.signing
        sig.secret_key = None
        sig.sign_outgoing = False
        sig.allow_unsigned_callback = None
        sig.link_id = 0
        sig.timestamp = 0
        self._mav.__dict__.pop("check_signature", None)

    @property
    def signing(self) -> bool:
        """True when our frames are signed."""
        return self.signer is not None

    @property
    def src_system(self) -> int:
        return int(self._mav.srcSystem)

    @src_system.setter
    def src_system(self, value: int) -> None:
        self._mav.srcSystem = int(value)

    @property
    def seq(self) -> int:
        """Sequence number of the next frame we encode (0..255)."""
        return int(self._mav.seq)

    @seq.setter
    def seq(self, value: int) -> None:
        self._mav.seq = int(value) % 256

    # ------------------------------------------------------------------ encode
    def pack(self, msg: Any) -> bytes:
        """Encode a pymavlink message object as one MAVLink 2 frame; advances ``seq``."""
        if self.signer is not None:
            # pymavlink signs with mav.signing.timestamp: take it from the shared clock
            self._mav.signing.timestamp = self.signer.clock.next()
        buf = msg.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) % 256
        self.stats.frames_sent += 1
        self.stats.bytes_sent += len(buf)
        return bytes(buf)

    def encode(self, name: str, fields: dict[str, Any]) -> bytes:
        """Encode message ``name`` from a field dict (names as in the MAVLink XML)."""
        return self.pack(message_class(name)(**fields))

    # ------------------------------------------------------------------ decode
    def decode(self, data: bytes) -> list[Any]:
        """Decode every valid message in ``data``; invalid input is counted, never raised."""
        self.stats.bytes_received += len(data)
        out: list[Any] = []
        mav = self._mav
        try:
            msgs = mav.parse_buffer(data) or []
        except Exception:  # pymavlink can raise on pathological input; never crash
            self.stats.decode_errors += 1
            msgs = []
            self._reset()
        for m in msgs:
            kind = type(m).__name__
            if kind == "MAVLink_bad_data":
                reason = str(getattr(m, "reason", ""))
                if "prefix" in reason:
                    self.stats.garbage_bytes_runs += 1
                elif "CRC" in reason:
                    self.stats.bad_crc += 1
                elif reason == "Invalid signature":
                    self.stats.bad_signature += 1
                else:
                    self.stats.bad_frame += 1
            elif kind == "MAVLink_unknown":
                self.stats.unknown_id += 1
            else:
                out.append(m)
        if self.datagram_mode and mav.buf_len() > 0:
            self.stats.truncated += 1
            self._reset()
        self.stats.frames_received += len(out)
        return out

    def _reset(self) -> None:
        mav = self._mav
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = dialect.HEADER_LEN_V1 + 2
        mav.have_prefix_error = False
