"""The vehicle's accept policy for MAVLink 2 signed frames (ArduPilot's and PX4's), the rules of a
received SETUP_SIGNING, the endpoints allowed unsigned traffic, and the drop counters and their
report. The signature math is :mod:`autopilot.mavlink.signature`.

Incoming frames are checked here, not by pymavlink's ``check_signature``, because that one (a)
records a stream's timestamp *before* it checks the signature, so one forged frame with a
far-future timestamp would lock the real ground station out of its own stream, and (b) reports
every failure as one "Invalid signature" error, while the vehicle counts the reasons.

Accept policy (:meth:`SigningState.check`): with no key every frame is accepted. With a key:

* a frame with a good signature is accepted if its timestamp is newer than the last one accepted
  on its stream ``(link id, system id, component id)``, or, on a stream not seen yet, at most
  one minute (``NEW_STREAM_WINDOW``) behind the vehicle's own timestamp **and** newer than the
  timestamp loaded from the key store at start (a frame captured before a restart stays refused
  after it); else it is dropped as ``replay`` (old timestamp on a known stream) or ``stale``
  (a new stream too far behind);
* a signed frame whose signature does not match is dropped as ``bad_signature`` (forged, or
  signed with another key);
* an unsigned frame (or MAVLink 1) is dropped as ``unsigned``, except the messages both
  ArduPilot and PX4 let through (``UNSIGNED_ALLOWED``: RADIO_STATUS, which a radio modem
  injects into the link) and except on an endpoint configured to allow unsigned traffic
  (``[mavlink.signing] allow_unsigned``, :func:`endpoint_allows_unsigned`; like ArduPilot's USB
  channel 0 or PX4's ``MAV_SIGN_CFG`` 1 on USB, everything is accepted there, signed or not).

Accepted signed timestamps advance the vehicle's own timestamp (spec). Outgoing timestamps are
``max(last + 1, wall clock)``, shared by every link, each link with its own link id.

SETUP_SIGNING (:func:`setup_signing_decision`): refused while armed; while a key is active it
must itself arrive with a good signature (an unsigned one is dropped by the policy before it
gets here, except on an allow-unsigned endpoint, where it is refused); an all-zero key removes
signing (ArduPilot, MAVProxy's ``signing remove``). The key never appears in a log or a
STATUSTEXT, and the message is never forwarded.

Counters (:class:`SigningCounters`) are plain ints read from any thread; :class:`DropReporter`
turns their growth into a rate-limited STATUSTEXT (at once for the first drop of each reason,
then at most every ``REPORT_PERIOD_S`` while drops continue).
"""

from __future__ import annotations

import enum
import ipaddress
import math
import threading
import time
from dataclasses import dataclass
from typing import Callable, Iterable

from autopilot.mavlink.signing_keys import parse_allow_unsigned  # noqa: F401  (the configuration's parser)
from autopilot.mavlink.signature import (KEY_LEN, SIGNATURE_BLOCK_LEN, TS_MAX, TS_PER_S, frame_signature,
                                         is_zero_key, signature_fields, unix_to_timestamp)

#: A new stream is accepted at most this far behind our timestamp (spec; pymavlink and the C
#: library use the same minute).
NEW_STREAM_WINDOW = 60 * TS_PER_S
#: Message ids accepted unsigned with a key active: what ArduPilot (RADIO_STATUS, RADIO) and PX4
#: (RADIO_STATUS, ADSB_VEHICLE, COLLISION) both allow.
MSG_ID_RADIO_STATUS = 109
UNSIGNED_ALLOWED = frozenset({MSG_ID_RADIO_STATUS})
#: Streams remembered at once (the C library has 16); a new stream beyond it is dropped.
MAX_STREAMS = 64
#: Period of the drop STATUSTEXT while drops continue (s, wall).
REPORT_PERIOD_S = 10.0


class Verdict(enum.Enum):
    """Outcome of :meth:`SigningState.check` (``accepted`` says whether the frame goes on)."""

    NO_KEY = "no_key"  # signing off: accepted
    SIGNED = "signed"  # good signature, fresh timestamp
    UNSIGNED_ALLOWED = "unsigned_allowed"  # unsigned/bad, but its type or its endpoint is allowed
    UNSIGNED = "unsigned"
    BAD_SIGNATURE = "bad_signature"
    REPLAY = "replay"
    STALE = "stale"

    @property
    def accepted(self) -> bool:
        return self in (Verdict.NO_KEY, Verdict.SIGNED, Verdict.UNSIGNED_ALLOWED)


