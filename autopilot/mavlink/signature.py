"""MAVLink 2 frame signatures (mavlink.io "Message Signing"): the SHA-256 signature, the signing
timestamp and the keys, without any policy.

Frame signature (spec): 13 bytes appended to a frame whose incompat flag 0x01 is set: link id
(1 byte), timestamp (48 bits, little endian, units of 10 us since 2015-01-01 00:00 UTC),
signature = the first 6 bytes of SHA-256(secret key (32 bytes) + header + payload + CRC + link
id + timestamp). Outgoing frames are signed by pymavlink (``MAVLink.signing``: the endpoint sets
key, link id and timestamp before each pack,
:meth:`~autopilot.mavlink.signing.VehicleSigning.prepare_packer`); incoming frames are checked
by :mod:`autopilot.mavlink.signing_policy` with :func:`frame_signature` and
:func:`signature_fields`.
"""

from __future__ import annotations

import hashlib
import struct
from typing import Iterable

from autopilot.mavlink.signing_keys import parse_hex_key, passphrase_to_key  # noqa: F401  (keys: one owner)

#: 2015-01-01 00:00:00 UTC as a Unix time (the signing epoch).
EPOCH_2015_UNIX_S = 1_420_070_400
#: Signing timestamp units per second (10 us).
TS_PER_S = 100_000
TS_MAX = (1 << 48) - 1
KEY_LEN = 32
SIGNATURE_BLOCK_LEN = 13
MAVLINK_IFLAG_SIGNED = 0x01


# ---- units and keys -------------------------------------------------------------------------
def unix_to_timestamp(unix_s: float) -> int:
    """Signing timestamp (10 us units since 2015-01-01 UTC) of a Unix time (s); 0 before 2015."""
    return min(TS_MAX, max(0, int((unix_s - EPOCH_2015_UNIX_S) * TS_PER_S)))


def timestamp_to_unix(ts: int) -> float:
    """Unix time (s) of a signing timestamp."""
    return EPOCH_2015_UNIX_S + ts / TS_PER_S


def is_zero_key(key: bytes | Iterable[int]) -> bool:
    """True for the all-zero key (SETUP_SIGNING with it removes signing)."""
    return not any(bytes(key))


def key_fingerprint(key: bytes) -> str:
    """A short, non-secret name of a key for logs (first 4 bytes of SHA-256 of the key)."""
    return hashlib.sha256(b"fingerprint" + key).hexdigest()[:8]


# ---- frame signatures -------------------------------------------------------------------------
def frame_signature(key: bytes, signed_part: bytes | bytearray | memoryview) -> bytes:
    """The 6-byte signature of a frame: ``signed_part`` is the frame up to and including the
    link id and timestamp (everything but the last 6 bytes of a signed frame)."""
    h = hashlib.sha256(key)
    h.update(signed_part)
    return h.digest()[:6]


def signature_fields(frame: bytes | bytearray) -> tuple[int, int]:
    """(link id, timestamp) of a signed frame."""
    link_id = frame[-13]
    lo, hi = struct.unpack_from("<IH", frame, len(frame) - 12)
    return link_id, lo | (hi << 32)


def sign_frame(key: bytes, unsigned_frame: bytes, link_id: int, timestamp: int) -> bytes:
    """Sign a MAVLink 2 frame whose incompat flag 0x01 is already set (tests and benchmarks; the
    vehicle signs through pymavlink)."""
    part = bytes(unsigned_frame) + struct.pack("<BQ", link_id & 0xFF, timestamp)[:7]
    return part + frame_signature(key, part)



__all__ = [
    "EPOCH_2015_UNIX_S", "KEY_LEN", "MAVLINK_IFLAG_SIGNED", "SIGNATURE_BLOCK_LEN", "TS_MAX", "TS_PER_S",
    "frame_signature", "is_zero_key", "key_fingerprint", "parse_hex_key", "passphrase_to_key", "sign_frame",
    "signature_fields", "timestamp_to_unix", "unix_to_timestamp",
]
