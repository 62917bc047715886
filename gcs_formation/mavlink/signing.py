"""MAVLink 2 message signing: the secret key, timestamps, signing and verification.

A signed MAVLink 2 frame has incompatibility flag 0x01 set (before the CRC is computed)
and a 13-byte signature block after the CRC::

    link_id (1 byte) | timestamp (6 bytes, little-endian) | signature (6 bytes)

``timestamp`` counts 10 us units since 2015-01-01 00:00:00 UTC, and ``signature`` is the
first 6 bytes of SHA-256(secret_key + header + payload + CRC + link_id + timestamp), the
key being 32 bytes. This is what pymavlink's ``MAVLink_message.sign_packet`` and
``MAVLink.check_signature`` do, and what ArduPilot and PX4 implement; the tests check
our frames against pymavlink byte for byte.

Keys (:func:`load_signing_key`) come from a file or an environment variable, never from
the command line or the mission file itself. Accepted formats, tried in this order:

* exactly 32 bytes that are not text: the raw key (``head -c 32 /dev/urandom > key``);
* 64 hexadecimal digits (surrounding white space ignored): the raw key in hex;
* one line of text, at least :data:`MIN_PASSPHRASE_CHARS` characters: a passphrase, and
  the key is SHA-256 of it, as ArduPilot's and MAVProxy's ``signing setup PASSPHRASE``.

A :class:`SigningKey` never shows its bytes: ``repr``/``str`` give where it came from and
a short fingerprint (a hash of the key, not the key), it refuses to be pickled, and every
error raised here names the file or variable and a length, never its content.

Timestamps: a receiver keeps, per stream (link id, system id, component id), the newest
timestamp it accepted and refuses anything not newer (a replay); a stream it has not
seen must not be more than :data:`NEW_STREAM_MAX_AGE` (1 minute, as pymavlink) behind
its own clock. :class:`SigningClock` hands out strictly increasing timestamps that
follow the wall clock, shared by every codec of a process so that all frames of one
(link id, system id, component id) stream increase together. Consequences, as for every
MAVLink 2 signer: frames reordered on the way are refused as replays (the stub's
``--reorder`` fault does that), and an autopilot whose signing clock is more than a
minute behind ours (no GPS time yet) is heard only once it has received one of our
frames (it then moves its clock up to ours, as ArduPilot and pymavlink do).

:class:`SignatureVerifier` checks the signature *before* it looks at or records the
timestamp: pymavlink's own ``check_signature`` records the timestamp of a frame whose
signature then fails, so one forged frame stamped far in the future would make every
genuine frame of that stream look like a replay. :meth:`SignatureVerifier.attach`
installs it in a pymavlink ``MAVLink`` object in place of pymavlink's.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gcs_formation.errors import FormationError

__all__ = [
    "KEY_LEN",
    "MIN_PASSPHRASE_CHARS",
    "NEW_STREAM_MAX_AGE",
    "REJECT_BAD_SIGNATURE",
    "REJECT_REPLAY",
    "REJECT_UNSIGNED",
    "SIGNATURE_BLOCK_LEN",
    "SIGNING_EPOCH_UNIX_S",
    "FrameSigner",
    "SignatureStats",
    "SignatureVerifier",
    "SigningClock",
    "SigningKey",
    "SigningKeyError",
    "SigningSetup",
    "frame_timestamp",
    "load_signing_key",
    "parse_signing_key",
    "signing_timestamp",
]

KEY_LEN = 32  # bytes
SIGNATURE_BLOCK_LEN = 13  # link id + 6-byte timestamp + 6-byte signature
IFLAG_SIGNED = 0x01
SIGNING_EPOCH_UNIX_S = 1_420_070_400  # 2015-01-01 00:00:00 UTC [s since the Unix epoch]
TICKS_PER_S = 100_000  # signing timestamps count 10 us units
TIMESTAMP_MASK = (1 << 48) - 1
#: a stream not seen before may start at most this far behind our clock [10 us] (pymavlink)
NEW_STREAM_MAX_AGE = 60 * TICKS_PER_S
MIN_PASSPHRASE_CHARS = 8
MAX_KEY_FILE_BYTES = 4096  # a key file is tiny; refuse to slurp anything large

_LINK_TS = struct.Struct("<BIH")  # link id, timestamp low 32 bits, high 16 bits
_HEX = frozenset("0123456789abcdefABCDEF")

REJECT_UNSIGNED = "unsigned"
REJECT_BAD_SIGNATURE = "bad_signature"
REJECT_REPLAY = "replay"  # timestamp not newer than the stream's, or a new stream too old


class SigningKeyError(FormationError):
    """A signing key could not be loaded. The message never contains key material."""


# ----------------------------------------------------------------------------- keys


class SigningKey:
    """A 32-byte MAVLink 2 signing key that does not show itself.

    Args:
        secret: the 32 key bytes.
        source: where it came from, for messages (``"file /etc/key"``, ``"env VAR"``);
            never the key.
    """

    __slots__ = ("_secret", "source")

    def __init__(self, secret: bytes, source: str = "memory") -> None:
        if not isinstance(secret, (bytes, bytearray)) or len(secret) != KEY_LEN:
            n = len(secret) if isinstance(secret, (bytes, bytearray)) else type(secret).__name__
            raise SigningKeyError(f"signing key from {source}: expected {KEY_LEN} bytes, got {n}")
        self._secret = bytes(secret)
        self.source = source

    @classmethod
    def from_passphrase(cls, passphrase: str, source: str = "passphrase") -> SigningKey:
        """SHA-256 of the UTF-8 passphrase, as ArduPilot/MAVProxy ``signing setup``."""
        if len(passphrase) < MIN_PASSPHRASE_CHARS:
            raise SigningKeyError(
                f"signing passphrase from {source} is too short "
                f"({len(passphrase)} characters, at least {MIN_PASSPHRASE_CHARS})"
            )
        return cls(hashlib.sha256(passphrase.encode("utf-8")).digest(), source)

    def secret_bytes(self) -> bytes:
        """The raw key. Only for signing code: never log, print or store it."""
        return self._secret

    @property
    def fingerprint(self) -> str:
        """8 hex digits that tell keys apart (a domain-separated hash, not key material)."""
        return hashlib.sha256(b"gcs-formation signing key id\0" + self._secret).hexdigest()[:8]

    def __repr__(self) -> str:
        return f"SigningKey(source={self.source!r}, fingerprint={self.fingerprint!r})"

    __str__ = __repr__

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, SigningKey):
            return NotImplemented
        return hmac.compare_digest(self._secret, other._secret)

    def __hash__(self) -> int:
        return hash(self.fingerprint)

    def __reduce__(self) -> Any:
        # why: pickling (multiprocessing, caches) would write the key somewhere unplanned
        raise TypeError("a SigningKey cannot be pickled; pass its source (file/env) instead")


def _is_text(data: bytes) -> bool:
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        return False
    return all(c.isprintable() or c in "\t\r\n" for c in text)


def parse_signing_key(data: bytes, source: str) -> SigningKey:
    """A key from the bytes of a key file or variable (formats in the module docstring).

    Raises:
        SigningKeyError: empty, too short, not a recognisable format. The message names
            ``source`` and sizes only.
    """
    if len(data) == KEY_LEN and not _is_text(data):
        return SigningKey(data, source)
    if not _is_text(data):
        raise SigningKeyError(
            f"signing key from {source}: {len(data)} bytes that are not text; a raw key is "
            f"exactly {KEY_LEN} bytes (or give 64 hex digits or a passphrase line)"
        )
    text = data.decode("utf-8").strip()
    if not text:
        raise SigningKeyError(f"signing key from {source} is empty")
    if "\n" in text or "\r" in text:
        raise SigningKeyError(f"signing key from {source}: expected one line, got several")
    if all(c in _HEX for c in text):
        if len(text) == 2 * KEY_LEN:
            return SigningKey(bytes.fromhex(text), source)
        if len(text) >= KEY_LEN:
            # why: a truncated hex key taken as a passphrase would silently give another key
            raise SigningKeyError(
                f"signing key from {source}: {len(text)} hex digits; a hex key has exactly "
                f"{2 * KEY_LEN} (a passphrase needs a non-hex character)"
            )
    return SigningKey.from_passphrase(text, source)


def load_signing_key(*, file: str | os.PathLike[str] | None = None, env: str | None = None) -> SigningKey:
    """The signing key from a file or an environment variable (exactly one).

    Raises:
        SigningKeyError: neither or both given, file missing/unreadable/too large, variable
            unset or empty, or content not a key. Never with key material in the message.
    """
    if (file is None) == (env is None):
        raise SigningKeyError("give the signing key as a file or an environment variable, exactly one")
    if file is not None:
        path = Path(file).expanduser()
        source = f"file {path}"
        try:
            with path.open("rb") as fh:
                data = fh.read(MAX_KEY_FILE_BYTES + 1)
        except FileNotFoundError:
            raise SigningKeyError(f"signing key file {path} does not exist") from None
        except IsADirectoryError:
            raise SigningKeyError(f"signing key file {path} is a directory") from None
        except OSError as exc:
            raise SigningKeyError(f"cannot read signing key file {path}: {exc.strerror}") from None
        if len(data) > MAX_KEY_FILE_BYTES:
            raise SigningKeyError(f"signing key file {path} is larger than {MAX_KEY_FILE_BYTES} bytes")
        return parse_signing_key(data, source)
    assert env is not None
    source = f"environment variable {env}"
    value = os.environb.get(os.fsencode(env)) if env else None
    if value is None:
        raise SigningKeyError(f"{source} is not set")
    return parse_signing_key(value, source)


# ----------------------------------------------------------------------------- timestamps


def signing_timestamp(unix_s: float) -> int:
    """MAVLink signing timestamp [10 us since 2015-01-01 UTC] of a Unix time [s]."""
    return max(0, int((unix_s - SIGNING_EPOCH_UNIX_S) * TICKS_PER_S)) & TIMESTAMP_MASK


class SigningClock:
    """Strictly increasing signing timestamps [10 us units since 2015-01-01 UTC].

    :meth:`next` is ``max(last + 1, wall clock)``: it follows the wall clock, never
    repeats or goes back (a wall clock stepped back just slows it to +1 per frame), and
    one clock shared by several codecs keeps their common streams increasing. Not
    thread-safe (the orchestrator and the stub each send from one thread).

    Args:
        wall: the wall clock [s since the Unix epoch] (tests pass a fixed one).
        start: first timestamp at least this [10 us] (e.g. restored after a restart).
    """

    __slots__ = ("_last", "_wall")

    def __init__(self, wall: Callable[[], float] = time.time, start: int = 0) -> None:
        self._wall = wall
        self._last = int(start) - 1

    @property
    def last(self) -> int:
        """The newest timestamp handed out or observed [10 us]."""
        return self._last

    def current(self) -> int:
        """Our notion of now [10 us]: the wall clock, or later if we already went past it."""
        return max(self._last, signing_timestamp(self._wall()))

    def next(self) -> int:
        """A timestamp for the next frame we sign [10 us]."""
        ts = signing_timestamp(self._wall())
        if ts <= self._last:
            ts = self._last + 1
        self._last = ts
        return ts

    def observe(self, timestamp: int) -> None:
        """A genuine frame carried ``timestamp``: never sign older than it (pymavlink's rule)."""
        if timestamp > self._last:
            self._last = timestamp


# ----------------------------------------------------------------------------- signing


def _keyed_hash(key: SigningKey) -> Any:
    h = hashlib.sha256()
    h.update(key.secret_bytes())
    return h


class FrameSigner:
    """Appends signatures to our outgoing frames: one key, one link id, a shared clock.

    Args:
        key: the secret key.
        link_id: written into every signature (0..255).
        clock: timestamp source; share one per process.
    """

    __slots__ = ("_keyed", "clock", "link_id")

    def __init__(self, key: SigningKey, link_id: int = 0, clock: SigningClock | None = None) -> None:
        if not 0 <= int(link_id) <= 255:
            raise ValueError(f"link_id must be 0..255, got {link_id}")
        self._keyed = _keyed_hash(key)  # SHA-256 state after the key: copied per frame
        self.link_id = int(link_id)
        self.clock = clock if clock is not None else SigningClock()

    def signature(self, frame: bytes | bytearray | memoryview, timestamp: int | None = None) -> bytes:
        """The 13-byte signature block of ``frame`` (a whole MAVLink 2 frame up to and
        including its CRC, signed flag already set). ``timestamp`` [10 us]: from the clock
        unless given."""
        ts = self.clock.next() if timestamp is None else timestamp
        block = _LINK_TS.pack(self.link_id, ts & 0xFFFFFFFF, (ts >> 32) & 0xFFFF)
        h = self._keyed.copy()
        h.update(frame)
        h.update(block)
        return block + h.digest()[:6]

    def sign(self, frame: bytes | bytearray | memoryview, timestamp: int | None = None) -> bytes:
        """``frame`` followed by its signature block."""
        return bytes(frame) + self.signature(frame, timestamp)


def frame_timestamp(frame: bytes | bytearray | memoryview) -> int:
    """Signing timestamp of a signed frame [10 us]."""
    _, low, high = _LINK_TS.unpack_from(frame, len(frame) - SIGNATURE_BLOCK_LEN)
    return low | high << 32


# ----------------------------------------------------------------------------- verifying


@dataclass
class SignatureStats:
    """What a :class:`SignatureVerifier` saw, frame by frame."""

    good: int = 0  # signed, valid, fresh
    unsigned_accepted: int = 0  # unsigned, let through (signatures not required)
    rejected_unsigned: int = 0  # unsigned while signatures are required
    rejected_bad_signature: int = 0  # signed with another key, or altered
    rejected_replay: int = 0  # valid signature, but replayed or stale timestamp


class SignatureVerifier:
    """Checks incoming signed frames: signature first, then timestamp freshness.

    Args:
        key: the secret key.
        clock: our clock (new streams are judged against it; good frames advance it).
        require_signed: refuse unsigned frames (else they pass, counted).
        on_reject: ``on_reject(reason, msg_id)`` for every refused frame, reason one of
            ``"unsigned"``, ``"bad_signature"``, ``"replay"``; called while decoding, so
            it should only record.
        max_new_stream_age: how far behind our clock a new stream may start [10 us].
    """

    def __init__(
        self,
        key: SigningKey,
        clock: SigningClock | None = None,
        *,
        require_signed: bool = True,
        on_reject: Callable[[str, int], None] | None = None,
        max_new_stream_age: int = NEW_STREAM_MAX_AGE,
    ) -> None:
        self._keyed = _keyed_hash(key)
        self.clock = clock if clock is not None else SigningClock()
        self.require_signed = require_signed
        self.on_reject = on_reject
        self.max_new_stream_age = max_new_stream_age
        self.streams: dict[tuple[int, int, int], int] = {}  # (link, sysid, compid) -> newest ts
        self.stats = SignatureStats()
        self._pending: str | None = None  # verdict of the last failed check, for the callback

    def verdict(
        self, frame: bytes | bytearray | memoryview, src_system: int, src_component: int
    ) -> str | None:
        """None if the signed ``frame`` is genuine and fresh (its stream then advances),
        else ``"bad_signature"`` or ``"replay"``. Does not count."""
        n = len(frame)
        if n < SIGNATURE_BLOCK_LEN + 12:
            return REJECT_BAD_SIGNATURE
        h = self._keyed.copy()
        h.update(frame[: n - 6])
        if not hmac.compare_digest(h.digest()[:6], bytes(frame[n - 6 :])):
            return REJECT_BAD_SIGNATURE
        link_id = frame[n - SIGNATURE_BLOCK_LEN]
        ts = frame_timestamp(frame)
        key = (link_id, src_system, src_component)
        last = self.streams.get(key)
        if last is not None:
            if ts <= last:
                return REJECT_REPLAY
        elif ts + self.max_new_stream_age < self.clock.current():
            return REJECT_REPLAY
        self.streams[key] = ts
        self.clock.observe(ts)
        return None

    def check(self, frame: bytes | bytearray | memoryview) -> str | None:
        """:meth:`verdict` of a whole signed MAVLink 2 frame (ids read from its header), counted."""
        reason = self.verdict(frame, frame[5], frame[6])
        if reason is None:
            self.stats.good += 1
        else:
            self._reject(reason, frame[7] | frame[8] << 8 | frame[9] << 16)
        return reason

    def _reject(self, reason: str, msg_id: int) -> None:
        if reason == REJECT_UNSIGNED:
            self.stats.rejected_unsigned += 1
        elif reason == REJECT_BAD_SIGNATURE:
            self.stats.rejected_bad_signature += 1
        else:
            self.stats.rejected_replay += 1
        if self.on_reject is not None:
            self.on_reject(reason, msg_id)

    # ---------------------------------------------------------------- pymavlink hooks
    def attach(self, mav: Any) -> None:
        """Make pymavlink ``MAVLink`` object ``mav`` verify with this verifier.

        pymavlink calls ``mav.check_signature`` for signed frames and, when that fails or
        the frame is unsigned, ``mav.signing.allow_unsigned_callback``; a False from the
        latter makes it refuse the frame (``MAVLink_bad_data`` "Invalid signature").
        """
        mav.check_signature = self._pymavlink_check
        mav.signing.allow_unsigned_callback = self._pymavlink_unsigned

    def _pymavlink_check(self, msgbuf: bytearray, src_system: int, src_component: int) -> bool:
        reason = self.verdict(msgbuf, src_system, src_component)
        if reason is None:
            self.stats.good += 1
            return True
        self._pending = reason
        return False

    def _pymavlink_unsigned(self, mav: Any, msg_id: int) -> bool:
        reason, self._pending = self._pending, None
        if reason is not None:  # a signed frame that failed: never let it through
            self._reject(reason, msg_id)
            return False
        if self.require_signed:
            self._reject(REJECT_UNSIGNED, msg_id)
            return False
        self.stats.unsigned_accepted += 1
        return True


# ----------------------------------------------------------------------------- setup


@dataclass(frozen=True)
class SigningSetup:
    """How the codecs of one process sign and verify (see ``MavCodec.enable_signing``).

    Attributes:
        key: the secret key (its repr shows only source and fingerprint).
        link_id: our link id in outgoing signatures (0..255).
        require_signed: refuse unsigned incoming frames.
        clock: one timestamp source for every codec set up from this.
    """

    key: SigningKey
    link_id: int = 0
    require_signed: bool = True
    clock: SigningClock = field(default_factory=SigningClock, compare=False)

    def apply(self, codec: Any, on_reject: Callable[[str, int], None] | None = None) -> None:
        """Sign everything ``codec`` sends and verify what it decodes."""
        codec.enable_signing(
            self.key,
            link_id=self.link_id,
            clock=self.clock,
            require_signed=self.require_signed,
            on_reject=on_reject,
        )

    def describe(self) -> str:
        """One line for logs: source, fingerprint, link id, policy (never the key)."""
        return (
            f"key {self.key.fingerprint} from {self.key.source}, link id {self.link_id}, "
            f"unsigned input {'refused' if self.require_signed else 'accepted'}"
        )