#: Drop reasons, in report order, and how the STATUSTEXT names them.
DROP_REASONS = {Verdict.UNSIGNED: "unsigned", Verdict.BAD_SIGNATURE: "bad signature",
                Verdict.REPLAY: "replayed", Verdict.STALE: "stale timestamp"}


@dataclass
class SigningCounters:
    """Frames checked with a key active, since start (plain ints; read from any thread)."""

    accepted_signed: int = 0
    accepted_unsigned: int = 0  # unsigned (or badly signed) but allowed: type or endpoint
    unsigned: int = 0  # dropped: no signature
    bad_signature: int = 0  # dropped: signature does not match the key (forged / other key)
    replay: int = 0  # dropped: timestamp not newer than the stream's last
    stale: int = 0  # dropped: new stream more than a minute behind, or older than the stored timestamp
    setup_accepted: int = 0
    setup_refused: int = 0

    def dropped(self) -> int:
        return self.unsigned + self.bad_signature + self.replay + self.stale

    def by_reason(self) -> dict[Verdict, int]:
        return {Verdict.UNSIGNED: self.unsigned, Verdict.BAD_SIGNATURE: self.bad_signature,
                Verdict.REPLAY: self.replay, Verdict.STALE: self.stale}


class SigningState:
    """The active key, our timestamp and the per-stream timestamps; thread-safe (the I/O thread
    checks, the control thread signs and changes the key).

    Args:
        key: 32-byte key, or None (signing off).
        timestamp: our signing timestamp (10 us units since 2015).
        floor: new streams must be newer than this (the timestamp loaded from the store).
        unix_clock: wall clock (s since the epoch); the timestamp never falls behind it.
    """

    def __init__(self, key: bytes | None = None, timestamp: int = 0, floor: int = 0,
                 unix_clock: Callable[[], float] = time.time) -> None:
        self._lock = threading.Lock()
        self.unix_clock = unix_clock
        self.counters = SigningCounters()
        self._key: bytes | None = None
        self.timestamp = 0
        self.floor = 0
        self.streams: dict[tuple[int, int, int], int] = {}
        self.set_key(key, timestamp, floor)

    @property
    def key(self) -> bytes | None:
        return self._key

    @property
    def active(self) -> bool:
        return self._key is not None

    def set_key(self, key: bytes | None, timestamp: int = 0, floor: int | None = None) -> None:
        """Install ``key`` (None or all-zero: signing off). Streams are forgotten (a new key
        starts new streams); the timestamp never goes back."""
        if key is not None:
            key = bytes(key)
            if len(key) != KEY_LEN:
                raise ValueError(f"signing key must be {KEY_LEN} bytes, got {len(key)}")
            if is_zero_key(key):
                key = None
        with self._lock:
            self._key = key
            self.streams.clear()
            self.timestamp = min(TS_MAX, max(self.timestamp, int(timestamp), unix_to_timestamp(self.unix_clock())))
            if floor is not None:
                self.floor = int(floor)

    def now_timestamp(self) -> int:
        """max(our timestamp, the wall clock) without advancing it."""
        return max(self.timestamp, unix_to_timestamp(self.unix_clock()))

    def next_tx_timestamp(self) -> int:
        """The timestamp of the next outgoing frame: max(last + 1, wall clock)."""
        with self._lock:
            ts = min(TS_MAX, max(self.timestamp + 1, unix_to_timestamp(self.unix_clock())))
            self.timestamp = ts
            return ts

    def check(self, frame: bytes | bytearray, signed: bool, msg_id: int, src_system: int, src_component: int,
              endpoint_allows_unsigned: bool = False) -> Verdict:
        """Apply the accept policy (module docstring) to one received frame and count it.

        ``frame`` is the whole frame as received (with its 13 signature bytes when ``signed``)."""
        key = self._key
        if key is None:
            return Verdict.NO_KEY
        c = self.counters
        verdict = self._verdict(key, frame, signed, src_system, src_component)
        if verdict is Verdict.SIGNED:
            c.accepted_signed += 1
            return verdict
        if endpoint_allows_unsigned or msg_id in UNSIGNED_ALLOWED:
            c.accepted_unsigned += 1
            return Verdict.UNSIGNED_ALLOWED
        if verdict is Verdict.UNSIGNED:
            c.unsigned += 1
        elif verdict is Verdict.BAD_SIGNATURE:
            c.bad_signature += 1
        elif verdict is Verdict.REPLAY:
            c.replay += 1
        else:
            c.stale += 1
        return verdict

    def _verdict(self, key: bytes, frame: bytes | bytearray, signed: bool, src_system: int,
                 src_component: int) -> Verdict:
        if not signed or len(frame) < 12 + SIGNATURE_BLOCK_LEN or frame[0] != 0xFD:
            return Verdict.UNSIGNED
        if frame_signature(key, frame[:-6]) != frame[-6:]:
            return Verdict.BAD_SIGNATURE
        link_id, ts = signature_fields(frame)
        stream = (link_id, int(src_system), int(src_component))
        with self._lock:
            if key is not self._key:  # the key changed while we hashed
                return Verdict.BAD_SIGNATURE
            last = self.streams.get(stream)
            if last is not None:
                if ts <= last:
                    return Verdict.REPLAY
            else:
                if ts <= self.floor or ts + NEW_STREAM_WINDOW < self.now_timestamp():
                    return Verdict.STALE
                if len(self.streams) >= MAX_STREAMS:
                    return Verdict.STALE
            self.streams[stream] = ts
            if ts > self.timestamp:
                self.timestamp = ts  # spec: our timestamp follows the newest accepted one
        return Verdict.SIGNED


