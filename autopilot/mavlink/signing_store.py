"""The persistent MAVLink signing key store of one vehicle instance and the thread that writes it.

Key store (:class:`KeyStore`): one small JSON file per vehicle instance
(``mavlink-signing-<I>.json`` in the state directory, mode 0600) holding the key and the
timestamp, written atomically (temporary file, fsync, rename) when the key changes, every
``timestamp_save_period_s`` of wall time while the timestamp advances and when the autopilot
stops (:class:`~autopilot.mavlink.signing.VehicleSigning` decides when). The writes run in the
``signing-store`` thread (:class:`StoreWriter`): the control loop never waits for the disk.
On load the timestamp is the stored one plus ``timestamp_margin_s`` (the frames sent after the
last save are covered), and never behind the wall clock (:func:`loaded_timestamp`).
"""

from __future__ import annotations

import json
import os
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from autopilot.mavlink.signature import TS_MAX, TS_PER_S, is_zero_key, parse_hex_key, unix_to_timestamp

STORE_FORMAT = "mpc-quad-sitl MAVLink signing key"
STORE_VERSION = 1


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


class StoreWriter:
    """Runs ``save`` in a worker thread (``signing-store``, daemon, started at the first request):
    :meth:`request` returns at once; requests that arrive while a save runs are served by one
    more save. After :meth:`close` requests are ignored.

    An fsync can take tens of ms on a busy machine, several 4 ms frames: the control loop only
    ever calls :meth:`request`."""

    def __init__(self, save: Callable[[], None]) -> None:
        self._save = save
        self._wanted = threading.Event()
        self._thread: threading.Thread | None = None
        self._closing = False
        self._requests = 0
        self._done = 0

    def request(self) -> None:
        """Ask for a save in the background (returns at once)."""
        if self._closing:
            return
        self._requests += 1
        if self._thread is None:
            self._thread = threading.Thread(target=self._worker, name="signing-store", daemon=True)
            self._thread.start()
        self._wanted.set()

    def _worker(self) -> None:
        while True:
            self._wanted.wait()
            self._wanted.clear()
            if self._closing:
                return
            n = self._requests
            self._save()
            self._done = n

    def wait_saved(self, timeout_s: float = 5.0) -> bool:
        """Wait until every requested save has run (tests); False on timeout."""
        end = time.monotonic() + timeout_s
        while self._done < self._requests:
            if time.monotonic() > end:
                return False
            time.sleep(0.005)
        return True

    def close(self) -> None:
        """Refuse further requests and stop the thread (a save under way finishes first)."""
        self._closing = True
        if self._thread is not None:
            self._wanted.set()
            self._thread.join(timeout=5.0)


__all__ = ["KeyStore", "KeyStoreError", "STORE_FORMAT", "STORE_VERSION", "StoreWriter", "StoredKey",
           "loaded_timestamp"]
