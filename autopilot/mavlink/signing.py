"""MAVLink 2 message signing of the vehicle (mavlink.io "Message Signing"): key store, accept
policy, SETUP_SIGNING rules and drop counters, in one module.

Frame signature (spec): 13 bytes appended to a frame whose incompat flag 0x01 is set: link id
(1 byte), timestamp (48 bits, little endian, units of 10 us since 2015-01-01 00:00 UTC),
signature = the first 6 bytes of SHA-256(secret key (32 bytes) + header + payload + CRC + link
id + timestamp). Outgoing frames are signed by pymavlink (``MAVLink.signing``: the endpoint sets
key, link id and timestamp before each pack, :meth:`VehicleSigning.prepare_packer`); incoming
frames are checked here, not by pymavlink's ``check_signature``, because that one (a) records a
stream's timestamp *before* it checks the signature, so one forged frame with a far-future
timestamp would lock the real ground station out of its own stream, and (b) reports every
failure as one "Invalid signature" error, while the vehicle counts the reasons.

Accept policy (:meth:`SigningState.check`; ArduPilot's and PX4's): with no key every frame is
accepted. With a key:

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
  (``[mavlink.signing] allow_unsigned``; like ArduPilot's USB channel 0 or PX4's
  ``MAV_SIGN_CFG`` 1 on USB, everything is accepted there, signed or not).

Accepted signed timestamps advance the vehicle's own timestamp (spec). Outgoing timestamps are
``max(last + 1, wall clock)``, shared by every link, each link with its own link id.

SETUP_SIGNING (:func:`setup_signing_decision`): refused while armed; while a key is active it
must itself arrive with a good signature (an unsigned one is dropped by the policy before it
gets here, except on an allow-unsigned endpoint, where it is refused); an all-zero key removes
signing (ArduPilot, MAVProxy's ``signing remove``). The key never appears in a log or a
STATUSTEXT, and the message is never forwarded.

Key store (:class:`KeyStore`): one small JSON file per vehicle instance
(``mavlink-signing-<I>.json`` in the state directory, mode 0600) holding the key and the
timestamp, written atomically (temporary file, fsync, rename) when the key changes, every
``timestamp_save_period_s`` of wall time while the timestamp advances (in a worker thread: the
control loop never waits for the disk) and when the autopilot stops. On load the timestamp is the stored one plus ``timestamp_margin_s`` (the frames sent
after the last save are covered), and never behind the wall clock.

Counters (:class:`SigningCounters`) are plain ints read from any thread; :class:`DropReporter`
turns their growth into a rate-limited STATUSTEXT (at once for the first drop of each reason,
then at most every ``REPORT_PERIOD_S`` while drops continue).
"""

from __future__ import annotations

import enum
import hashlib
import ipaddress
import json
import logging
import math
import os
import struct
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable

from autopilot.mavlink.signing_keys import parse_allow_unsigned, parse_hex_key, passphrase_to_key

log = logging.getLogger("autopilot.mavlink.signing")

#: 2015-01-01 00:00:00 UTC as a Unix time (the signing epoch).
EPOCH_2015_UNIX_S = 1_420_070_400
#: Signing timestamp units per second (10 us).
TS_PER_S = 100_000
TS_MAX = (1 << 48) - 1
#: A new stream is accepted at most this far behind our timestamp (spec; pymavlink and the C
#: library use the same minute).
NEW_STREAM_WINDOW = 60 * TS_PER_S
KEY_LEN = 32
SIGNATURE_BLOCK_LEN = 13
MAVLINK_IFLAG_SIGNED = 0x01
#: Message ids accepted unsigned with a key active: what ArduPilot (RADIO_STATUS, RADIO) and PX4
#: (RADIO_STATUS, ADSB_VEHICLE, COLLISION) both allow.
MSG_ID_RADIO_STATUS = 109
UNSIGNED_ALLOWED = frozenset({MSG_ID_RADIO_STATUS})
#: Streams remembered at once (the C library has 16); a new stream beyond it is dropped.
MAX_STREAMS = 64
#: Period of the drop STATUSTEXT while drops continue (s, wall).
REPORT_PERIOD_S = 10.0
STORE_FORMAT = "mpc-quad-sitl MAVLink signing key"
STORE_VERSION = 1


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


# ---- key store ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class StoredKey:
    """A key store's content: ``key`` None records that signing was removed."""

    key: bytes | None
    timestamp: int