# ---- SETUP_SIGNING ------------------------------------------------------------------------------
@dataclass(frozen=True)
class SetupDecision:
    """What a SETUP_SIGNING does: ``action`` is "set", "remove" or "refuse"; ``text`` is the
    STATUSTEXT (never contains the key)."""

    action: str
    text: str
    key: bytes | None = None
    timestamp: int = 0


def setup_signing_decision(secret_key: bytes | Iterable[int], initial_timestamp: int, *, armed: bool,
                           key_active: bool, frame_signed: bool) -> SetupDecision:
    """The rules of a received SETUP_SIGNING (module docstring); ``frame_signed``: it arrived
    with a good signature of the active key."""
    key = bytes(secret_key)
    if armed:
        return SetupDecision("refuse", "Signing setup refused: vehicle armed")
    if key_active and not frame_signed:
        return SetupDecision("refuse", "Signing setup refused: not signed")
    if len(key) != KEY_LEN:
        return SetupDecision("refuse", "Signing setup refused: bad key length")
    if is_zero_key(key):
        return SetupDecision("remove", "Signing disabled")
    ts = max(0, min(TS_MAX, int(initial_timestamp)))
    return SetupDecision("set", "Signing key set", key, ts)


# ---- endpoints allowed unsigned -----------------------------------------------------------------
def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def endpoint_allows_unsigned(items: Iterable[str], url: str, peer: tuple[str, int] | None) -> bool:
    """Whether a link of endpoint ``url`` (as given to ``--mavlink``) with the remote address
    ``peer`` (UDP destination or peer, TCP client or server; None if unknown) accepts unsigned
    frames under the ``allow_unsigned`` items (:func:`parse_allow_unsigned`)."""
    url = url.strip()
    for it in items:
        if it == "all" or it == url or (it.startswith("udp:") and url == "udpin:" + it[4:]):
            return True
        if it == "loopback":
            host = peer[0] if peer is not None else url.split(":")[1]
            if _is_loopback(host):
                return True
    return False



# ---- drop reports -------------------------------------------------------------------------------
class DropReporter:
    """Rate-limited report of dropped frames: :meth:`poll` returns a text at once when a reason
    drops its first frame, then at most every ``period_s`` while drops continue; None otherwise."""

    def __init__(self, period_s: float = REPORT_PERIOD_S) -> None:
        self.period_s = float(period_s)
        self._reported: dict[Verdict, int] = {}
        self._reported_total = 0
        self._last_s = -math.inf

    def poll(self, counters: SigningCounters, wall_s: float) -> str | None:
        if counters.dropped() == self._reported_total:
            return None  # the common case, every control-loop pass: nothing new
        now = counters.by_reason()
        new = {r: n - self._reported.get(r, 0) for r, n in now.items() if n > self._reported.get(r, 0)}
        if not new:
            return None
        first = any(self._reported.get(r, 0) == 0 for r in new)
        if not first and wall_s - self._last_s < self.period_s:
            return None
        self._last_s = wall_s
        self._reported = dict(now)
        self._reported_total = sum(now.values())
        parts = [f"{n} {DROP_REASONS[r]}" for r, n in new.items()]
        return f"Signing: dropped {', '.join(parts)} (total {counters.dropped()})"



__all__ = [
    "DROP_REASONS", "DropReporter", "MAX_STREAMS", "MSG_ID_RADIO_STATUS", "NEW_STREAM_WINDOW", "REPORT_PERIOD_S",
    "SetupDecision", "SigningCounters", "SigningState", "UNSIGNED_ALLOWED", "Verdict", "endpoint_allows_unsigned",
    "parse_allow_unsigned", "setup_signing_decision",
]
