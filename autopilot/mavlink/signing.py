"""MAVLink 2 message signing of the vehicle (mavlink.io "Message Signing"): :class:`VehicleSigning`
puts the parts together for one vehicle, and this module is the one place the rest of the
autopilot imports signing from.

The parts, one concept each:

* :mod:`autopilot.mavlink.signature`: the frame signature (SHA-256), the signing timestamp and
  the keys (passphrase, hex, fingerprint);
* :mod:`autopilot.mavlink.signing_policy`: the accept policy (:class:`SigningState`,
  :class:`Verdict`), the SETUP_SIGNING rules, the endpoints allowed unsigned, the drop counters
  and their rate-limited report;
* :mod:`autopilot.mavlink.signing_store`: the key store file and its ``signing-store`` writer
  thread.

:class:`VehicleSigning` holds the :class:`SigningState` every link uses, the :class:`KeyStore`,
the endpoints allowed unsigned and the drop reports; it decides when the store is written (the
key changes, every ``timestamp_save_period_s`` of wall time while the timestamp advances, and
when the autopilot stops). :func:`resolve_config_key` reads the key the ``[mavlink.signing]``
section gives.
"""

from __future__ import annotations

import logging
import threading
import time
from pathlib import Path
from typing import Any, Callable, Iterable

from autopilot.mavlink.signature import (EPOCH_2015_UNIX_S, KEY_LEN, MAVLINK_IFLAG_SIGNED, SIGNATURE_BLOCK_LEN,
                                         TS_MAX, TS_PER_S, frame_signature, is_zero_key, key_fingerprint,
                                         parse_hex_key, passphrase_to_key, sign_frame, signature_fields,
                                         timestamp_to_unix, unix_to_timestamp)
from autopilot.mavlink.signing_policy import (DROP_REASONS, MAX_STREAMS, NEW_STREAM_WINDOW, REPORT_PERIOD_S,
                                              UNSIGNED_ALLOWED, DropReporter, SetupDecision, SigningCounters,
                                              SigningState, Verdict, endpoint_allows_unsigned, parse_allow_unsigned,
                                              setup_signing_decision)
from autopilot.mavlink.signing_store import (STORE_FORMAT, STORE_VERSION, KeyStore, KeyStoreError, StoredKey,
                                             StoreWriter, loaded_timestamp)

log = logging.getLogger("autopilot.mavlink.signing")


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
        self._save_lock = threading.Lock()  # saves come from the writer thread and from close()
        self._writer = StoreWriter(self.save)  # the control loop never waits for the disk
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
        if self.store is None:
            return
        self._writer.request()

    def wait_saved(self, timeout_s: float = 5.0) -> bool:
        """Wait until every requested save is on disk (tests); False on timeout."""
        return self._writer.wait_saved(timeout_s)

    def close(self) -> None:
        """Save the timestamp on the way out (if a key is, or was, active) and log the counters."""
        self._writer.close()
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
    # the vehicle's signing (this module)
    "VehicleSigning", "resolve_config_key",
    # signature
    "EPOCH_2015_UNIX_S", "KEY_LEN", "MAVLINK_IFLAG_SIGNED", "SIGNATURE_BLOCK_LEN", "TS_MAX", "TS_PER_S",
    "frame_signature", "is_zero_key", "key_fingerprint", "parse_hex_key", "passphrase_to_key", "sign_frame",
    "signature_fields", "timestamp_to_unix", "unix_to_timestamp",
    # signing_policy
    "DROP_REASONS", "DropReporter", "MAX_STREAMS", "NEW_STREAM_WINDOW", "REPORT_PERIOD_S", "SetupDecision",
    "SigningCounters", "SigningState", "UNSIGNED_ALLOWED", "Verdict", "endpoint_allows_unsigned",
    "parse_allow_unsigned", "setup_signing_decision",
    # signing_store
    "KeyStore", "KeyStoreError", "STORE_FORMAT", "STORE_VERSION", "StoreWriter", "StoredKey", "loaded_timestamp",
]