class KeyStoreError(ValueError):
    """The key store file exists but cannot be read (the autopilot refuses to start: it would
    otherwise run unsigned while the operator believes it is signed)."""


class KeyStore:
    """The signing key and timestamp of one vehicle instance in one JSON file (mode 0600)."""

    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)

    @staticmethod
    def default_path(state_dir: Path | str, instance: int) -> Path:
        return Path(state_dir) / f"mavlink-signing-{int(instance)}.json"

    def load(self) -> StoredKey | None:
        """The stored key and timestamp, None if there is no file."""
        try:
            text = self.path.read_text(encoding="ascii")
        except FileNotFoundError:
            return None
        except (OSError, UnicodeDecodeError) as exc:
            raise KeyStoreError(f"{self.path}: cannot read the signing key store: {exc}") from None
        try:
            d = json.loads(text)
            if d.get("format") != STORE_FORMAT or int(d.get("version", 0)) != STORE_VERSION:
                raise ValueError("not a signing key store of this version")
            ts = int(d["timestamp"])
            if not 0 <= ts <= TS_MAX:
                raise ValueError("timestamp out of range")
            if d.get("secret_key") is None:
                return StoredKey(None, ts)
            key = parse_hex_key(str(d["secret_key"]))
        except (ValueError, KeyError, TypeError, AttributeError) as exc:
            raise KeyStoreError(f"{self.path}: bad signing key store ({exc}); fix or delete it") from None
        return StoredKey(None if is_zero_key(key) else key, ts)

    def save(self, key: bytes | None, timestamp: int) -> None:
        """Write atomically (temporary file in the same directory, fsync, rename); ``key`` None
        records that signing was removed (the timestamp is kept)."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        body = json.dumps({"format": STORE_FORMAT, "version": STORE_VERSION,
                           "secret_key": key.hex() if key is not None else None,
                           "timestamp": int(timestamp),
                           "saved_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}, indent=1)
        fd, tmp = tempfile.mkstemp(prefix=self.path.name + ".", suffix=".tmp", dir=str(self.path.parent))
        try:
            os.fchmod(fd, 0o600)
            with os.fdopen(fd, "w", encoding="ascii") as fh:
                fh.write(body + "\n")
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, self.path)
        except BaseException:
            try:
                os.unlink(tmp)
            except OSError:
                pass
            raise


def loaded_timestamp(stored: int, margin_s: float, now_unix: float) -> int:
    """Our timestamp after a start: the stored one plus the margin, never behind the wall clock."""
    return min(TS_MAX, max(int(stored) + int(margin_s * TS_PER_S), unix_to_timestamp(now_unix)))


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


# ---- the vehicle's signing (state + store + reports) --------------------------------------------
class VehicleSigning:
    """Signing of one vehicle: the :class:`SigningState` every link uses, its :class:`KeyStore`,
    the endpoints allowed unsigned and the drop reports.

    Args:
        store: where the key and timestamp persist (None: nowhere; tests).
        config_key: a key from the configuration; installed at every start (it replaces a key a
            SETUP_SIGNING stored before).
        allow_unsigned: :func:`parse_allow_unsigned` items.
        margin_s: added to the stored timestamp on load.
        save_period_s: wall time between saves while the timestamp advances.
    """

    def __init__(self, store: KeyStore | None = None, config_key: bytes | None = None,
                 allow_unsigned: Iterable[str] = (), margin_s: float = 10.0, save_period_s: float = 10.0,
                 unix_clock: Callable[[], float] = time.time) -> None:
        self.store = store
        self.allow_unsigned = tuple(allow_unsigned)
        self.margin_s = float(margin_s)
        self.save_period_s = float(save_period_s)
        self.unix_clock = unix_clock
        self.reporter = DropReporter()
        stored = store.load() if store is not None else None
        key = stored.key if stored is not None else None
        floor = stored.timestamp if stored is not None else 0
        ts = loaded_timestamp(floor, self.margin_s, unix_clock()) if stored is not None else 0
        self.source = "key store" if key is not None else "none"
        if config_key is not None and not is_zero_key(config_key):
            key = bytes(config_key)  # the stored timestamp still bounds replays (floor)
            self.source = "configuration"
        self.state = SigningState(key, ts, floor, unix_clock=unix_clock)
        self._saved_ts = -1
        self._last_save_wall: float | None = None
        # saves run in a worker thread: the control loop never waits for the disk (an fsync can
        # take tens of ms on a busy machine, several 4 ms frames)
        self._save_lock = threading.Lock()
        self._save_wanted = threading.Event()
        self._saver: threading.Thread | None = None
        self._closing = False
        self._save_requests = 0
        self._saves_done = 0
        if store is not None and key is not None and (stored is None or stored.key != key):
            self.save()

    @classmethod
    def from_config(cls, cfg: Any, instance: int = 0, state_dir: Path | str | None = None,
                    unix_clock: Callable[[], float] = time.time) -> "VehicleSigning":
        """The signing of vehicle ``instance`` from a ``[mavlink.signing]`` section
        (:class:`~autopilot.configuration.schema.MavlinkSigningConfig`); ``state_dir`` (the
        autopilot's ``--state-dir``) overrides ``cfg.state_dir``. ValueError (naming the key or
        the file) for a key that cannot be read or a key store that is corrupt."""
        directory = Path(state_dir) if state_dir else Path(cfg.state_dir or ".")
        key = resolve_config_key(cfg.key, cfg.passphrase, cfg.key_file)
        return cls(KeyStore(KeyStore.default_path(directory, instance)), key,
                   parse_allow_unsigned(cfg.allow_unsigned), cfg.timestamp_margin_s, cfg.timestamp_save_period_s,
                   unix_clock=unix_clock)

    # -- used by the endpoint (any thread) --
    @property
    def active(self) -> bool:
        return self.state.active

    def allows_unsigned(self, url: str, peer: tuple[str, int] | None) -> bool:
        return endpoint_allows_unsigned(self.allow_unsigned, url, peer)

    def prepare_packer(self, packer: Any, link_id: int) -> None:
        """Set a pymavlink ``MAVLink`` packer to sign its next frame (or not, with no key)."""
        sg = packer.signing
        key = self.state.key
        if key is None:
            sg.sign_outgoing = False
            sg.secret_key = None
            return
        sg.secret_key = key
        sg.sign_outgoing = True
        sg.link_id = link_id & 0xFF
        sg.timestamp = self.state.next_tx_timestamp()

    def check_message(self, msg: Any, endpoint_allows_unsigned: bool) -> Verdict:
        """:meth:`SigningState.check` of a message pymavlink parsed without a key."""
        state = self.state
        if state.key is None:
            return Verdict.NO_KEY
        hdr = msg.get_header()
        signed = bool(getattr(hdr, "incompat_flags", 0) & MAVLINK_IFLAG_SIGNED)
        return state.check(msg.get_msgbuf(), signed, msg.get_msgId(), hdr.srcSystem, hdr.srcComponent,
                           endpoint_allows_unsigned)

    # -- used by the server (control thread) --
    def handle_setup_signing(self, msg: Any, *, armed: bool, frame_signed: bool) -> SetupDecision:
        """Apply a received SETUP_SIGNING (rules: :func:`setup_signing_decision`)."""
        d = setup_signing_decision(msg.secret_key, msg.initial_timestamp, armed=armed,
                                   key_active=self.state.active, frame_signed=frame_signed)
        c = self.state.counters
        if d.action == "refuse":
            c.setup_refused += 1
            log.warning("SETUP_SIGNING from %d/%d refused: %s", msg.get_srcSystem(), msg.get_srcComponent(), d.text)
            return d
        c.setup_accepted += 1
        if d.action == "remove":
            self.state.set_key(None)
            log.warning("SETUP_SIGNING from %d/%d: signing removed", msg.get_srcSystem(), msg.get_srcComponent())
        else:
            assert d.key is not None
            self.state.set_key(d.key, d.timestamp)
            log.warning("SETUP_SIGNING from %d/%d: new key %s installed", msg.get_srcSystem(),
                        msg.get_srcComponent(), key_fingerprint(d.key))
        self.request_save()
        return d

    def service(self, wall_s: float) -> str | None:
        """Periodic work: save the timestamp every ``save_period_s`` while it advances; returns
        a drop report text when one is due."""
        if self._last_save_wall is None:
            self._last_save_wall = wall_s
        elif wall_s - self._last_save_wall >= self.save_period_s:
            self._last_save_wall = wall_s
            if self.state.active and self.state.timestamp != self._saved_ts:
                self.request_save()
        return self.reporter.poll(self.state.counters, wall_s)

    def save(self) -> None:
        """Write the key and the current timestamp to the store now (errors are logged, not
        raised: the vehicle keeps flying signed with the key it has)."""
        if self.store is None:
            return
        with self._save_lock:
            key, ts = self.state.key, self.state.now_timestamp()
            try:
                self.store.save(key, ts)
                self._saved_ts = self.state.timestamp
            except OSError as exc:
                log.error("cannot save the signing key store %s: %s", self.store.path, exc)

    def request_save(self) -> None:
        """:meth:`save` in the background (returns at once)."""
        if self.store is None or self._closing:
            return
        self._save_requests += 1
        if self._saver is None:
            self._saver = threading.Thread(target=self._save_worker, name="signing-store", daemon=True)
            self._saver.start()
        self._save_wanted.set()

    def _save_worker(self) -> None:
        while True:
            self._save_wanted.wait()
            self._save_wanted.clear()
            if self._closing:
                return
            n = self._save_requests
            self.save()
            self._saves_done = n

    def wait_saved(self, timeout_s: float = 5.0) -> bool:
        """Wait until every requested save is on disk (tests); False on timeout."""
        end = time.monotonic() + timeout_s
        while self._saves_done < self._save_requests:
            if time.monotonic() > end:
                return False
            time.sleep(0.005)
        return True

    def close(self) -> None:
        """Save the timestamp on the way out (if a key is, or was, active) and log the counters."""
        self._closing = True
        if self._saver is not None:
            self._save_wanted.set()
            self._saver.join(timeout=5.0)
        if self.store is not None and (self.state.active or self.store.path.exists()):
            self.save()
        c = self.state.counters
        if c.accepted_signed or c.accepted_unsigned or c.dropped() or c.setup_accepted or c.setup_refused:
            log.info("%s", self.summary())

    def summary(self) -> str:
        """The counters in one line (the autopilot logs it when it stops)."""
        c = self.state.counters
        return (f"MAVLink signing counters: accepted {c.accepted_signed} signed, {c.accepted_unsigned} unsigned "
                f"allowed; dropped {c.unsigned} unsigned, {c.bad_signature} bad signature, {c.replay} replayed, "
                f"{c.stale} stale; SETUP_SIGNING {c.setup_accepted} accepted, {c.setup_refused} refused")

    def describe(self) -> str:
        """One line for the log: on/off, key fingerprint and source, timestamp (never the key)."""
        if not self.state.active:
            return "MAVLink signing off"
        k = self.state.key
        assert k is not None
        where = f", store {self.store.path}" if self.store is not None else ""
        unsigned = f", unsigned allowed on {', '.join(self.allow_unsigned)}" if self.allow_unsigned else ""
        return (f"MAVLink signing on: key {key_fingerprint(k)} from {self.source}{where}, timestamp "
                f"{time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime(timestamp_to_unix(self.state.timestamp)))}{unsigned}")


def resolve_config_key(key_hex: str, passphrase: str, key_file: str, source: str = "configuration") -> bytes | None:
    """The key the ``[mavlink.signing]`` section gives (at most one of ``key``, ``passphrase``,
    ``key_file``; a key file holds 64 hex digits or 32 raw bytes); None if none. ValueError
    naming the key at fault."""
    given = [n for n, v in (("key", key_hex), ("passphrase", passphrase), ("key_file", key_file)) if v]
    if len(given) > 1:
        raise ValueError(f"{source}: key 'mavlink.signing': give only one of {given}")
    try:
        if key_hex:
            return parse_hex_key(key_hex)
        if passphrase:
            return passphrase_to_key(passphrase)
        if key_file:
            raw = Path(key_file).expanduser().read_bytes()
            if len(raw) == KEY_LEN:
                return raw
            return parse_hex_key(raw.decode("ascii", errors="replace"))
    except OSError as exc:
        raise ValueError(f"{source}: key 'mavlink.signing.key_file': cannot read {key_file}: {exc.strerror}") from None
    except ValueError as exc:
        raise ValueError(f"{source}: key 'mavlink.signing.{given[0]}': {exc}") from None
    return None


__all__ = [
    "DROP_REASONS", "DropReporter", "KeyStore", "KeyStoreError", "NEW_STREAM_WINDOW", "SetupDecision",
    "SigningCounters", "SigningState", "StoredKey", "TS_PER_S", "UNSIGNED_ALLOWED", "Verdict", "VehicleSigning",
    "endpoint_allows_unsigned", "frame_signature", "is_zero_key", "key_fingerprint", "loaded_timestamp",
    "parse_allow_unsigned", "parse_hex_key", "passphrase_to_key", "resolve_config_key", "setup_signing_decision",
    "sign_frame", "signature_fields", "timestamp_to_unix", "unix_to_timestamp",
]
