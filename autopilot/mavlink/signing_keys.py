"""Parsing of the MAVLink 2 signing configuration: keys (hex, passphrase) and the
``allow_unsigned`` list.

Pure functions of text (stdlib only): the ``[mavlink.signing]`` section validates with them when
the configuration loads (``autopilot.configuration.schema.MavlinkSigningConfig``) and
:mod:`autopilot.mavlink.signing` uses them at run time, so loading the configuration does not
load the signing machinery (crypto state, key store, its thread).
"""

from __future__ import annotations

import hashlib
import re


def passphrase_to_key(passphrase: str) -> bytes:
    """The 32-byte key of a passphrase: SHA-256 of its ASCII bytes, exactly MAVProxy's
    ``signing setup PASSPHRASE`` (ValueError for non-ASCII text, which MAVProxy cannot hash)."""
    try:
        raw = passphrase.encode("ascii")
    except UnicodeEncodeError:
        raise ValueError("signing passphrase must be ASCII (MAVProxy hashes its ASCII bytes)") from None
    if not raw:
        raise ValueError("signing passphrase is empty")
    return hashlib.sha256(raw).digest()


def parse_hex_key(text: str) -> bytes:
    """A key written as 64 hex digits (``0x`` prefix, spaces and colons allowed) -> 32 bytes."""
    s = re.sub(r"[\s:]", "", text.strip())
    if s.lower().startswith("0x"):
        s = s[2:]
    if not re.fullmatch(r"[0-9a-fA-F]{64}", s):
        raise ValueError("signing key must be 64 hex digits (32 bytes)")
    return bytes.fromhex(s)


def parse_allow_unsigned(text: str) -> tuple[str, ...]:
    """``allow_unsigned`` configuration: comma-separated items, each ``loopback`` (every link
    whose peer is a 127.0.0.0/8 or ::1 address), ``all`` or an endpoint exactly as given to
    ``--mavlink`` (``tcpin:127.0.0.1:5760``). ValueError on a malformed item."""
    items = tuple(s.strip() for s in text.split(",") if s.strip())
    for it in items:
        if it in ("loopback", "all"):
            continue
        parts = it.split(":")
        if len(parts) != 3 or parts[0] not in ("udpout", "udpin", "tcpin", "tcp", "udp") or not parts[2].isdigit():
            raise ValueError(f"allow_unsigned item {it!r}: expected loopback, all or KIND:HOST:PORT "
                             "(an endpoint as given to --mavlink)")
    return items
